"""
One interface to the integrators of eq:peq: states at sample times, and end states of a batch.

Two engines integrate the penalised equation of motion, and everything
that integrates it goes through one of them:

- :class:`musculo_ros.core.dynamics.PenalisedRig` (DOP853 on floats, with
  dense output, restarted at every change of the tensions and at every
  crossing of a joint limit, so that no step straddles the kink of the
  penalty). ``sim_rig`` drives it directly through its streaming
  interface (``set_tensions``, ``hold``, ``release``, ``advance`` with a
  deadline): that interface is this module's engine, not a second one.
  :func:`simulate` drives the same class through the same calls for a
  recorded run's samples: ``analyze_bag``'s model and fit
  (:mod:`musculo_ros.core.run_analysis`), the epsilon study
  (:mod:`musculo_ros.core.penalty_limit`) and the figures' theta(t)
  (:mod:`musculo_ros.tools.figures`).
- :func:`musculo_ros.core.batch.integrate_in_chunks` (vectorised DOPRI5,
  or compiled by numba for a large batch): many trajectories under one
  constant tension to one end time. :func:`end_states` is it, for the
  basin maps (:mod:`musculo_ros.core.basin`).

No ROS.
"""

from dataclasses import dataclass, replace
import math
from typing import Callable, Optional

from musculo_ros.core.batch import BatchResult, Engine, integrate_in_chunks
from musculo_ros.core.config import Dynamics
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.model import RigGeometry
import numpy as np
import numpy.typing as npt

# The tolerances of a comparison with a record: PenalisedRig's own defaults, far
# below any encoder's resolution.
COMPARE_RTOL, COMPARE_ATOL = 1e-10, 1e-12

# A joint-limit crossing: (t s, theta rad, omega rad/s) where the integration restarted.
Crossing = tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class TensionSchedule:
    """
    Piecewise-constant tensions: ``tensions[k]`` (N, shape (2,)) act from ``times[k]`` (s) on.

    The first tensions also act before ``times[0]``: a run that starts
    earlier than its first setpoint's arrival is already under it (a rig
    loaded from its first sample on).
    """

    times: np.ndarray  # (K,) s, not decreasing
    tensions: np.ndarray  # (K, 2) N

    @classmethod
    def constant(cls, tensions: npt.ArrayLike, start: float = -math.inf) -> 'TensionSchedule':
        """Return the schedule of ``tensions`` (F1, F2) in N acting from ``start`` on."""
        return cls(np.array([float(start)]), np.asarray(tensions, dtype=float).reshape(1, 2))

    def tensions_at(self, t: float) -> np.ndarray:
        """Return the tensions (2,) in force at time ``t``."""
        index = max(int(np.searchsorted(self.times, t, side='right')) - 1, 0)
        return self.tensions[index]

    def changes_within(self, start: float, end: float) -> list[int]:
        """Return the indices of changes strictly inside (start, end)."""
        return [k for k, at in enumerate(self.times) if start < at < end]


@dataclass(frozen=True, eq=False)
class Trajectories:
    """
    States of P members of one run at the sample times, and what each integration met.

    ``theta`` and ``omega`` have shape (P, T) for the T times ``t``;
    ``crossings[p]`` are member p's joint-limit crossings (where it
    restarted), ``steps[p]`` its accepted DOP853 steps.
    """

    t: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    crossings: tuple[tuple[Crossing, ...], ...]
    steps: np.ndarray


def simulate(geometry: RigGeometry, dynamics: Dynamics, schedule: TensionSchedule,
             t: npt.ArrayLike, theta0: npt.ArrayLike, omega0: npt.ArrayLike, *,
             inertia: Optional[npt.ArrayLike] = None, viscosity: Optional[npt.ArrayLike] = None,
             start_time: Optional[float] = None, rtol: float = COMPARE_RTOL,
             atol: float = COMPARE_ATOL) -> Trajectories:
    """
    Integrate eq:peq from ``(theta0, omega0)`` at ``start_time`` and return the states at ``t``.

    ``start_time`` defaults to ``t[0]``; the times ``t`` (s) must not
    decrease nor come before it. ``theta0``, ``omega0``, ``inertia`` and
    ``viscosity`` may be arrays of P members (default: the values of
    ``dynamics``), broadcast together; each member is integrated on its
    own by :class:`~musculo_ros.core.dynamics.PenalisedRig`, which
    restarts at every change of ``schedule`` and at every joint-limit
    crossing of that member. The states at the samples come from the
    dense output (no step is cut short to hit a sample). Raises
    ValueError on times out of order and RuntimeError when an
    integration fails (its step size underflows).
    """
    times = np.asarray(t, dtype=float).ravel()
    if times.size == 0:
        raise ValueError('simulate needs at least one sample time')
    start = float(times[0]) if start_time is None else float(start_time)
    if np.any(np.diff(times) < 0.0) or times[0] < start:
        raise ValueError('the sample times must not decrease nor come before the start')
    members = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, dtype=float)) for x in (
        theta0, omega0, dynamics.inertia if inertia is None else inertia,
        dynamics.viscosity if viscosity is None else viscosity)))
    count = members[0].size
    theta = np.empty((count, times.size))
    omega = np.empty((count, times.size))
    crossings = []
    steps = np.empty(count, dtype=np.int64)
    changes = schedule.changes_within(start, float(times[-1]))
    for p, (th0, om0, inertia_p, viscosity_p) in enumerate(zip(*(m.ravel() for m in members))):
        member = dynamics if (inertia_p == dynamics.inertia
                              and viscosity_p == dynamics.viscosity) else replace(
            dynamics, inertia=float(inertia_p), viscosity=float(viscosity_p))
        rig = PenalisedRig(geometry, member, th0, om0, t0=start, rtol=rtol, atol=atol)
        rig.set_tensions(schedule.tensions_at(start))
        pending = iter(changes)
        change = next(pending, None)
        for j, at in enumerate(times):
            while change is not None and schedule.times[change] <= at:
                # A setpoint that repeats the tensions in force changes nothing.
                if not np.array_equal(schedule.tensions[change], rig.tensions):
                    rig.set_tensions(schedule.tensions[change], float(schedule.times[change]))
                change = next(pending, None)
            state = rig.advance(float(at))
            # No deadline was given, so advance always reaches the sample.
            assert state is not None
            theta[p, j], omega[p, j] = state
        crossings.append(tuple(rig.crossings))
        steps[p] = rig.steps
    return Trajectories(times, theta, omega, tuple(crossings), steps)


def end_states(geometry: RigGeometry, dynamics: Dynamics, tensions: npt.ArrayLike,
               theta0: npt.ArrayLike, omega0: npt.ArrayLike, t_end: float, *,
               rtol: float = 1e-9, atol: float = 1e-11, engine: Optional[Engine] = None,
               progress: Optional[Callable[[int], None]] = None,
               chunk: Optional[int] = None) -> BatchResult:
    """
    Return the states at ``t_end`` (s) of eq:peq from every ``(theta0[i], omega0[i])`` at 0.

    Under constant ``tensions`` (N), by
    :func:`musculo_ros.core.batch.integrate_in_chunks` (``engine``,
    ``progress`` and ``chunk`` as there): the vectorised or compiled
    DOPRI5, which shortens its steps around a contact rather than
    restarting there.
    """
    return integrate_in_chunks(geometry, dynamics, tensions, theta0, omega0, t_end,
                               progress=progress, chunk=chunk, engine=engine, rtol=rtol,
                               atol=atol)
