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

Why the stepper is written here in plain Python floats rather than taken
from scipy: the simulator asks for one state a millisecond, and scipy's
``DOP853`` (NumPy arrays of two elements, a dense-output object per query)
spends most of each query on interpreter and NumPy overhead, at rest as
much as moving. The same method on floats with :mod:`math` costs a small
fraction of that a query, with nothing to compile at start-up (a JIT such
as numba would add seconds to every node start on a loaded machine, for a
gain the node does not need). The tableau is scipy's own
(:mod:`scipy.integrate._ivp.dop853_coefficients`, Hairer's DOP853), and
so are the error norm, step-size control and first-step choice; the
right-hand side is :func:`peq_derivative`, the model's
:func:`acceleration` for one state, tested against it (and compiled by
:mod:`musculo_ros.core.batch` for large batches).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
import math
import time
from typing import Any, cast, TYPE_CHECKING

from musculo_ros.core.model import FloatArray, potential_slope, RigGeometry
import numpy as np
import numpy.typing as npt
from scipy.integrate._ivp import dop853_coefficients as _dop853
from scipy.optimize import brentq

if TYPE_CHECKING:
    from musculo_ros.core.config import Dynamics

# (theta rad, omega rad/s): one state of the rig.
State = tuple[float, float]
# (theta, omega) -> (theta', theta''): eq:peq under given tensions.
Derivative = Callable[[float, float], State]
# Tensions (F1, F2) in N: a sequence or an array of two.
Tensions = Sequence[float] | npt.NDArray[np.floating[Any]]

# Dense-output samples per step used to spot a joint-limit crossing inside it.
_CROSSING_SAMPLES = 4


def penalty_torque(dynamics: Dynamics, theta: npt.ArrayLike) -> FloatArray:
    """Return the joint-limit terms of eq:peq, ``((th - th_max)^+ - (th_min - th)^+) / eps``."""
    over = np.maximum(np.asarray(theta, dtype=float) - dynamics.theta_max, 0.0)
    under = np.maximum(dynamics.theta_min - np.asarray(theta, dtype=float), 0.0)
    return (over - under) / dynamics.penalty_epsilon


def acceleration(geometry: RigGeometry, dynamics: Dynamics, tensions: npt.ArrayLike,
                 theta: float | FloatArray, omega: float | FloatArray) -> FloatArray:
    """Return theta'' in rad/s^2, solved from eq:peq for constant tensions F."""
    generalised_force = (dynamics.viscosity * omega
                         + potential_slope(geometry, theta, tensions)
                         + penalty_torque(dynamics, theta))
    return -generalised_force / dynamics.inertia


def peq_derivative(theta: float, omega: float, constants: tuple[float, ...]) -> State:
    """
    Return ``(theta', theta'')`` of eq:peq for one state, in plain floats.

    :func:`acceleration` for a single (theta, omega), written with
    :mod:`math` on floats so that it runs as it is in the interpreter (the
    simulator's integrator) and compiled by numba (the batch integrator):
    the same operations in the same order as the vectorised model, so the
    two agree to rounding (a test checks it), though not always to the bit:
    NumPy may take its sine from a SIMD library a few ULP off the C
    library's, and a compiler may fuse a multiply and an add. ``constants``
    is :attr:`ScalarModel.constants` for one geometry, dynamics and tensions.
    """
    (a0, a1, a2, a3, b0, b1, b2, b3, p0, p1, p2, p3, f1, f2, mu, inertia, eps, theta_min,
     theta_max) = constants
    half = theta / 2.0
    j1 = (a0 * math.cos(half + p0) / (2.0 * math.sqrt(b0 + 2.0 * a0 * math.sin(half + p0)))
          + a1 * math.cos(half + p1) / (2.0 * math.sqrt(b1 + 2.0 * a1 * math.sin(half + p1))))
    j2 = (a2 * math.cos(half + p2) / (2.0 * math.sqrt(b2 + 2.0 * a2 * math.sin(half + p2)))
          + a3 * math.cos(half + p3) / (2.0 * math.sqrt(b3 + 2.0 * a3 * math.sin(half + p3))))
    over = theta - theta_max
    under = theta_min - theta
    penalty = ((over if over > 0.0 else 0.0) - (under if under > 0.0 else 0.0)) / eps
    return omega, -(mu * omega + (j1 * f1 + j2 * f2) + penalty) / inertia


class ScalarModel:
    """eq:peq of one geometry and dynamics as :func:`peq_derivative` takes it."""

    def __init__(self, geometry: RigGeometry, dynamics: Dynamics) -> None:
        a, b, c = geometry.coefficients()
        # The constants of fdef, as RigGeometry computes them: A = b sqrt(a^2 + c^2),
        # B = a^2 + b^2 + c^2, and alpha.
        self._fdef: tuple[float, ...] = tuple(
            (b * np.hypot(a, c)).tolist() + (a * a + b * b + c * c).tolist()
            + geometry.alphas().tolist())
        self._dynamics = (dynamics.viscosity, dynamics.inertia, dynamics.penalty_epsilon,
                          dynamics.theta_min, dynamics.theta_max)

    def constants(self, tensions: Tensions) -> tuple[float, ...]:
        """Return the ``constants`` of :func:`peq_derivative` under tensions (F1, F2) in N."""
        return self._fdef + (float(tensions[0]), float(tensions[1])) + self._dynamics

    def potential_slope(self, theta: float, tensions: Tensions) -> float:
        """P'(theta) = <J(theta), F> in N m for one angle (rad) and tensions (F1, F2) in N."""
        # theta'' at rest and without viscosity or penalty is -P'/I: undo the division
        # exactly by asking with I = 1 (and the limits out of reach).
        constants = self._fdef + (float(tensions[0]), float(tensions[1]), 0.0, 1.0, 1.0,
                                  -math.inf, math.inf)
        return -peq_derivative(theta, 0.0, constants)[1]

    def derivative(self, tensions: Tensions) -> Derivative:
        """Return ``(theta, omega) -> (theta', theta'')`` under tensions (F1, F2) in N."""
        constants = self.constants(tensions)

        def rhs(theta: float, omega: float) -> State:
            return peq_derivative(theta, omega, constants)
        return rhs


# The DOP853 tableau as sparse rows of plain floats: ((j, a_ij), ...) for stage i.
def _sparse(row: Iterable[float]) -> tuple[tuple[int, float], ...]:
    return tuple((j, float(value)) for j, value in enumerate(row) if value != 0.0)


_STAGES = _dop853.N_STAGES  # 12; stage 12 is f(t + h, y_new), shared with the next step
_A = tuple(_sparse(_dop853.A[i, :i]) for i in range(_dop853.N_STAGES_EXTENDED))
_B = _sparse(_dop853.B)
_E3 = _sparse(_dop853.E3)
_E5 = _sparse(_dop853.E5)
_D = tuple(_sparse(row) for row in _dop853.D)
_C = tuple(float(c) for c in _dop853.C)
_SAFETY = 0.9
_MIN_FACTOR = 0.2
_MAX_FACTOR = 10.0
_ERROR_EXPONENT = -1.0 / 8.0  # -1 / (order of the error estimator + 1)


def _combine(row: Iterable[tuple[int, float]], k_theta: Sequence[float],
             k_omega: Sequence[float]) -> State:
    """Return ``(sum a_j k_theta[j], sum a_j k_omega[j])`` over a sparse row."""
    st = so = 0.0
    for j, a in row:
        st += a * k_theta[j]
        so += a * k_omega[j]
    return st, so


class _DenseStep:
    """The 7th-degree dense output of one DOP853 step, on floats."""

    __slots__ = ('t_old', 'h', 'theta0', 'omega0', 'coefficients')

    def __init__(self, t_old: float, h: float, theta0: float, omega0: float,
                 coefficients: tuple[State, ...]) -> None:
        self.t_old, self.h, self.theta0, self.omega0 = t_old, h, theta0, omega0
        self.coefficients = coefficients  # ((F_theta, F_omega) for F6, F5, ... F0)

    def __call__(self, t: float) -> State:
        """Return ``(theta, omega)`` at ``t`` inside the step."""
        x = (t - self.t_old) / self.h
        y = 1.0 - x
        theta = omega = 0.0
        odd = False
        for c_theta, c_omega in self.coefficients:
            theta += c_theta
            omega += c_omega
            factor = y if odd else x
            theta *= factor
            omega *= factor
            odd = not odd
        return theta + self.theta0, omega + self.omega0


class _Dop853:
    """
    DOP853 on a two-dimensional autonomous system of floats.

    The method of Hairer's DOP853 as scipy implements it (the same
    tableau, error norm, step-size controller and first step), without
    arrays: ``step()`` takes one accepted step, ``dense()`` returns its
    dense output. ``t_old``/``t`` bound the last step.
    """

    def __init__(self, rhs: Derivative, t: float, theta: float, omega: float, rtol: float,
                 atol: float) -> None:
        self.rhs = rhs
        self.rtol, self.atol = rtol, atol
        self.t, self.theta, self.omega = t, theta, omega
        self.t_old: float | None = None
        self.f = rhs(theta, omega)
        self.h_abs = self._first_step()
        self._k: tuple[list[float], list[float]] | None = None
        self._old: tuple[float, float, float, float, State] | None = None

    def _first_step(self) -> float:
        # Hairer, Norsett & Wanner, Solving ODEs I, II.4, as scipy's select_initial_step.
        rtol, atol, rhs = self.rtol, self.atol, self.rhs
        theta, omega = self.theta, self.omega
        f_theta, f_omega = self.f
        scale_t, scale_o = atol + abs(theta) * rtol, atol + abs(omega) * rtol
        d0 = math.sqrt(((theta / scale_t) ** 2 + (omega / scale_o) ** 2) / 2.0)
        d1 = math.sqrt(((f_theta / scale_t) ** 2 + (f_omega / scale_o) ** 2) / 2.0)
        h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
        g_theta, g_omega = rhs(theta + h0 * f_theta, omega + h0 * f_omega)
        d2 = math.sqrt((((g_theta - f_theta) / scale_t) ** 2
                        + ((g_omega - f_omega) / scale_o) ** 2) / 2.0) / h0
        if d1 <= 1e-15 and d2 <= 1e-15:
            h1 = max(1e-6, h0 * 1e-3)
        else:
            h1 = (0.01 / max(d1, d2)) ** (1.0 / 8.0)
        return min(100.0 * h0, h1)

    def step(self) -> None:
        """Take one accepted step; raise RuntimeError if the step size underflows."""
        rhs, rtol, atol = self.rhs, self.rtol, self.atol
        t, theta, omega = self.t, self.theta, self.omega
        min_step = 10.0 * abs(math.nextafter(t, math.inf) - t)
        h = max(self.h_abs, min_step)
        rejected = False
        while True:
            if h < min_step:
                raise RuntimeError(f'integration of eq:peq failed at t = {t}: '
                                   'the step size fell below the spacing of floats')
            t_new = t + h
            h = t_new - t
            k_theta = [self.f[0]]
            k_omega = [self.f[1]]
            for stage in range(1, _STAGES):
                st, so = _combine(_A[stage], k_theta, k_omega)
                dt, do = rhs(theta + st * h, omega + so * h)
                k_theta.append(dt)
                k_omega.append(do)
            st, so = _combine(_B, k_theta, k_omega)
            theta_new, omega_new = theta + h * st, omega + h * so
            f_new = rhs(theta_new, omega_new)
            k_theta.append(f_new[0])
            k_omega.append(f_new[1])
            scale_t = atol + max(abs(theta), abs(theta_new)) * rtol
            scale_o = atol + max(abs(omega), abs(omega_new)) * rtol
            e5_t, e5_o = _combine(_E5, k_theta, k_omega)
            e3_t, e3_o = _combine(_E3, k_theta, k_omega)
            e5 = (e5_t / scale_t) ** 2 + (e5_o / scale_o) ** 2
            e3 = (e3_t / scale_t) ** 2 + (e3_o / scale_o) ** 2
            error = 0.0 if e5 == 0.0 and e3 == 0.0 else h * e5 / math.sqrt(
                (e5 + 0.01 * e3) * 2.0)
            if error < 1.0:
                factor = _MAX_FACTOR if error == 0.0 else min(
                    _MAX_FACTOR, _SAFETY * error ** _ERROR_EXPONENT)
                if rejected:
                    factor = min(1.0, factor)
                self.h_abs = h * factor
                break
            h *= max(_MIN_FACTOR, _SAFETY * error ** _ERROR_EXPONENT)
            rejected = True
        self._old = (t, theta, omega, h, self.f)
        self._k = (k_theta, k_omega)
        self.t_old, self.t, self.theta, self.omega, self.f = t, t_new, theta_new, omega_new, f_new

    def dense(self) -> _DenseStep:
        """Return the dense output of the last step (three more evaluations)."""
        assert self._old is not None and self._k is not None, 'dense() before a step()'
        t_old, theta_old, omega_old, h, f_old = self._old
        k_theta, k_omega = list(self._k[0]), list(self._k[1])
        for stage in range(_STAGES + 1, _dop853.N_STAGES_EXTENDED):
            st, so = _combine(_A[stage], k_theta, k_omega)
            dt, do = self.rhs(theta_old + st * h, omega_old + so * h)
            k_theta.append(dt)
            k_omega.append(do)
        d_theta, d_omega = self.theta - theta_old, self.omega - omega_old
        coefficients = [(d_theta, d_omega),
                        (h * f_old[0] - d_theta, h * f_old[1] - d_omega),
                        (2.0 * d_theta - h * (self.f[0] + f_old[0]),
                         2.0 * d_omega - h * (self.f[1] + f_old[1]))]
        for row in _D:
            st, so = _combine(row, k_theta, k_omega)
            coefficients.append((h * st, h * so))
        return _DenseStep(t_old, h, theta_old, omega_old, tuple(reversed(coefficients)))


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

    # Set by _restart and _new_solver.
    _time: float
    _state: State
    _piece: _DenseStep | None
    _solver: _Dop853
    _segment_start: float

    def __init__(self, geometry: RigGeometry, dynamics: Dynamics, theta0: float, omega0: float,
                 t0: float = 0.0, rtol: float = 1e-10, atol: float = 1e-12) -> None:
        self.geometry = geometry
        self.dynamics = dynamics
        self.rtol = rtol
        self.atol = atol
        self.tensions = np.zeros(2)
        self.steps = 0
        self.held = False
        # (t, theta, omega) at every joint-limit crossing, in order
        self.crossings: list[tuple[float, float, float]] = []
        self._limits = (dynamics.theta_min, dynamics.theta_max)
        self._model = ScalarModel(geometry, dynamics)
        self._rhs = self._model.derivative(self.tensions)
        self._restart(float(t0), (float(theta0), float(omega0)))

    @property
    def time(self) -> float:
        return self._time

    def state(self) -> State:
        """``(theta, omega)`` at :attr:`time`."""
        return self._state

    def torque(self) -> float:
        """Joint torque tau = -<J(theta), F> at :attr:`time`, in N m (without the penalty)."""
        return -self._model.potential_slope(self._state[0], self._tension_values)

    def set_tensions(self, tensions: npt.ArrayLike, at_time: float | None = None) -> None:
        """Apply constant tensions F = (F1, F2) in N from ``at_time`` (default: now) on."""
        if at_time is not None:
            self.advance(at_time)
        self.tensions = np.array(tensions, dtype=float)
        self._rhs = self._model.derivative(self.tensions)
        self._restart(self._time, self._state)

    def hold(self) -> None:
        """Hold the link at its angle, at rest, from now until :meth:`release`."""
        self.held = True
        self._state = (self._state[0], 0.0)

    def release(self, at_time: float | None = None) -> None:
        """Let go of the link at ``at_time`` (default: now): it starts from rest there."""
        if at_time is not None:
            self.advance(at_time)
        self.held = False
        self._restart(self._time, self._state)

    def advance(self, t: float, deadline: float | None = None) -> State | None:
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
            return self._state
        while self._solver.t < t:
            self._step()
            if deadline is not None and self._solver.t < t and time.monotonic() > deadline:
                return None
        if t > self._time:
            # Later than the last restart: a step was taken, so there is a piece.
            assert self._piece is not None
            self._state = self._piece(t)
            self._time = t
        return self._state

    @property
    def _tension_values(self) -> State:
        return (float(self.tensions[0]), float(self.tensions[1]))

    def _restart(self, t: float, state: State) -> None:
        self._time = t
        self._state = state
        self._piece = None
        self._new_solver(t, state)

    def _new_solver(self, t: float, state: State) -> None:
        self._solver = _Dop853(self._rhs, t, state[0], state[1], self.rtol, self.atol)
        self._segment_start = t

    def _step(self) -> None:
        self._solver.step()
        self.steps += 1
        dense = self._solver.dense()
        crossing = self._first_crossing(dense, cast(float, self._solver.t_old), self._solver.t)
        # The dense output of the last step answers every query up to its end
        # (cut at a limit crossing); queries never go back further than that.
        self._piece = dense
        if crossing is not None:
            # Restart on the limit so that no step straddles the kink of the penalty.
            state = dense(crossing)
            self.crossings.append((float(crossing), state[0], state[1]))
            self._new_solver(crossing, state)

    def _first_crossing(self, dense: _DenseStep, t_old: float, t_new: float) -> float | None:
        count = _CROSSING_SAMPLES + 1
        samples = [t_old + (t_new - t_old) * k / count for k in range(count)] + [t_new]
        theta = [dense(s)[0] for s in samples]
        earliest: float | None = None
        for limit in self._limits:
            for k in range(len(samples) - 1):
                if (theta[k] - limit) * (theta[k + 1] - limit) < 0.0:
                    root = brentq(lambda t: dense(t)[0] - limit, samples[k], samples[k + 1],
                                  xtol=1e-15, rtol=4 * np.finfo(float).eps)
                    if root <= self._segment_start + 1e-12:
                        continue  # the crossing this segment was restarted at
                    if earliest is None or root < earliest:
                        earliest = root
                    break
        return earliest
