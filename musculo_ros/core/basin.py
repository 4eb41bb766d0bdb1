"""
Where the rig goes from a grid of initial states: the basin of theta_d, simulated.

:func:`basin_grid` integrates eq:peq from every (theta, omega) of an
N x M grid under the tensions the commander would apply
(:func:`musculo_ros.core.batch.integrate_in_chunks`) and :func:`classify`
sorts the end states: at theta_d, at another equilibrium, at a joint
limit, or not settled by the end time. :func:`energy_estimate` is the
monitor's lower bound on the basin (the energy V = I omega^2/2 + P
below the lowest barrier, inside the barriers), to draw over it. No ROS.
"""

from dataclasses import dataclass
import enum

from musculo_ros.core.batch import integrate_in_chunks
from musculo_ros.core.model import potential
import numpy as np

# An end state counts as at rest below this speed (rad/s) ...
REST_VELOCITY = 1e-3
# ... and as at an equilibrium within this distance of it (rad).
NEAR = 1e-3


class EndClass(enum.IntEnum):
    """Where a trajectory ends; the value is its code in the map."""

    THETA_D = 0
    OTHER_EQUILIBRIUM = 1
    JOINT_LIMIT = 2
    NOT_SETTLED = 3

    def __str__(self):
        return self.name.lower()


@dataclass
class BasinMap:
    """A simulated basin: the grid, the class of each end state, and the counts."""

    theta: np.ndarray  # (N,) initial angles, rad
    omega: np.ndarray  # (M,) initial velocities, rad/s
    classes: np.ndarray  # (M, N) EndClass codes
    end_theta: np.ndarray  # (M, N) rad
    end_omega: np.ndarray  # (M, N) rad/s
    t_end: float
    evaluations: np.ndarray  # (M, N) right-hand-side evaluations

    def counts(self):
        return {str(c): int(np.count_nonzero(self.classes == c)) for c in EndClass}

    @property
    def fraction(self):
        """Share of the grid that reaches theta_d."""
        return float(np.count_nonzero(self.classes == EndClass.THETA_D)) / self.classes.size


def classify(analysis, theta, omega, near=NEAR, rest_velocity=REST_VELOCITY):
    """
    Return the :class:`EndClass` codes of end states (theta, omega), arrays of one shape.

    A state faster than ``rest_velocity`` has not settled; a state at rest
    within ``near`` of theta_d is at theta_d, of a joint-limit rest point
    at the limit, of another equilibrium there; at rest anywhere else it
    has not settled either (it is still creeping).
    """
    theta = np.asarray(theta, dtype=float)
    omega = np.asarray(omega, dtype=float)
    classes = np.full(theta.shape, int(EndClass.NOT_SETTLED))
    resting = np.abs(omega) < rest_velocity
    claimed = np.zeros(theta.shape, dtype=bool)
    for equilibrium in analysis.equilibria:
        here = resting & ~claimed & (np.abs(theta - equilibrium.theta) < near)
        if abs(equilibrium.theta - analysis.theta_d) < near:
            code = EndClass.THETA_D
        elif equilibrium.kind == 'joint_limit':
            code = EndClass.JOINT_LIMIT
        else:
            code = EndClass.OTHER_EQUILIBRIUM
        classes[here] = int(code)
        claimed |= here
    return classes


def energy_estimate(analysis, geometry, dynamics, theta, omega):
    """
    Return where the monitor's energy estimate puts (theta, omega) inside the basin.

    True where theta lies between the barriers around theta_d and
    V = I omega^2 / 2 + P(theta) - P(theta_d) is below the lowest barrier:
    such a state cannot leave, since the viscosity only dissipates V. All
    False where theta_d has no basin (it is not a stable equilibrium).
    """
    theta = np.asarray(theta, dtype=float)
    omega = np.asarray(omega, dtype=float)
    if analysis.basin is None:
        return np.zeros(np.broadcast(theta, omega).shape, dtype=bool)
    lo, hi = analysis.basin
    energy = 0.5 * dynamics.inertia * omega ** 2 + potential(
        geometry, theta, analysis.theta_d, analysis.tensions)
    return (theta >= lo) & (theta <= hi) & (energy < analysis.energy_margin)


def basin_grid(config, analysis, grid=(200, 200), omega_max=5.0, t_end=10.0, rtol=1e-7,
               atol=1e-9, progress=None, chunk=None, engine=None):
    """
    Simulate eq:peq from an N x M grid of (theta, omega) and classify the end states.

    theta spans the joint range, omega [-omega_max, omega_max]; the
    tensions are those of ``analysis`` (the commander's v(theta_d)). The
    grid runs in chunks: ``progress(done)`` hears of each, with the
    trajectories done so far; ``chunk`` and ``engine`` as in
    :func:`musculo_ros.core.batch.integrate_in_chunks`.
    """
    n, m = grid
    dynamics = config.dynamics
    theta = np.linspace(dynamics.theta_min, dynamics.theta_max, n)
    omega = np.linspace(-omega_max, omega_max, m)
    theta_grid, omega_grid = np.meshgrid(theta, omega)
    result = integrate_in_chunks(config.geometry, dynamics, analysis.tensions,
                                 theta_grid.ravel(), omega_grid.ravel(), t_end,
                                 progress=progress, chunk=chunk, engine=engine, rtol=rtol,
                                 atol=atol)
    shape = theta_grid.shape
    end_theta = result.theta.reshape(shape)
    end_omega = result.omega.reshape(shape)
    return BasinMap(theta, omega, classify(analysis, end_theta, end_omega), end_theta,
                    end_omega, t_end, result.evaluations.reshape(shape))
