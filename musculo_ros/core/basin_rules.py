"""
The basin test and where the link came to rest: one home for both, free of ROS.

- :func:`in_basin`: whether an angle lies between the barriers around
  theta_d (a basin end at a joint limit is no barrier);
- :func:`below_barrier`: the energy test on top of it, whose states cannot
  leave the basin; :func:`predict` says from it what the theory expects
  of a run;
- :func:`resting_place`: where a state is, at rest or not. The monitor
  (to tell a rest elsewhere from an approach), ``analyze_bag`` (where a
  recorded run ended) and ``basin_map`` (where a simulated one ended) all
  ask this one function, with the monitor's ``tolerance`` and
  ``rest_velocity``.
"""

from dataclasses import dataclass
import math
from typing import Optional

from musculo_ros.core.config import Dynamics
from musculo_ros.core.model import potential, RigGeometry
from musculo_ros.core.stability import StabilityAnalysis
from musculo_ros.core.vocabulary import EquilibriumKind, ExactVerdict, RestingPlace
import numpy as np
import numpy.typing as npt

# Where a link at rest is. At theta_d means within ``tolerance`` of it: the
# monitor's band, so that a link resting there is one the monitor calls (or
# will call) converged, and one resting just outside it, however slowly it
# still creeps in (or, from an unstable theta_d, out), is not. At another
# equilibrium means within near_equilibrium(tolerance): ten tolerances, and
# 1e-2 rad at least, because a rest elsewhere is what the monitor calls a
# divergence on a measured angle: an encoder quantises it (3.8e-4 rad at
# 16,384 counts), and a link on a limit rests on the penalty's rest point,
# which the model knows only up to the rig's real wall. A simulated end state
# that has settled lies orders of magnitude closer than either, so these
# rules move none of basin_map's settled states.
NEAR_EQUILIBRIUM = 1e-2


@dataclass(frozen=True)
class Prediction:
    """What the theory says of the current command from the state it started in."""

    converges: Optional[bool]  # None: no prediction either way
    reason: str


def in_basin(analysis: StabilityAnalysis, dynamics: Dynamics,
             theta: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """
    Return where theta lies in the basin of theta_d, an array of theta's shape.

    A basin end at a joint limit is no barrier: the penalty of eq:peq holds
    the link in, and it may go past the limit and come back. All False
    where theta_d has no basin (it is not a stable interior equilibrium).
    """
    theta = np.asarray(theta, dtype=float)
    if analysis.basin is None:
        return np.zeros(theta.shape, dtype=bool)
    lo, hi = analysis.basin
    above = np.ones(theta.shape, dtype=bool) if lo <= dynamics.theta_min else theta >= lo
    below = np.ones(theta.shape, dtype=bool) if hi >= dynamics.theta_max else theta <= hi
    return np.asarray(above & below)


def below_barrier(analysis: StabilityAnalysis, geometry: RigGeometry, dynamics: Dynamics,
                  theta: npt.ArrayLike, omega: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """
    Return where (theta, omega) cannot leave the basin of theta_d: its energy test.

    True where theta is :func:`in_basin` and the energy V = I omega^2 / 2
    + P(theta) - P(theta_d), with the penalty's own energy beyond a joint
    limit, is below the lowest barrier (``analysis.energy_margin``): the
    viscosity only dissipates V, so such a state stays in. All False where
    theta_d has no basin.
    """
    theta, omega = np.broadcast_arrays(np.asarray(theta, dtype=float),
                                       np.asarray(omega, dtype=float))
    if analysis.basin is None:
        return np.zeros(theta.shape, dtype=bool)
    beyond = (np.maximum(theta - dynamics.theta_max, 0.0)
              + np.maximum(dynamics.theta_min - theta, 0.0))
    energy = (0.5 * dynamics.inertia * omega ** 2
              + potential(geometry, theta, analysis.theta_d, analysis.tensions)
              + 0.5 * beyond ** 2 / dynamics.penalty_epsilon)
    return np.asarray(in_basin(analysis, dynamics, theta) & (energy < analysis.energy_margin))


def predict(analysis: StabilityAnalysis, geometry: RigGeometry, dynamics: Dynamics, theta: float,
            omega: float) -> Prediction:
    """
    Predict convergence to theta_d from (theta, omega) under constant tensions.

    True if theta_d is exactly asymptotically stable and the state is
    :func:`below_barrier`; False if theta_d is unstable; None otherwise:
    from beyond a barrier, or with more energy, the link may or may not get
    there.
    """
    if analysis.exact_verdict is ExactVerdict.DEGENERATE:
        return Prediction(None, "P''(theta_d) = 0: no local prediction")
    if analysis.exact_verdict is ExactVerdict.UNSTABLE:
        return Prediction(False, "P''(theta_d) < 0: theta_d is unstable")
    if analysis.basin is None:
        return Prediction(None, 'theta_d is no interior equilibrium of these tensions')
    if not in_basin(analysis, dynamics, theta):
        return Prediction(None, f'theta = {theta:.4f} rad starts beyond a potential barrier')
    if not below_barrier(analysis, geometry, dynamics, theta, omega):
        return Prediction(None, 'starts with more energy than the lowest barrier')
    return Prediction(True, 'starts inside the basin of a stable theta_d')


def near_equilibrium(tolerance: float) -> float:
    """Return how near (rad) an equilibrium a link at rest must be to rest there."""
    return max(10.0 * tolerance, NEAR_EQUILIBRIUM)


def resting_place(analysis: StabilityAnalysis, theta: float, omega: float, tolerance: float,
                  rest_velocity: float) -> RestingPlace:
    """
    Say where the state (theta, omega) is, for the tensions of ``analysis``.

    UNKNOWN if either is NaN; MOVING unless |omega| < ``rest_velocity``.
    At rest: THETA_D within ``tolerance`` of theta_d; else the place of the
    nearest equilibrium if it lies within :func:`near_equilibrium` and is
    not theta_d's own (JOINT_LIMIT or EQUILIBRIUM by its kind); else
    ELSEWHERE: at rest at no equilibrium, so still creeping.
    """
    if math.isnan(theta) or math.isnan(omega):
        return RestingPlace.UNKNOWN
    if not abs(omega) < rest_velocity:
        return RestingPlace.MOVING
    if abs(theta - analysis.theta_d) < tolerance:
        return RestingPlace.THETA_D
    nearest = min(analysis.equilibria, key=lambda e: abs(e.theta - theta), default=None)
    if (nearest is None or abs(nearest.theta - theta) >= near_equilibrium(tolerance)
            or abs(nearest.theta - analysis.theta_d) < tolerance):
        return RestingPlace.ELSEWHERE
    return (RestingPlace.JOINT_LIMIT if nearest.kind is EquilibriumKind.JOINT_LIMIT
            else RestingPlace.EQUILIBRIUM)
