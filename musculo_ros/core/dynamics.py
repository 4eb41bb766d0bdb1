"""
The penalised equation of motion eq:peq and an integrator for it.

``I theta'' + mu theta' + <J(theta), F> + (theta - theta_max)^+ / eps
- (theta_min - theta)^+ / eps = 0`` with piecewise-constant tensions F.

:class:`PenalisedRig` integrates it with an adaptive 8th-order Runge-Kutta
method (DOP853) and answers the state at any time from the method's dense
output, so what a simulator publishes does not depend on its publish rate
or on timer jitter. The right-hand side is only continuous (not smooth)
where the link touches a joint limit, and jumps where the tensions change:
the integrator restarts exactly at every such instant so that no step
straddles one (a crossing is looked for at a few dense-output samples of
each step: a graze of under about 1e-7 rad can go unseen, costing ~1e-8 rad).
"""

import math
import time

from musculo_ros.core.model import potential_slope
import numpy as np
from scipy.integrate import DOP853
from scipy.optimize import brentq

# Dense-output samples per step used to spot a joint-limit crossing inside it.
_CROSSING_SAMPLES = 4


def penalty_torque(dynamics, theta):
    """Return the joint-limit terms of eq:peq, ``((th - th_max)^+ - (th_min - th)^+) / eps``."""
    over = np.maximum(np.asarray(theta, dtype=float) - dynamics.theta_max, 0.0)
    under = np.maximum(dynamics.theta_min - np.asarray(theta, dtype=float), 0.0)
    return (over - under) / dynamics.penalty_epsilon


def acceleration(geometry, dynamics, tensions, theta, omega):
    """Return theta'' in rad/s^2, solved from eq:peq for constant tensions F."""
    generalised_force = (dynamics.viscosity * omega
                         + potential_slope(geometry, theta, tensions)
                         + penalty_torque(dynamics, theta))
    return -generalised_force / dynamics.inertia


class PenalisedRig:
    """
    State of the rig under eq:peq, advanced in time on demand.

    ``advance(t)`` integrates up to ``t`` (times must not decrease) and
    returns ``(theta, omega)`` at exactly ``t``; ``set_tensions(F, t)``
    applies new tensions from time ``t`` on. Tensions start at zero: the
    rig is limp until it is first commanded. :meth:`hold` keeps the link
    where it is, at rest, whatever the tensions (the experimenter's hand),
    until :meth:`release`.
    """

    def __init__(self, geometry, dynamics, theta0, omega0, t0=0.0, rtol=1e-10, atol=1e-12):
        self.geometry = geometry
        self.dynamics = dynamics
        self.rtol = rtol
        self.atol = atol
        self.tensions = np.zeros(2)
        self.steps = 0
        self.held = False
        self.crossings = []  # (t, theta, omega) at every joint-limit crossing, in order
        self._limits = (dynamics.theta_min, dynamics.theta_max)
        self._restart(float(t0), np.array([theta0, omega0], dtype=float))

    @property
    def time(self):
        return self._time

    def state(self):
        """``(theta, omega)`` at :attr:`time`."""
        return float(self._state[0]), float(self._state[1])

    def torque(self):
        """Joint torque tau = -<J(theta), F> at :attr:`time`, in N m (without the penalty)."""
        return -float(potential_slope(self.geometry, self._state[0], self.tensions))

    def set_tensions(self, tensions, at_time=None):
        """Apply constant tensions F = (F1, F2) in N from ``at_time`` (default: now) on."""
        if at_time is not None:
            self.advance(at_time)
        self.tensions = np.array(tensions, dtype=float)
        self._restart(self._time, self._state.copy())

    def hold(self):
        """Hold the link at its angle, at rest, from now until :meth:`release`."""
        self.held = True
        self._state = np.array([self._state[0], 0.0])

    def release(self, at_time=None):
        """Let go of the link at ``at_time`` (default: now): it starts from rest there."""
        if at_time is not None:
            self.advance(at_time)
        self.held = False
        self._restart(self._time, self._state.copy())

    def advance(self, t, deadline=None):
        """
        Integrate to time ``t`` and return ``(theta, omega)`` there.

        With a ``deadline`` (a :func:`time.monotonic` instant) the
        integration stops at the first step that ends after it and returns
        None, the state staying where it was: a caller that must stay
        responsive (a node's callback) calls again later to go on. A stiff
        rig never holds it for longer than one step.
        """
        if t < self._time:
            raise ValueError(f'time runs forwards: asked for {t} after {self._time}')
        if self.held:
            self._time = t
            return self.state()
        while self._solver.t < t:
            self._step()
            if deadline is not None and self._solver.t < t and time.monotonic() > deadline:
                return None
        if t > self._time:
            self._state = self._piece(t)
            self._time = t
        return self.state()

    def _rhs(self, _t, y):
        return np.array([y[1], acceleration(self.geometry, self.dynamics, self.tensions,
                                            y[0], y[1])])

    def _restart(self, t, y):
        self._time = t
        self._state = y
        self._piece = None
        self._new_solver(t, y)

    def _new_solver(self, t, y):
        self._solver = DOP853(self._rhs, t, y, t_bound=math.inf, rtol=self.rtol, atol=self.atol)
        self._segment_start = t

    def _step(self):
        message = self._solver.step()
        if self._solver.status == 'failed':
            raise RuntimeError(f'integration of eq:peq failed at t = {self._solver.t}: {message}')
        self.steps += 1
        dense = self._solver.dense_output()
        crossing = self._first_crossing(dense, self._solver.t_old, self._solver.t)
        # The dense output of the last step answers every query up to its end
        # (cut at a limit crossing); queries never go back further than that.
        self._piece = dense
        if crossing is not None:
            # Restart on the limit so that no step straddles the kink of the penalty.
            state = dense(crossing)
            self.crossings.append((float(crossing), float(state[0]), float(state[1])))
            self._new_solver(crossing, state)

    def _first_crossing(self, dense, t_old, t_new):
        samples = np.linspace(t_old, t_new, _CROSSING_SAMPLES + 2)
        theta = dense(samples)[0]
        earliest = None
        for limit in self._limits:
            gap = theta - limit
            for k in range(len(samples) - 1):
                if gap[k] * gap[k + 1] < 0.0:
                    root = brentq(lambda t: dense(t)[0] - limit, samples[k], samples[k + 1],
                                  xtol=1e-15, rtol=4 * np.finfo(float).eps)
                    if root <= self._segment_start + 1e-12:
                        continue  # the crossing this segment was restarted at
                    if earliest is None or root < earliest:
                        earliest = root
                    break
        return earliest
