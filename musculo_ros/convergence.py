"""
Watching a run converge, and checking what is seen against the theory.

:class:`ConvergenceTracker` is the stability monitor's core, free of ROS:
it is fed commands (theta_d with the analysis of the tensions applied)
and joint states (time, theta, omega), and says which state the run is
in, how long it took to settle, and whether that is consistent with the
prediction of :mod:`musculo_ros.stability`.
"""

import collections
from dataclasses import dataclass
import math

from musculo_ros.model import joint_torque, potential
import numpy as np

WAITING = 'waiting'
CONVERGING = 'converging'
CONVERGED = 'converged'
DIVERGED = 'diverged'
STALE = 'stale'

# A link at rest within this distance of an equilibrium other than theta_d
# (rad, at least; or ten tolerances) has settled there.
_NEAR_EQUILIBRIUM = 1e-2
# Joint states kept to replay when a command is heard after the rig took it
# (5 s of a 1 kHz rig: DDS may deliver the setpoint to the monitor that late
# on a loaded machine).
_RECENT_SAMPLES = 5000
# The sample period is the median interval of this many recent samples; a step
# is witnessed when no more than _GAP periods separate its two sides.
_PERIOD_SAMPLES = 21
_GAP = 2.0


@dataclass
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


class ConvergenceTracker:
    """
    The state of a run: waiting, converging, converged, diverged or stale.

    ``converged``: |theta - theta_d| < tolerance for ``settle_window``
    seconds; the settling time runs from the first joint state that
    shows the command applied (its effort equals -<J(theta), F> of the
    commanded F within ``effort_tolerance``; any state, where the rig
    reports no effort) to the entry into that band; ``settling_from``
    says whether that first state came right after one showing the old
    tensions (``command``), or after samples were lost, or began the
    stream. ``diverged``: the
    link left the basin it started in, or came to rest (|omega| <
    rest_velocity for ``settle_window``) at an equilibrium other than
    theta_d, a joint-limit rest included. A slow approach to theta_d is
    never mistaken for a rest elsewhere, however slow.
    """

    def __init__(self, tolerance, settle_window, rest_velocity, effort_tolerance=1e-6):
        self.tolerance = tolerance
        self.settle_window = settle_window
        self.rest_velocity = rest_velocity
        self.effort_tolerance = effort_tolerance
        self.analysis = None
        self.prediction = None
        self.theta = math.nan
        self.omega = math.nan
        self._geometry = None
        self._dynamics = None
        self._stale = False
        self._recent = collections.deque(maxlen=_RECENT_SAMPLES)
        self._reset_run()

    def _reset_run(self):
        self._start = None
        self._last_time = None
        self._band_entry = None
        self._rest_entry = None
        self._started_in_basin = False
        self._seen_before_applied = False
        self._last_before = None
        self.start_witnessed = False
        self.settling_from = 'first joint state'
        self.settling_time = math.nan
        self.state = STALE if self._stale else WAITING

    @property
    def theta_d(self):
        return math.nan if self.analysis is None else self.analysis.theta_d

    @property
    def error(self):
        return self.theta - self.theta_d

    def command(self, analysis, geometry, dynamics):
        """
        Take a new command: theta_d with the analysis of the tensions now applied.

        The rig may have taken the command a few samples before the monitor
        did (both hear the same setpoint): the recent samples are replayed
        from the last one that still showed other tensions.
        """
        self.analysis = analysis
        self._geometry = geometry
        self._dynamics = dynamics
        self.prediction = None
        self._reset_run()
        recent = list(self._recent)
        if not recent:
            return
        theta = np.array([sample[1] for sample in recent])
        effort = np.array([np.nan if sample[3] is None else sample[3] for sample in recent])
        expected = joint_torque(geometry, theta, analysis.tensions)
        # NaN efforts (no effort reported) compare False: they are never "before".
        before = np.flatnonzero(np.abs(effort - expected) > self.effort_tolerance)
        for sample in recent[before[-1]:] if len(before) else recent[-1:]:
            self._process(*sample)

    def rescale(self, analysis):
        """Take the same command with its tensions scaled (a ramp): the run goes on."""
        self.analysis = analysis

    def mark_stale(self):
        """No joint state for too long."""
        self._stale = True
        self.state = STALE

    def update(self, t, theta, omega, effort=None):
        """Take one joint state at time ``t`` (s) and return the run's state."""
        if self._stale:
            # Data is back (after a restart of the rig, say): watch a new run.
            self._stale = False
            self._reset_run()
        if self._last_time is not None and t < self._last_time:
            self._reset_run()  # the clock went back: the simulation restarted
            self._recent.clear()
        self._recent.append((t, theta, omega, effort))
        return self._process(t, theta, omega, effort)

    def _process(self, t, theta, omega, effort):
        self.theta, self.omega = theta, omega
        self._last_time = t
        if self.analysis is None:
            return self.state
        if self._start is None:
            if effort is not None and math.isfinite(effort) and not self._applied(theta, effort):
                self._seen_before_applied = True
                self._last_before = t
                return self.state  # the rig has not taken the command yet
            self._start = t
            # Seen from before it took effect, the settling time counts from the
            # command; joining a run already loaded, only from the first sample.
            # Samples lost at the step (a stalled sender or receiver) hide when
            # it came: then too the time counts only from the first sample.
            self.start_witnessed = (self._seen_before_applied
                                    and t - self._last_before <= _GAP * self._sample_period())
            self.settling_from = ('command' if self.start_witnessed
                                  else 'first joint state after lost samples'
                                  if self._seen_before_applied else 'first joint state')
            self.prediction = predict(self.analysis, self._geometry, self._dynamics, theta,
                                      omega)
            self._started_in_basin = (self.analysis.basin is not None
                                      and in_basin(self.analysis, self._dynamics, theta))
            self.state = CONVERGING
        self._track_band(t, theta)
        if self.state != CONVERGED:
            self._track_rest(t, theta, omega)
        if (self._started_in_basin and self.prediction.converges
                and not in_basin(self.analysis, self._dynamics, theta)):
            self.state = DIVERGED
        return self.state

    def _sample_period(self):
        times = [sample[0] for sample in self._recent]
        intervals = np.diff(times[-_PERIOD_SAMPLES:])
        intervals = intervals[intervals > 0.0]
        return float(np.median(intervals)) if len(intervals) else math.inf

    def _applied(self, theta, effort):
        expected = float(joint_torque(self._geometry, theta, self.analysis.tensions))
        return abs(effort - expected) <= self.effort_tolerance

    def _track_band(self, t, theta):
        if abs(theta - self.theta_d) < self.tolerance:
            if self._band_entry is None:
                self._band_entry = t
            if t - self._band_entry >= self.settle_window:
                if self.state != CONVERGED:
                    self.settling_time = self._band_entry - self._start
                self.state = CONVERGED
        else:
            self._band_entry = None
            if self.state == CONVERGED:
                self.state = CONVERGING  # knocked out of the band: watch again
                self.settling_time = math.nan

    def _nearest_equilibrium(self, theta):
        return min(self.analysis.equilibria, key=lambda e: abs(e.theta - theta), default=None)

    def _track_rest(self, t, theta, omega):
        nearest = self._nearest_equilibrium(theta)
        elsewhere = (nearest is not None
                     and abs(nearest.theta - self.theta_d) > self.tolerance
                     and abs(nearest.theta - theta) < max(10.0 * self.tolerance,
                                                          _NEAR_EQUILIBRIUM))
        if abs(omega) < self.rest_velocity and elsewhere:
            if self._rest_entry is None:
                self._rest_entry = t
            if t - self._rest_entry >= self.settle_window:
                self.state = DIVERGED
        else:
            self._rest_entry = None

    @property
    def consistent(self):
        """Return False when what was seen contradicts the prediction."""
        if self.prediction is None or self.prediction.converges is None:
            return True
        if self.state == CONVERGED:
            return self.prediction.converges
        if self.state == DIVERGED:
            return not self.prediction.converges
        return True

    def resting_place(self):
        """Describe where the link is: at theta_d, a joint limit, another equilibrium."""
        if self.analysis is None or math.isnan(self.theta):
            return 'unknown'
        nearest = self._nearest_equilibrium(self.theta)
        if nearest is None or abs(nearest.theta - self.theta) >= max(10.0 * self.tolerance,
                                                                     _NEAR_EQUILIBRIUM):
            return 'elsewhere'
        if abs(nearest.theta - self.theta_d) <= self.tolerance:
            return 'theta_d'
        return 'joint_limit' if nearest.kind == 'joint_limit' else 'equilibrium'
