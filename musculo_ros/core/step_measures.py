"""
Measures of a step response on arrays: the 2 % settling time, the overshoot, a deviation.

Free of ROS. These are the textbook measures of a step, beside the
monitor's own verdict: the monitor's settling time (its band
``tolerance`` for ``settle_window``) is
:class:`musculo_ros.core.convergence.ConvergenceStateMachine`'s, and
``analyze_bag`` reports it as *the* settling time. The one here,
:func:`step_settling_time`, is the time after which the angle stays
within a share (:data:`STEP_BAND`, 2 %) of the step for good.
"""

import math

import numpy as np
import numpy.typing as npt

# The band of the step settling time: this share of the step |theta_d - theta(0)|.
STEP_BAND = 0.02


def step_band(theta_d: float, theta_start: float, share: float = STEP_BAND) -> float:
    """Return the half-width (rad) of the band of :func:`step_settling_time`: share x the step."""
    return share * abs(theta_d - theta_start)


def step_settling_time(t: npt.ArrayLike, theta: npt.ArrayLike, theta_d: float,
                       band: float) -> float:
    """
    Return the time (s, from ``t[0]``) after which ``|theta - theta_d| <= band`` to the end.

    NaN when the last sample is outside the band: not settled in the record.
    """
    t = np.asarray(t, dtype=float)
    outside = np.flatnonzero(np.abs(np.asarray(theta, dtype=float) - theta_d) > band)
    if len(outside) == 0:
        return 0.0
    last = int(outside[-1])
    if last == len(t) - 1:
        return math.nan
    return float(t[last + 1] - t[0])


def overshoot(theta: npt.ArrayLike, theta_d: float, theta_start: float) -> float:
    """Return how far (rad, >= 0) theta went past theta_d, away from where it started."""
    direction = math.copysign(1.0, theta_d - theta_start)
    return max(0.0, float(np.max((np.asarray(theta, dtype=float) - theta_d) * direction)))


def deviation(recorded: npt.ArrayLike, modelled: npt.ArrayLike) -> tuple[float, float]:
    """Return ``(rms, max)`` of |recorded - modelled| in rad."""
    difference = np.asarray(recorded, dtype=float) - np.asarray(modelled, dtype=float)
    return float(np.sqrt(np.mean(difference ** 2))), float(np.max(np.abs(difference)))
