"""
The limit epsilon -> 0 of the penalised equation eq:peq, numerically.

The paper states (after eq:peq) that theta^epsilon converges, as
epsilon -> 0, to the solution of a bilateral obstacle problem.
:func:`epsilon_study` integrates one case for a decreasing sequence of
epsilon with :class:`musculo_ros.core.dynamics.PenalisedRig` (DOP853,
restarted at every limit crossing, so that each contact is resolved
whatever its stiffness 1/epsilon) and reports, for each epsilon, the
deepest penetration beyond a limit, the sup-norm difference from the
previous epsilon over the run, the observed order of convergence, and
what happens at the wall: how many contacts, and the restitution of the
first (the speed the link leaves the wall with, over the speed it hit
it with; 0 means it stays on the wall, 1 a perfectly elastic bounce).
No ROS.
"""

import dataclasses
import math

from musculo_ros.core.dynamics import PenalisedRig
import numpy as np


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


def run_one(config, tensions, epsilon, times):
    """Return ``(theta(times), rig)`` of ``config`` with ``penalty_epsilon`` = epsilon."""
    rig = _rig(config, tensions, epsilon)
    theta = np.array([rig.advance(t)[0] for t in times])
    return theta, rig


def _rig(config, tensions, epsilon):
    dynamics = dataclasses.replace(config.dynamics, penalty_epsilon=float(epsilon))
    rig = PenalisedRig(config.geometry, dynamics, config.theta0, config.omega0)
    rig.set_tensions(tensions)
    return rig


def first_contact_depth(config, tensions, epsilon, crossings, points=400):
    """
    Return the deepest excursion (rad) beyond a limit in the first contact, sampled finely.

    A contact lasts about pi sqrt(epsilon I): far shorter than any time
    grid of the whole run, so it is sampled on its own, from its entry
    to its exit crossing.
    """
    if len(crossings) < 2:
        return 0.0
    (t_in, _, _), (t_out, _, _) = crossings[0], crossings[1]
    rig = _rig(config, tensions, epsilon)
    dynamics = config.dynamics
    depth = 0.0
    for t in np.linspace(t_in, t_out, points):
        theta = rig.advance(t)[0]
        depth = max(depth, dynamics.theta_min - theta, theta - dynamics.theta_max)
    return float(depth)


def _wall_events(rig, dynamics):
    """Return (contacts, restitution, contact_time) from the crossings of a run."""
    entries = [(t, w) for t, th, w in rig.crossings
               if (th <= dynamics.theta_min + 1e-9 and w < 0.0)
               or (th >= dynamics.theta_max - 1e-9 and w > 0.0)]
    if not entries:
        return 0, math.nan, math.nan
    first_t, first_w = entries[0]
    exits = [(t, w) for t, th, w in rig.crossings if t > first_t]
    if not exits:
        return len(entries), math.nan, math.nan  # it stayed on the wall
    out_t, out_w = exits[0]
    return len(entries), abs(out_w) / abs(first_w), out_t - first_t


def epsilon_study(config, tensions, epsilons=(1e-2, 1e-3, 1e-4, 1e-5, 1e-6), t_end=10.0,
                  samples=20001):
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
        theta, rig = run_one(config, tensions, epsilon, times)
        penetration = float(max(0.0, np.max(dynamics.theta_min - theta),
                                np.max(theta - dynamics.theta_max),
                                first_contact_depth(config, tensions, epsilon, rig.crossings)))
        difference = math.nan if previous is None else float(np.max(np.abs(theta - previous[1])))
        order = math.nan
        if previous is not None and runs and math.isfinite(runs[-1].sup_difference) \
                and difference > 0.0:
            order = math.log(runs[-1].sup_difference / difference) / math.log(
                previous[0] / epsilon)
        contacts, restitution, contact_time = _wall_events(rig, dynamics)
        runs.append(EpsilonRun(epsilon, penetration, difference, order, contacts, restitution,
                               contact_time, rig.steps))
        previous = (epsilon, theta)
    return runs
