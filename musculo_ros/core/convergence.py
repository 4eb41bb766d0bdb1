"""
Watching a run converge, and checking what is seen against the theory.

The stability monitor's core, free of ROS, in two concerns:

- :class:`OnsetDetector` finds the first joint state that shows a
  command applied (its effort is the commanded torque), keeping recent
  samples so that a command heard after the rig took it is replayed from
  the change, and says whether the step itself was witnessed;
- :class:`ConvergenceStateMachine` follows one run from that onset: the
  band around theta_d, a rest elsewhere, the basin, the prediction.

:class:`ConvergenceTracker` joins them for the node: it is fed commands
(the analysis of the tensions applied) and joint states, numbers its
runs, and goes stale when the data stops.
"""

import collections
from dataclasses import dataclass
import enum
import math

from musculo_ros.core.model import joint_torque, potential
import numpy as np


class RunState(str, enum.Enum):
    """The state of a run; its value is what ``/diagnostics`` says."""

    WAITING = 'waiting'
    CONVERGING = 'converging'
    CONVERGED = 'converged'
    DIVERGED = 'diverged'
    STALE = 'stale'

    def __str__(self):
        return self.value


class SettlingFrom(str, enum.Enum):
    """What the settling time is timed from."""

    COMMAND = 'command'
    RELEASE = 'release'
    FIRST_SAMPLE = 'first joint state'
    AFTER_LOSS = 'first joint state after lost samples'

    def __str__(self):
        return self.value


class RestingPlace(str, enum.Enum):
    """Where a link at rest is."""

    UNKNOWN = 'unknown'
    THETA_D = 'theta_d'
    JOINT_LIMIT = 'joint_limit'
    EQUILIBRIUM = 'equilibrium'
    ELSEWHERE = 'elsewhere'

    def __str__(self):
        return self.value

    @property
    def phrase(self):
        """Say where, to follow 'resting' in a sentence: 'at a joint limit'."""
        return _RESTING_PHRASES[self]


# The values name the places in the status and the JSON; these say them in prose.
_RESTING_PHRASES = {RestingPlace.UNKNOWN: 'at an angle not known',
                    RestingPlace.THETA_D: 'at theta_d',
                    RestingPlace.JOINT_LIMIT: 'at a joint limit',
                    RestingPlace.EQUILIBRIUM: 'at another equilibrium',
                    RestingPlace.ELSEWHERE: 'away from any equilibrium'}


# A link at rest within this distance of an equilibrium other than theta_d
# (rad, at least; or ten tolerances) has settled there.
_NEAR_EQUILIBRIUM = 1e-2
# Joint states kept to replay when a command is heard after the rig took it
# (5 s of a 1 kHz rig: DDS may deliver the setpoint to the monitor that late
# on a loaded machine).
RECENT_SAMPLES = 5000
# The sample period is the median interval of this many recent samples; a step
# is witnessed when no more than _GAP periods separate its two sides.
_PERIOD_SAMPLES = 21
_GAP = 2.0


@dataclass(frozen=True)
class JointSample:
    """One joint state: stamp (s), angle (rad), velocity (rad/s), effort (N m or None)."""

    t: float
    theta: float
    omega: float
    effort: float = None


@dataclass(frozen=True)
class Onset:
    """The first joint state that shows a command applied, and how it was seen."""

    sample: JointSample
    settling_from: SettlingFrom

    @property
    def witnessed(self):
        """Whether the step was seen: the sample before showed the old tensions, or the hold."""
        return self.settling_from in (SettlingFrom.COMMAND, SettlingFrom.RELEASE)


@dataclass(frozen=True)
class Prediction:
    """What the theory says of the current command from the state it started in."""

    converges: bool  # None: no prediction either way
    reason: str


def in_basin(analysis, dynamics, theta):
    """
    Return whether theta lies in the basin of theta_d.

    A basin end at a joint limit is no barrier: the penalty of eq:peq holds
    the link in, and it may go past the limit and come back.
    """
    lo, hi = analysis.basin
    return ((lo <= dynamics.theta_min or theta >= lo)
            and (hi >= dynamics.theta_max or theta <= hi))


def predict(analysis, geometry, dynamics, theta, omega):
    """
    Predict convergence to theta_d from (theta, omega) under constant tensions.

    True if theta_d is exactly asymptotically stable and the state lies in
    its energy basin (theta in the basin, V = I omega^2/2 + P(theta) below the
    lowest barrier); False if theta_d is unstable; None otherwise: from
    beyond a barrier, or with more energy, the link may or may not get there.
    """
    if analysis.exact_verdict == 'degenerate':
        return Prediction(None, "P''(theta_d) = 0: no local prediction")
    if analysis.exact_verdict == 'unstable':
        return Prediction(False, "P''(theta_d) < 0: theta_d is unstable")
    if analysis.basin is None:
        return Prediction(None, 'theta_d is no interior equilibrium of these tensions')
    if not in_basin(analysis, dynamics, theta):
        return Prediction(None, f'theta = {theta:.4f} rad starts beyond a potential barrier')
    energy = 0.5 * dynamics.inertia * omega * omega + float(
        potential(geometry, theta, analysis.theta_d, analysis.tensions))
    if energy >= analysis.energy_margin:
        return Prediction(None, 'starts with more energy than the lowest barrier')
    return Prediction(True, 'starts inside the basin of a stable theta_d')


class OnsetDetector:
    """
    Finds where a command took effect in a stream of joint states.

    A joint state shows the command applied when its effort equals
    -<J(theta), F> of the commanded F within ``effort_tolerance``. The
    onset is witnessed (timed from the command) when the sample before it
    showed other tensions and no more than two sample periods lie between
    them; otherwise samples were lost at the step, or the stream began
    loaded.

    A rig that reports no effort (an encoder: the tensions are hanging
    weights) cannot show the command. Its link is held while the weights
    are hung and then released: the onset is the release, the first
    sample more than ``release_threshold`` rad from the angle the link
    was held at (that of the first sample after the command).
    """

    def __init__(self, effort_tolerance, capacity=RECENT_SAMPLES, release_threshold=1e-2):
        self.effort_tolerance = effort_tolerance
        self.release_threshold = release_threshold
        self._recent = collections.deque(maxlen=capacity)
        self._geometry = None
        self._armed = []  # the tensions of the command: one, or the setpoints of a ramp
        self.rearm()

    def clear(self):
        """Forget the recent samples (the stream restarted)."""
        self._recent.clear()

    def record(self, sample):
        """Keep ``sample`` among the recent ones, to replay for a later command."""
        self._recent.append(sample)

    def arm(self, geometry, tensions):
        """
        Look for the onset of ``tensions`` from now on; return the samples to replay.

        The rig may have taken the command a few samples before the monitor
        heard it (both hear the same setpoint): the replay starts at the
        last recent sample that still showed other tensions.
        """
        self._geometry = geometry
        self._armed = [np.array(tensions, dtype=float)]
        self.rearm()
        return self._replay()

    def widen(self, tensions):
        """
        Count ``tensions`` too as the command (the next setpoint of a ramp).

        Before the onset, return the samples to replay: the rig may have
        taken this setpoint, and never shown the earlier ones, before the
        monitor heard it. After the onset there is nothing to replay.
        """
        if self.onset is not None:
            return []
        self._armed.append(np.array(tensions, dtype=float))
        self._last_before = None
        return self._replay()

    def _replay(self):
        recent = list(self._recent)
        if not recent:
            return []
        theta = np.array([sample.theta for sample in recent])
        effort = np.array([np.nan if sample.effort is None else sample.effort
                           for sample in recent])
        # NaN efforts (no effort reported) compare False: they are never "before".
        shows = np.zeros(len(recent), dtype=bool)
        for tensions in self._armed:
            shows |= np.abs(effort - joint_torque(self._geometry, theta, tensions)) \
                <= self.effort_tolerance
        before = np.flatnonzero(~shows & np.isfinite(effort))
        return recent[before[-1]:] if len(before) else recent[-1:]

    def rearm(self):
        """Look for the onset of the same tensions again (a new run of one command)."""
        self._last_before = None
        self._held_at = None
        self.onset = None

    def observe(self, sample):
        """Take one sample; return the :class:`Onset` if this is it, else None."""
        if self.onset is not None or not self._armed:
            return None
        if sample.effort is None:
            return self._observe_release(sample)
        if sample.effort is not None and math.isfinite(sample.effort) and not self.applied(
                sample):
            self._last_before = sample.t
            return None
        if self._last_before is None:
            origin = SettlingFrom.FIRST_SAMPLE
        elif sample.t - self._last_before <= _GAP * self.sample_period():
            origin = SettlingFrom.COMMAND
        else:
            origin = SettlingFrom.AFTER_LOSS
        self.onset = Onset(sample, origin)
        return self.onset

    def _observe_release(self, sample):
        if self._held_at is None:
            self._held_at = sample.theta
        if abs(sample.theta - self._held_at) <= self.release_threshold:
            return None
        self.onset = Onset(sample, SettlingFrom.RELEASE)
        return self.onset

    def applied(self, sample):
        """Return whether ``sample``'s effort shows the armed tensions (any of them)."""
        return any(abs(sample.effort - float(joint_torque(self._geometry, sample.theta, f)))
                   <= self.effort_tolerance for f in self._armed)

    def sample_period(self):
        """Return the median interval of the recent samples' stamps (s), inf if unknown."""
        times = [sample.t for sample in list(self._recent)[-_PERIOD_SAMPLES:]]
        intervals = np.diff(times)
        intervals = intervals[intervals > 0.0]
        return float(np.median(intervals)) if len(intervals) else math.inf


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

    def __init__(self, tolerance, settle_window, rest_velocity, analysis, geometry, dynamics,
                 onset):
        self.tolerance = tolerance
        self.settle_window = settle_window
        self.rest_velocity = rest_velocity
        self.analysis = analysis
        self._dynamics = dynamics
        self.onset = onset
        start = onset.sample
        self.prediction = predict(analysis, geometry, dynamics, start.theta, start.omega)
        self._started_in_basin = (analysis.basin is not None
                                  and in_basin(analysis, dynamics, start.theta))
        self._band_entry = None
        self._rest_entry = None
        self.settling_time = math.nan
        self.state = RunState.CONVERGING

    @property
    def theta_d(self):
        return self.analysis.theta_d

    def update(self, sample):
        """Take one sample (the onset included) and return the state."""
        self._track_band(sample.t, sample.theta)
        if self.state is not RunState.CONVERGED:
            self._track_rest(sample.t, sample.theta, sample.omega)
        if (self._started_in_basin and self.prediction.converges
                and not in_basin(self.analysis, self._dynamics, sample.theta)):
            self.state = RunState.DIVERGED
        return self.state

    def _track_band(self, t, theta):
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

    def _track_rest(self, t, theta, omega):
        if abs(omega) < self.rest_velocity and self.resting_place(theta) in (
                RestingPlace.JOINT_LIMIT, RestingPlace.EQUILIBRIUM):
            if self._rest_entry is None:
                self._rest_entry = t
            if t - self._rest_entry >= self.settle_window:
                self.state = RunState.DIVERGED
        else:
            self._rest_entry = None

    def resting_place(self, theta):
        """Describe where theta is: theta_d, a joint limit, another equilibrium, elsewhere."""
        if math.isnan(theta):
            return RestingPlace.UNKNOWN
        nearest = min(self.analysis.equilibria, key=lambda e: abs(e.theta - theta),
                      default=None)
        if nearest is None or abs(nearest.theta - theta) >= max(10.0 * self.tolerance,
                                                                _NEAR_EQUILIBRIUM):
            return RestingPlace.ELSEWHERE
        if abs(nearest.theta - self.theta_d) <= self.tolerance:
            return RestingPlace.THETA_D
        return (RestingPlace.JOINT_LIMIT if nearest.kind == 'joint_limit'
                else RestingPlace.EQUILIBRIUM)

    @property
    def consistent(self):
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
    command is seen the run is ``waiting``.
    """

    def __init__(self, tolerance, settle_window, rest_velocity, effort_tolerance=1e-6,
                 release_threshold=1e-2):
        self.tolerance = tolerance
        self.settle_window = settle_window
        self.rest_velocity = rest_velocity
        self.detector = OnsetDetector(effort_tolerance, release_threshold=release_threshold)
        self.analysis = None
        self.machine = None
        self.run = 0
        self.theta = math.nan
        self.omega = math.nan
        self._geometry = None
        self._dynamics = None
        self._stale = False
        self._last_time = None

    # --- what the run says ----------------------------------------------------

    @property
    def state(self):
        if self._stale:
            return RunState.STALE
        return RunState.WAITING if self.machine is None else self.machine.state

    @property
    def theta_d(self):
        return math.nan if self.analysis is None else self.analysis.theta_d

    @property
    def error(self):
        return self.theta - self.theta_d

    @property
    def prediction(self):
        return None if self.machine is None else self.machine.prediction

    @property
    def settling_time(self):
        return math.nan if self.machine is None else self.machine.settling_time

    @property
    def settling_from(self):
        return SettlingFrom.FIRST_SAMPLE if self.machine is None \
            else self.machine.onset.settling_from

    @property
    def start_witnessed(self):
        return self.machine is not None and self.machine.onset.witnessed

    @property
    def run_started(self):
        """Stamp (s) of the onset of the current run, None before it."""
        return None if self.machine is None else self.machine.onset.sample.t

    @property
    def consistent(self):
        return True if self.machine is None else self.machine.consistent

    def resting_place(self):
        if self.machine is None:
            return RestingPlace.UNKNOWN
        return self.machine.resting_place(self.theta)

    # --- what it is fed -------------------------------------------------------

    def command(self, analysis, geometry, dynamics):
        """Take a new command: theta_d with the analysis of the tensions now applied."""
        self.analysis = analysis
        self._geometry = geometry
        self._dynamics = dynamics
        self.run += 1
        self.machine = None
        for sample in self.detector.arm(geometry, analysis.tensions):
            self._process(sample)

    def rescale(self, analysis):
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

    def mark_stale(self):
        """No joint state for too long."""
        self._stale = True

    def update(self, t, theta, omega, effort=None):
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

    def _new_run(self):
        self.machine = None
        self.detector.rearm()
        if self.analysis is not None:
            self.run += 1

    def _process(self, sample):
        self.theta, self.omega = sample.theta, sample.omega
        self._last_time = sample.t
        if self.analysis is None:
            return self.state
        if self.machine is None:
            onset = self.detector.observe(sample)
            if onset is None:
                return self.state  # the rig has not taken the command yet
            self.machine = ConvergenceStateMachine(
                self.tolerance, self.settle_window, self.rest_velocity, self.analysis,
                self._geometry, self._dynamics, onset)
        return self.machine.update(sample)
