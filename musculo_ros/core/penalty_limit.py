"""
The limit epsilon -> 0 of the penalised equation eq:peq, numerically.

The paper states (after eq:peq) that theta^epsilon converges, as
epsilon -> 0, to the solution of a bilateral obstacle problem.
:func:`epsilon_study` integrates one case for a decreasing sequence of
epsilon with :func:`musculo_ros.core.integration.simulate` (PenalisedRig's
DOP853, restarted at every limit crossing, so that each contact is
resolved whatever its stiffness 1/epsilon) and reports, for each epsilon, the
deepest penetration beyond a limit, the sup-norm difference from the
previous epsilon over the run, the observed order of convergence, and
what happens at the wall: how many contacts, and the restitution of the
first (the speed the link leaves the wall with, over the speed it hit
it with; 0 means it stays on the wall, 1 a perfectly elastic bounce).
No ROS.
"""

import dataclasses
import math
from typing import Sequence

from musculo_ros.core.config import Dynamics, RigConfig
from musculo_ros.core.integration import Crossing, simulate, TensionSchedule, Trajectories
import numpy as np
import numpy.typing as npt


@dataclasses.dataclass
class EpsilonRun:
    """One epsilon of the study."""

    epsilon: float  # rad/(N m)
    penetration: float  # rad, deepest excursion beyond a limit
    sup_difference: float  # rad, max |theta_eps - theta_previous| on the grid (nan first)
    order: float  # log(d_prev / d) / log(eps_prev / eps) (nan for the first two)
    contacts: int  # entries into a limit
    restitution: float  # first contact: omega out / -omega in (nan if it never left)
    contact_time: float  # s, time in the first contact (nan if it never left)
    steps: int  # integrator steps


def run_one(config: RigConfig, tensions: npt.ArrayLike, epsilon: float,
            times: npt.ArrayLike) -> Trajectories:
    """
    Return the run of ``config`` with ``penalty_epsilon`` = epsilon at ``times`` (s).

    :class:`~musculo_ros.core.integration.Trajectories` of one member,
    from ``config``'s (theta0, omega0) at ``times[0]`` under constant
    ``tensions`` (N).
    """
    dynamics = dataclasses.replace(config.dynamics, penalty_epsilon=float(epsilon))
    return simulate(config.geometry, dynamics, TensionSchedule.constant(tensions), times,
                    config.theta0, config.omega0)


def first_contact_depth(config: RigConfig, tensions: npt.ArrayLike, epsilon: float,
                        crossings: Sequence[Crossing], points: int = 400) -> float:
    """
    Return the deepest excursion (rad) beyond a limit in the first contact, sampled finely.

    A contact lasts about pi sqrt(epsilon I): far shorter than any time
    grid of the whole run, so it is sampled on its own, from its entry
    to its exit crossing (``crossings`` of the run from t = 0).
    """
    if len(crossings) < 2:
        return 0.0
    (t_in, _, _), (t_out, _, _) = crossings[0], crossings[1]
    times = np.concatenate([[0.0], np.linspace(t_in, t_out, points)])
    theta = run_one(config, tensions, epsilon, times).theta[0, 1:]
    dynamics = config.dynamics
    return float(max(0.0, np.max(dynamics.theta_min - theta), np.max(theta - dynamics.theta_max)))


def _wall_events(crossings: Sequence[Crossing], dynamics: Dynamics) -> tuple[int, float, float]:
    """Return (contacts, restitution, contact_time) from the crossings of a run."""
    entries = [(t, w) for t, th, w in crossings
               if (th <= dynamics.theta_min + 1e-9 and w < 0.0)
               or (th >= dynamics.theta_max - 1e-9 and w > 0.0)]
    if not entries:
        return 0, math.nan, math.nan
    first_t, first_w = entries[0]
    exits = [(t, w) for t, th, w in crossings if t > first_t]
    if not exits:
        return len(entries), math.nan, math.nan  # it stayed on the wall
    out_t, out_w = exits[0]
    return len(entries), abs(out_w) / abs(first_w), out_t - first_t


def epsilon_study(config: RigConfig, tensions: npt.ArrayLike,
                  epsilons: Sequence[float] = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6), t_end: float = 10.0,
                  samples: int = 20001) -> list[EpsilonRun]:
    """
    Integrate ``config`` from (theta0, omega0) for each epsilon; return the EpsilonRuns.

    The sup norm is taken on ``samples`` equally spaced times over
    [0, t_end] (every 0.5 ms by default).
    """
    times = np.linspace(0.0, t_end, samples)
    dynamics = config.dynamics
    runs = []
    previous = None
    for epsilon in sorted(epsilons, reverse=True):
        run = run_one(config, tensions, epsilon, times)
        theta, crossings = run.theta[0], run.crossings[0]
        penetration = float(max(0.0, np.max(dynamics.theta_min - theta),
                                np.max(theta - dynamics.theta_max),
                                first_contact_depth(config, tensions, epsilon, crossings)))
        difference = math.nan if previous is None else float(np.max(np.abs(theta - previous[1])))
        order = math.nan
        if previous is not None and runs and math.isfinite(runs[-1].sup_difference) \
                and difference > 0.0:
            order = math.log(runs[-1].sup_difference / difference) / math.log(
                previous[0] / epsilon)
        contacts, restitution, contact_time = _wall_events(crossings, dynamics)
        runs.append(EpsilonRun(epsilon, penetration, difference, order, contacts, restitution,
                               contact_time, int(run.steps[0])))
        previous = (epsilon, theta)
    return runs
