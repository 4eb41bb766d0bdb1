"""
Watching a run converge, and checking what is seen against the theory.

The stability monitor's core, free of ROS, in two concerns:

- :class:`musculo_ros.core.onset.OnsetDetector` finds where a run starts:
  the first joint state that shows a command applied, or the departure
  of a release;
- :class:`ConvergenceStateMachine` follows one run from that onset: the
  band around theta_d, a rest elsewhere, the basin, the prediction.

:class:`ConvergenceTracker` joins them for the node: it is fed commands
(the analysis of the tensions applied) and joint states, numbers its
runs, and goes stale when the data stops.
"""

import math

from musculo_ros.core.basin_rules import in_basin, predict, Prediction, resting_place
from musculo_ros.core.config import Dynamics
from musculo_ros.core.model import RigGeometry
from musculo_ros.core.node_parameters import MONITOR_DEFAULTS
# JointSample, Onset and OnsetDetector are re-exported: the tracker's users take them from here.
from musculo_ros.core.onset import EXACT, JointSample, Onset, OnsetDetector  # noqa: F401
from musculo_ros.core.stability import StabilityAnalysis
from musculo_ros.core.vocabulary import RestingPlace, RunState, SettlingFrom


class ConvergenceStateMachine:
    """
    One run from its onset: converging, converged or diverged.

    ``converged``: |theta - theta_d| < tolerance for ``settle_window`` s of
    stamps; the settling time runs from the onset to the entry into that
    band. ``diverged``: the link left the basin it started in while the
    theory said it would converge, or came to rest (|omega| <
    rest_velocity for ``settle_window``) at an equilibrium other than
    theta_d, a joint-limit rest included. A slow approach to theta_d is
    never mistaken for a rest elsewhere, however slow.
    """

    def __init__(self, tolerance: float, settle_window: float, rest_velocity: float,
                 analysis: StabilityAnalysis, geometry: RigGeometry, dynamics: Dynamics,
                 onset: Onset) -> None:
        self.tolerance = tolerance
        self.settle_window = settle_window
        self.rest_velocity = rest_velocity
        self.analysis = analysis
        self._dynamics = dynamics
        self.onset = onset
        start = onset.sample
        self.prediction = predict(analysis, geometry, dynamics, start.theta, start.omega)
        self._started_in_basin = bool(in_basin(analysis, dynamics, start.theta))
        self._band_entry: float | None = None
        self._rest_entry: float | None = None
        self.settling_time = math.nan
        self.state = RunState.CONVERGING

    @property
    def theta_d(self) -> float:
        return self.analysis.theta_d

    def update(self, sample: JointSample) -> RunState:
        """Take one sample (the onset included) and return the state."""
        self._track_band(sample.t, sample.theta)
        if self.state is not RunState.CONVERGED:
            self._track_rest(sample.t, sample.theta, sample.omega)
        if (self._started_in_basin and self.prediction.converges
                and not in_basin(self.analysis, self._dynamics, sample.theta)):
            self.state = RunState.DIVERGED
        return self.state

    def _track_band(self, t: float, theta: float) -> None:
        if abs(theta - self.theta_d) < self.tolerance:
            if self._band_entry is None:
                self._band_entry = t
            if t - self._band_entry >= self.settle_window:
                if self.state is not RunState.CONVERGED:
                    self.settling_time = self._band_entry - self.onset.sample.t
                self.state = RunState.CONVERGED
        else:
            self._band_entry = None
            if self.state is RunState.CONVERGED:
                self.state = RunState.CONVERGING  # knocked out of the band: watch again
                self.settling_time = math.nan

    def _track_rest(self, t: float, theta: float, omega: float) -> None:
        if resting_place(self.analysis, theta, omega, self.tolerance, self.rest_velocity) in (
                RestingPlace.JOINT_LIMIT, RestingPlace.EQUILIBRIUM):
            if self._rest_entry is None:
                self._rest_entry = t
            if t - self._rest_entry >= self.settle_window:
                self.state = RunState.DIVERGED
        else:
            self._rest_entry = None

    @property
    def consistent(self) -> bool:
        """Return False when what was seen contradicts the prediction."""
        if self.prediction.converges is None:
            return True
        if self.state is RunState.CONVERGED:
            return self.prediction.converges
        if self.state is RunState.DIVERGED:
            return not self.prediction.converges
        return True


class ConvergenceTracker:
    """
    The monitor's view of the rig: the current command and the run it started.

    Runs are numbered from 1: every new command starts one, and so does a
    stream that comes back after going stale or whose clock went back (a
    restarted rig runs the same command again). Until the onset of the
    command is seen the run is ``waiting``. ``resolution`` (rad: one
    encoder count, 0 for exact readings) is what "at rest at the held
    angle" allows when the onset is a release (:class:`OnsetDetector`).
    """

    def __init__(self, tolerance: float, settle_window: float, rest_velocity: float,
                 effort_tolerance: float = MONITOR_DEFAULTS['effort_tolerance'],
                 release_threshold: float = MONITOR_DEFAULTS['release_threshold'],
                 resolution: float = EXACT) -> None:
        self.tolerance = tolerance
        self.settle_window = settle_window
        self.rest_velocity = rest_velocity
        self.detector = OnsetDetector(effort_tolerance, release_threshold, resolution)
        self.analysis: StabilityAnalysis | None = None
        self.machine: ConvergenceStateMachine | None = None
        self.run = 0
        self.theta = math.nan
        self.omega = math.nan
        self._geometry: RigGeometry | None = None
        self._dynamics: Dynamics | None = None
        self._stale = False
        self._last_time: float | None = None

    # --- what the run says ----------------------------------------------------

    @property
    def state(self) -> RunState:
        if self._stale:
            return RunState.STALE
        return RunState.WAITING if self.machine is None else self.machine.state

    @property
    def theta_d(self) -> float:
        return math.nan if self.analysis is None else self.analysis.theta_d

    @property
    def error(self) -> float:
        return self.theta - self.theta_d

    @property
    def prediction(self) -> Prediction | None:
        return None if self.machine is None else self.machine.prediction

    @property
    def settling_time(self) -> float:
        return math.nan if self.machine is None else self.machine.settling_time

    @property
    def settling_from(self) -> SettlingFrom:
        return SettlingFrom.FIRST_SAMPLE if self.machine is None \
            else self.machine.onset.settling_from

    @property
    def start_witnessed(self) -> bool:
        return self.machine is not None and self.machine.onset.witnessed

    @property
    def run_started(self) -> float | None:
        """Stamp (s) of the onset of the current run, None before it."""
        return None if self.machine is None else self.machine.onset.sample.t

    @property
    def consistent(self) -> bool:
        return True if self.machine is None else self.machine.consistent

    def resting_place(self) -> RestingPlace:
        """Where the link is now (:func:`musculo_ros.core.basin_rules.resting_place`)."""
        if self.machine is None or self.analysis is None:
            return RestingPlace.UNKNOWN
        return resting_place(self.analysis, self.theta, self.omega, self.tolerance,
                             self.rest_velocity)

    # --- what it is fed -------------------------------------------------------

    def command(self, analysis: StabilityAnalysis, geometry: RigGeometry,
                dynamics: Dynamics) -> None:
        """Take a new command: theta_d with the analysis of the tensions now applied."""
        self.analysis = analysis
        self._geometry = geometry
        self._dynamics = dynamics
        self.run += 1
        self.machine = None
        for sample in self.detector.arm(geometry, analysis.tensions):
            self._process(sample)

    def rescale(self, analysis: StabilityAnalysis) -> None:
        """
        Take the same command with its tensions scaled (a ramp): the run goes on.

        Until the onset, a sample showing any setpoint of the ramp heard so
        far is the onset: a rig that took two of them between two samples
        shows only the second.
        """
        self.analysis = analysis
        if self.machine is not None:
            self.machine.analysis = analysis
            self.detector.widen(analysis.tensions)
            return
        for sample in self.detector.widen(analysis.tensions):
            self._process(sample)

    def mark_stale(self) -> None:
        """No joint state for too long."""
        self._stale = True

    def resume(self) -> None:
        """Go on with the run: its joint states came back where they stopped, in their own time."""
        self._stale = False

    def update(self, t: float, theta: float, omega: float,
               effort: float | None = None) -> RunState:
        """Take one joint state at time ``t`` (s) and return the run's state."""
        sample = JointSample(t, theta, omega, effort)
        restarted = self._last_time is not None and t < self._last_time
        if restarted:
            self.detector.clear()  # the clock went back: the simulation restarted
        if self._stale or restarted:
            # Data is back (after a restart of the rig, say): watch a new run.
            self._stale = False
            self._new_run()
        self.detector.record(sample)
        return self._process(sample)

    def _new_run(self) -> None:
        self.machine = None
        self.detector.rearm()
        if self.analysis is not None:
            self.run += 1

    def _process(self, sample: JointSample) -> RunState:
        self.theta, self.omega = sample.theta, sample.omega
        self._last_time = sample.t
        if self.analysis is None or self._geometry is None or self._dynamics is None:
            return self.state
        if self.machine is None:
            onset = self.detector.observe(sample)
            if onset is None:
                return self.state  # the rig has not taken the command yet
            self.machine = ConvergenceStateMachine(
                self.tolerance, self.settle_window, self.rest_velocity, self.analysis,
                self._geometry, self._dynamics, onset)
            # A release shows at its crossing: the run is followed from its departure.
            for earlier in ((onset.sample,) + onset.replay)[:-1]:
                self.machine.update(earlier)
        return self.machine.update(sample)
