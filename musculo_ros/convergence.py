"""
Watching a run converge, and checking what is seen against the theory.

:class:`ConvergenceTracker` is the stability monitor's core, free of ROS:
it is fed commands (theta_d with the analysis of the tensions applied)
and joint states (time, theta, omega), and says which state the run is
in, how long it took to settle, and whether that is consistent with the
prediction of :mod:`musculo_ros.stability`.
"""

from dataclasses import dataclass
import math

from musculo_ros.model import joint_torque, potential

WAITING = 'waiting'
CONVERGING = 'converging'
CONVERGED = 'converged'
DIVERGED = 'diverged'
STALE = 'stale'

# A link resting this far (or farther) from theta_d has settled somewhere else,
# even where that is no equilibrium the analysis found (rad, at least).
_ELSEWHERE_MIN_DISTANCE = 1e-2


@dataclass
class Prediction:
    """What the theory says of the current command from the state it started in."""

    converges: bool  # None: the exact criterion is degenerate, no prediction
    reason: str


def predict(analysis, geometry, theta, omega, inertia):
    """
    Predict convergence to theta_d from (theta, omega) under constant tensions.

    Converges if theta_d is exactly asymptotically stable and the state
    lies in its energy basin: theta in the basin interval and the energy
    V = I omega^2/2 + P(theta) below the lowest barrier.
    """
    if analysis.exact_verdict == 'degenerate':
        return Prediction(None, "P''(theta_d) = 0: no local prediction")
    if analysis.exact_verdict == 'unstable':
        return Prediction(False, "P''(theta_d) < 0: theta_d is unstable")
    lo, hi = analysis.basin
    if not lo <= theta <= hi:
        return Prediction(False, f'theta = {theta:.4f} rad starts outside the basin '
                                 f'[{lo:.4f}, {hi:.4f}]')
    energy = 0.5 * inertia * omega * omega + float(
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
    commanded F; any state, where the rig reports no effort) to the entry
    into that band. ``diverged``: the link left the
    basin it started in, or came to rest (|omega| < rest_velocity for
    ``settle_window``) away from theta_d.
    """

    def __init__(self, tolerance, settle_window, rest_velocity):
        self.tolerance = tolerance
        self.settle_window = settle_window
        self.rest_velocity = rest_velocity
        self.state = WAITING
        self.analysis = None
        self.prediction = None
        self.settling_time = math.nan
        self.theta = math.nan
        self.omega = math.nan
        self._geometry = None
        self._inertia = None
        self._stale = False
        self._reset_run()

    def _reset_run(self):
        self._start = None
        self._last_time = None
        self._band_entry = None
        self._rest_entry = None
        self._started_in_basin = False
        self.settling_time = math.nan
        self.state = STALE if self._stale else WAITING

    @property
    def theta_d(self):
        return math.nan if self.analysis is None else self.analysis.theta_d

    @property
    def error(self):
        return self.theta - self.theta_d

    def command(self, analysis, geometry, inertia):
        """Take a new command: theta_d with the analysis of the tensions now applied."""
        self.analysis = analysis
        self._geometry = geometry
        self._inertia = inertia
        self.prediction = None
        self._reset_run()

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
        self.theta, self.omega = theta, omega
        self._last_time = t
        if self.analysis is None:
            return self.state
        if self._start is None:
            if effort is not None and not self._applied(theta, effort):
                return self.state  # the rig has not taken the command yet
            self._start = t
            self.prediction = predict(self.analysis, self._geometry, theta, omega,
                                      self._inertia)
            basin = self.analysis.basin
            self._started_in_basin = basin is not None and basin[0] <= theta <= basin[1]
            self.state = CONVERGING
        if self.state == DIVERGED:
            return self.state
        self._track_band(t, theta)
        self._track_rest(t, theta, omega)
        basin = self.analysis.basin
        if self._started_in_basin and self.prediction.converges and not (
                basin[0] <= theta <= basin[1]):
            self.state = DIVERGED
        return self.state

    def _applied(self, theta, effort):
        expected = float(joint_torque(self._geometry, theta, self.analysis.tensions))
        scale = sum(abs(f) for f in self.analysis.tensions) * self._geometry.L0
        return abs(effort - expected) <= 1e-9 * scale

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

    def _track_rest(self, t, theta, omega):
        distance = abs(theta - self.theta_d)
        far = distance >= max(10.0 * self.tolerance, _ELSEWHERE_MIN_DISTANCE)
        if abs(omega) < self.rest_velocity and far:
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
        """Describe where a diverged run rests: a joint limit, an equilibrium, or nowhere known."""
        if self.analysis is None or math.isnan(self.theta):
            return 'unknown'
        nearest = min(self.analysis.equilibria, key=lambda e: abs(e.theta - self.theta),
                      default=None)
        if nearest is not None and abs(nearest.theta - self.theta) < max(
                10.0 * self.tolerance, _ELSEWHERE_MIN_DISTANCE):
            return 'joint_limit' if nearest.kind == 'joint_limit' else 'equilibrium'
        return 'elsewhere'
