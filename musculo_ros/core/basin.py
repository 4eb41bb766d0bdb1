"""
Where the rig goes from a grid of initial states: the basin of theta_d, simulated.

:func:`basin_grid` integrates eq:peq from every (theta, omega) of an
N x M grid under the tensions the commander would apply
(:func:`musculo_ros.core.integration.end_states`) and sorts the end
states by :func:`musculo_ros.core.basin_rules.resting_place`, the
monitor's own rule: at theta_d, at another equilibrium, at a joint limit,
at rest elsewhere, or still moving at the end time. The monitor's energy
estimate of the basin, to draw over it, is
:func:`musculo_ros.core.basin_rules.below_barrier`. No ROS.
"""

from dataclasses import dataclass
from typing import Callable, Optional

from musculo_ros.core.basin_rules import resting_place
from musculo_ros.core.batch import Engine
from musculo_ros.core.config import RigConfig
from musculo_ros.core.integration import end_states
from musculo_ros.core.node_parameters import MONITOR_DEFAULTS
from musculo_ros.core.stability import StabilityAnalysis
from musculo_ros.core.vocabulary import RestingPlace
import numpy as np

# The places of the map in the order of their codes (the index): the first four
# keep the codes, and so the colours, of the map's classes before they were
# resting places.
PLACES = (RestingPlace.THETA_D, RestingPlace.EQUILIBRIUM, RestingPlace.JOINT_LIMIT,
          RestingPlace.MOVING, RestingPlace.ELSEWHERE, RestingPlace.UNKNOWN)
CODES = {place: code for code, place in enumerate(PLACES)}


@dataclass
class BasinMap:
    """A simulated basin: the grid, the resting place of each end state, and the counts."""

    theta: np.ndarray  # (N,) initial angles, rad
    omega: np.ndarray  # (M,) initial velocities, rad/s
    classes: np.ndarray  # (M, N) CODES of the resting places of the end states
    end_theta: np.ndarray  # (M, N) rad
    end_omega: np.ndarray  # (M, N) rad/s
    t_end: float
    evaluations: np.ndarray  # (M, N) right-hand-side evaluations

    def counts(self) -> dict[str, int]:
        """Return the number of end states at each place, keyed by the place's value."""
        return {place.value: int(np.count_nonzero(self.classes == CODES[place]))
                for place in PLACES}

    @property
    def fraction(self) -> float:
        """Share of the grid that reaches theta_d."""
        return (float(np.count_nonzero(self.classes == CODES[RestingPlace.THETA_D]))
                / self.classes.size)


def basin_grid(config: RigConfig, analysis: StabilityAnalysis, grid: tuple[int, int] = (200, 200),
               omega_max: float = 5.0, t_end: float = 10.0, rtol: float = 1e-7,
               atol: float = 1e-9, progress: Optional[Callable[[int], None]] = None,
               chunk: Optional[int] = None, engine: Optional[Engine] = None,
               tolerance: float = MONITOR_DEFAULTS['tolerance'],
               rest_velocity: float = MONITOR_DEFAULTS['rest_velocity']) -> BasinMap:
    """
    Simulate eq:peq from an N x M grid of (theta, omega) and place the end states.

    theta spans the joint range, omega [-omega_max, omega_max]; the
    tensions are those of ``analysis`` (the commander's v(theta_d)). The
    grid runs in chunks: ``progress(done)`` hears of each, with the
    trajectories done so far; ``chunk`` and ``engine`` as in
    :func:`musculo_ros.core.integration.end_states`. ``tolerance`` (rad)
    and ``rest_velocity`` (rad/s) are the monitor's, for
    :func:`musculo_ros.core.basin_rules.resting_place`.
    """
    n, m = grid
    dynamics = config.dynamics
    theta = np.linspace(dynamics.theta_min, dynamics.theta_max, n)
    omega = np.linspace(-omega_max, omega_max, m)
    theta_grid, omega_grid = np.meshgrid(theta, omega)
    result = end_states(config.geometry, dynamics, analysis.tensions, theta_grid.ravel(),
                        omega_grid.ravel(), t_end, progress=progress, chunk=chunk,
                        engine=engine, rtol=rtol, atol=atol)
    shape = theta_grid.shape
    end_theta = result.theta.reshape(shape)
    end_omega = result.omega.reshape(shape)
    classes = np.array([CODES[resting_place(analysis, end, speed, tolerance, rest_velocity)]
                        for end, speed in zip(end_theta.ravel().tolist(),
                                              end_omega.ravel().tolist())],
                       dtype=int).reshape(shape)
    return BasinMap(theta, omega, classes, end_theta, end_omega, t_end,
                    result.evaluations.reshape(shape))
