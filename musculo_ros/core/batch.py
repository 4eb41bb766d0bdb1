"""
Many trajectories of eq:peq at once: a vectorised adaptive Runge-Kutta integrator.

:func:`integrate_many` advances N initial states (theta, omega) under the
same constant tensions to a common end time with the Dormand-Prince
5(4) pair, vectorised with NumPy across the trajectories: every array
operation of a stage works on all the trajectories still running, and
each trajectory keeps its own step size, so that one in stiff contact
with a joint limit (a penalty stiffness of 1/epsilon) takes small steps
without slowing the others down. The error of each step is measured
against ``atol + rtol |y|`` per component (RMS of theta and omega), as
scipy does, and the step size follows a PI controller.

Why this design, rather than a compiled loop: the right-hand side is
the model's own vectorised ``acceleration`` (one definition of eq:peq
for the simulator, the monitor and this), NumPy is already a dependency,
and across 10^4 to 10^5 trajectories the interpreter's cost per step is
spread over the whole array. The penalty is only continuous where the
link touches a limit: the error control shortens the steps around the
kink, which an explicit method of order 5 handles at the tolerances
used here (tested against a reference that restarts at every crossing).

A large batch (:data:`COMPILED_FROM` trajectories or more) runs instead
on :attr:`Engine.COMPILED`: the same method, step control and order of
operations, compiled by numba, one trajectory after another on every
core (a thread each, without the GIL), each step calling :func:`peq_reduced`: the
simulator's :func:`musculo_ros.core.dynamics.peq_derivative` (the
model's ``acceleration`` for one state, written with :mod:`math`) on one
sine and one cosine instead of eight. It is faster on a large batch (the
figures are in the performance page, from ``bench/results.json``). The
compilation takes about a second; numba caches it (``cache=True``, keyed
on the CPU it was compiled for), so that only the first process on a
machine pays it. Not worth it for a small batch, and never paid by a
node (nothing imports numba until a large batch asks for it). Without
numba every batch runs on NumPy.

What the two engines share is the method, not the bits: NumPy may take
its sine and cosine from a SIMD library (SVML on AVX-512, a few ULP from
the C library's that numba calls), and a compiler may contract a
multiply and an add into one FMA. Where a step's error estimate lies
within rounding of 1, one engine accepts the step the other rejects, so
their step counts differ by a few per cent at most (most in stiff
contact) and their end states by no more than their errors against a
reference; a test checks both bounds, and none asks the two for the same bits.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
import enum
import math
import time
import types
from typing import Any, TYPE_CHECKING

from musculo_ros.core.dynamics import acceleration, ScalarModel, State
from musculo_ros.core.model import FloatArray, RigGeometry
import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from musculo_ros.core.config import Dynamics

# Step counts per trajectory.
CountArray = npt.NDArray[np.int64]

# Dormand-Prince 5(4) (Hairer, Norsett, Wanner, Solving ODEs I, table 5.2).
_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
)
_B = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84)
# Fifth- minus fourth-order weights; the last one multiplies the FSAL stage.
_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)
_SAFETY = 0.9
_MIN_FACTOR = 0.2
_MAX_FACTOR = 5.0
# PI step control exponents for an order-5 pair (Hairer & Wanner, II.4).
_ALPHA = 0.7 / 5
_BETA = 0.4 / 5


@dataclass
class BatchResult:
    """End states of a batch, and what it cost."""

    theta: np.ndarray  # rad, at t_end
    omega: np.ndarray  # rad/s, at t_end
    steps: np.ndarray  # accepted steps per trajectory
    rejected: np.ndarray  # rejected steps per trajectory

    @property
    def evaluations(self) -> CountArray:
        """Right-hand-side evaluations per trajectory (six a step tried, FSAL, plus one)."""
        return 6 * (self.steps + self.rejected) + 1


class Engine(enum.Enum):
    """What runs a batch."""

    NUMPY = 'numpy'  # vectorised across the trajectories
    COMPILED = 'compiled'  # numba, one trajectory at a time on every core


# The longest step (s) by default. A bound, not what sets the steps: the error control
# does, and at rest the explicit method's stability holds them to some 0.1 s in the
# paper's cases. A bound of 0.05 s once set the steps at rest and cost half the
# evaluations of a basin map.
MAX_STEP = 1.0

# Trajectories from which a batch runs compiled by default: where the compilation
# (seconds, once a process) costs less than the compiled engine saves on the batch;
# bench/bench_batch.py measures both.
COMPILED_FROM = 10000


def default_engine(count: int) -> Engine:
    """Return the engine for a batch of ``count`` trajectories (NumPy without numba)."""
    if count < COMPILED_FROM:
        return Engine.NUMPY
    try:
        import numba  # noqa: F401
    except ImportError:
        return Engine.NUMPY
    return Engine.COMPILED


def integrate_many(geometry: RigGeometry, dynamics: Dynamics, tensions: npt.ArrayLike,
                   theta0: npt.ArrayLike, omega0: npt.ArrayLike, t_end: float,
                   rtol: float = 1e-9, atol: float = 1e-11, first_step: float = 1e-4,
                   max_step: float = MAX_STEP, max_steps: int = 10 ** 6,
                   engine: Engine | None = None) -> BatchResult:
    """
    Integrate eq:peq from every (theta0[i], omega0[i]) to ``t_end`` under ``tensions``.

    Returns a :class:`BatchResult`. ``engine`` (an :class:`Engine`;
    default :func:`default_engine`) only decides how fast. Raises
    RuntimeError if a trajectory needs more than ``max_steps`` steps (it
    would stall the batch).
    """
    theta = np.array(theta0, dtype=float).ravel()
    omega = np.broadcast_to(np.asarray(omega0, dtype=float), theta.shape).copy()
    count = theta.size
    tensions = np.asarray(tensions, dtype=float)
    if (engine or default_engine(count)) is Engine.COMPILED:
        constants = ScalarModel(geometry, dynamics).constants(tensions)
        return _integrate_compiled(theta, omega, float(t_end), constants, float(rtol),
                                   float(atol), float(first_step), float(max_step),
                                   int(max_steps))

    def rhs(th: FloatArray, om: FloatArray, members: CountArray) -> tuple[FloatArray, FloatArray]:
        return om, acceleration(geometry, dynamics, tensions, th, om)

    return _dopri5(rhs, theta, omega, float(t_end), rtol, atol, first_step, max_step, max_steps)


# eq:peq's right-hand side for the trajectories ``members`` (indices into the batch),
# at their states (theta, omega): the members may be different rigs (integrate_rigs).
MemberDerivative = Callable[[FloatArray, FloatArray, CountArray], tuple[FloatArray, FloatArray]]


def _dopri5(rhs: MemberDerivative, theta: FloatArray, omega: FloatArray, t_end: float,
            rtol: float, atol: float, first_step: float, max_step: float,
            max_steps: int) -> BatchResult:
    """Run the NumPy engine: Dormand-Prince 5(4) across the batch, each member its own step."""
    count = theta.size
    t = np.zeros(count)
    h = np.full(count, float(first_step))
    previous_error = np.ones(count)
    steps = np.zeros(count, dtype=np.int64)
    rejected = np.zeros(count, dtype=np.int64)

    # FSAL: the derivative at the start of each trajectory's next step.
    k_theta, k_omega = rhs(theta, omega, np.arange(count))
    active = np.flatnonzero(t < t_end)
    while active.size:
        if int(steps[active].max(initial=0) + rejected[active].max(initial=0)) > max_steps:
            raise RuntimeError(f'a trajectory needed more than {max_steps} steps')
        th, om = theta[active], omega[active]
        step = np.minimum(h[active], t_end - t[active])
        kt = [k_theta[active]]
        ko = [k_omega[active]]
        for stage in range(1, 6):
            row = _A[stage]
            st = th + step * sum(a * k for a, k in zip(row, kt))
            so = om + step * sum(a * k for a, k in zip(row, ko))
            dt, do = rhs(st, so, active)
            kt.append(dt)
            ko.append(do)
        new_th = th + step * sum(b * k for b, k in zip(_B, kt))
        new_om = om + step * sum(b * k for b, k in zip(_B, ko))
        last_t, last_o = rhs(new_th, new_om, active)
        kt.append(last_t)
        ko.append(last_o)
        err_t = step * sum(e * k for e, k in zip(_E, kt))
        err_o = step * sum(e * k for e, k in zip(_E, ko))
        scale_t = atol + rtol * np.maximum(np.abs(th), np.abs(new_th))
        scale_o = atol + rtol * np.maximum(np.abs(om), np.abs(new_om))
        error = np.sqrt(0.5 * ((err_t / scale_t) ** 2 + (err_o / scale_o) ** 2))
        accept = error <= 1.0
        safe_error = np.maximum(error, 1e-10)
        factor = np.where(
            accept,
            _SAFETY * safe_error ** -_ALPHA * previous_error[active] ** _BETA,
            _SAFETY * safe_error ** -0.2)
        factor = np.clip(factor, _MIN_FACTOR, np.where(accept, _MAX_FACTOR, 1.0))
        done = active[accept]
        theta[done] = new_th[accept]
        omega[done] = new_om[accept]
        k_theta[done] = last_t[accept]
        k_omega[done] = last_o[accept]
        t[done] = np.where(step[accept] >= t_end - t[done], t_end, t[done] + step[accept])
        previous_error[done] = np.maximum(error[accept], 1e-4)
        steps[done] += 1
        rejected[active[~accept]] += 1
        h[active] = np.minimum(step * factor, max_step)
        active = active[t[active] < t_end]
    return BatchResult(theta, omega, steps, rejected)


def integrate_rigs(geometries: Sequence[RigGeometry], dynamics: Sequence[Dynamics],
                   tensions: npt.ArrayLike, theta0: npt.ArrayLike, omega0: npt.ArrayLike,
                   t_end: float, rtol: float = 1e-9, atol: float = 1e-11,
                   first_step: float = 1e-4, max_step: float = 0.05,
                   max_steps: int = 10 ** 6) -> BatchResult:
    """
    Integrate M different rigs at once: rig i from (theta0[i], omega0[i]) under tensions[i].

    ``geometries[i]``, ``dynamics[i]`` and ``tensions[i]`` (N, shape (M, 2))
    are rig i's; the NumPy engine of :func:`integrate_many`, with the
    same method and step control, each member its own rig (a Monte Carlo
    over uncertain rigs: design_sweep's robustness). The right-hand side
    is the model's own ``acceleration`` evaluated on the members' stacked
    constants, so that eq:peq has one definition here too.
    """
    # Needed at run time here (the module imports it only for its hints).
    from musculo_ros.core.config import Dynamics as RigDynamics
    count = len(geometries)
    tensions = np.asarray(tensions, dtype=float).reshape(count, 2)
    if len(dynamics) != count:
        raise ValueError(f'{count} geometries but {len(dynamics)} dynamics')
    theta = np.array(np.broadcast_to(np.asarray(theta0, dtype=float), (count,)))
    omega = np.array(np.broadcast_to(np.asarray(omega0, dtype=float), (count,)))
    # fdef's constants (A, B, alpha), (M, 4) each, of the validated geometries.
    constants = tuple(np.stack([g._fdef_constants[k] for g in geometries]) for k in range(3))
    # Arrays where Dynamics holds floats: the model's functions broadcast them.
    stacked: dict[str, Any] = {
        name: np.array([getattr(d, name) for d in dynamics], dtype=float)
        for name in ('inertia', 'viscosity', 'theta_min', 'theta_max', 'penalty_epsilon')}

    def rhs(th: FloatArray, om: FloatArray, members: CountArray) -> tuple[FloatArray, FloatArray]:
        # A RigGeometry holding the members' constants, one row each: its model
        # functions broadcast a row per angle. Built without __post_init__, since
        # every row comes from a geometry that passed it.
        rows = object.__new__(RigGeometry)
        object.__setattr__(rows, '_fdef_constants', tuple(c[members] for c in constants))
        members_dynamics = RigDynamics(**{name: value[members]
                                          for name, value in stacked.items()})
        return om, acceleration(rows, members_dynamics, tensions[members], th, om)

    return _dopri5(rhs, theta, omega, float(t_end), rtol, atol, first_step, max_step, max_steps)


# A batch run in chunks (integrate_in_chunks) returns to Python between chunks at
# about this interval (s): a signal is then handled, and progress shown, within it.
CHUNK_SECONDS = 0.25
# The bounds of a chunk (trajectories): 64 stiff ones (in contact with a limit) take
# some 0.3 s on two loaded cores; 16384 easy ones keep both cores busy for a while.
CHUNK_MIN, CHUNK_MAX = 64, 16384


def integrate_in_chunks(geometry: RigGeometry, dynamics: Dynamics, tensions: npt.ArrayLike,
                        theta0: npt.ArrayLike, omega0: npt.ArrayLike, t_end: float,
                        progress: Callable[[int], object] | None = None,
                        chunk: int | None = None, engine: Engine | None = None,
                        **options: Any) -> BatchResult:
    """
    Integrate the batch as :func:`integrate_many` does, in chunks, back in Python between.

    One call of the compiled engine runs to its end unless a signal handler
    raises (a handler that only notes the signal waits for it); in chunks
    of about :data:`CHUNK_SECONDS`
    (sized from the time the last one took) a tool stops at once and can
    show progress. ``progress(done)`` is called after each chunk with the
    trajectories done so far. ``chunk`` fixes the chunk size instead. The
    engine is chosen for the whole batch; since each trajectory keeps its
    own step control, the chunks give exactly the results of one call
    (a test compares them). ``options`` are those of :func:`integrate_many`.
    """
    theta = np.array(theta0, dtype=float).ravel()
    omega = np.broadcast_to(np.asarray(omega0, dtype=float), theta.shape).copy()
    count = theta.size
    engine = engine or default_engine(count)
    parts: list[BatchResult] = []
    size = chunk or CHUNK_MIN
    start = 0
    while start < count:
        end = min(start + size, count)
        began = time.perf_counter()
        parts.append(integrate_many(geometry, dynamics, tensions, theta[start:end],
                                    omega[start:end], t_end, engine=engine, **options))
        took = time.perf_counter() - began
        if chunk is None:
            # At most twice as large each time: a stiff part of the grid may follow.
            size = int(min(max(size * CHUNK_SECONDS / max(took, 1e-6), CHUNK_MIN),
                           2 * size, CHUNK_MAX))
        start = end
        if progress is not None:
            progress(start)
    if not parts:
        return integrate_many(geometry, dynamics, tensions, theta, omega, t_end, engine=engine,
                              **options)
    return BatchResult(*(np.concatenate([getattr(part, name) for part in parts])
                         for name in ('theta', 'omega', 'steps', 'rejected')))


# --- the compiled engine -------------------------------------------------------------
# Written out stage by stage, each sum in the order of the NumPy engine's, so that the
# two differ only by rounding (see the module docstring); compiled on first use in a
# process (see _compiled), or loaded from numba's cache (cache=True). That cache is
# safe to share: numba keys each entry on the CPU it was compiled for (name and
# features, or NUMBA_CPU_NAME), on the function's bytecode, and on the modification
# time and size of this file. Its one blind spot is a change in another file, which
# it does not see: so everything the compiled engine runs (the right-hand side, the
# tableau, the step control) lives in this file.

_A21, = _A[1]
_A31, _A32 = _A[2]
_A41, _A42, _A43 = _A[3]
_A51, _A52, _A53, _A54 = _A[4]
_A61, _A62, _A63, _A64, _A65 = _A[5]
_B1, _, _B3, _B4, _B5, _B6 = _B
_E1, _, _E3, _E4, _E5, _E6, _E7 = _E


def reduced_constants(constants: tuple[float, ...]) -> tuple[float, ...]:
    """
    Return the constants of :func:`peq_reduced` from those of ``peq_derivative``.

    ``constants`` is :meth:`ScalarModel.constants`. With s = sin(theta/2)
    and c = cos(theta/2), sin(theta/2 + alpha) = s cos(alpha) + c sin(alpha)
    and cos(theta/2 + alpha) = c cos(alpha) - s sin(alpha): each term of
    eq:peq's potential slope, A cos(.) / (2 sqrt(B + 2 A sin(.))) times its
    tension, becomes (u c - v s) / sqrt(w + x s + y c), with the geometry,
    the tensions and the division by the inertia folded into u, v, w, x, y.
    """
    (*fdef, f1, f2, mu, inertia, eps, theta_min, theta_max) = constants
    big_a, big_b, alpha = fdef[0:4], fdef[4:8], fdef[8:12]
    reduced: list[float] = []
    for big_a_i, big_b_i, alpha_i, tension in zip(big_a, big_b, alpha, (f1, f1, f2, f2)):
        cos_alpha, sin_alpha = math.cos(alpha_i), math.sin(alpha_i)
        reduced += [-tension * big_a_i * cos_alpha / inertia,
                    -tension * big_a_i * sin_alpha / inertia,
                    4.0 * big_b_i, 8.0 * big_a_i * cos_alpha, 8.0 * big_a_i * sin_alpha]
    return tuple(reduced) + (-mu / inertia, -1.0 / (eps * inertia), theta_min, theta_max)


def peq_reduced(theta: float, omega: float, constants: tuple[float, ...]) -> State:
    """
    Return ``(theta', theta'')`` of eq:peq, as ``peq_derivative`` does, on one sine and cosine.

    ``peq_derivative`` takes a sine and a cosine of theta/2 + alpha for each
    of the four segments (eight); this one takes those of theta/2 alone and
    the rest from the angle-sum identities, the geometry's angles folded into
    ``constants`` (:func:`reduced_constants`). The same function, rounded
    otherwise (a test bounds the difference); the compiled engine's
    right-hand side, where it cuts the cost of an evaluation to about a third.
    """
    (u0, v0, w0, x0, y0, u1, v1, w1, x1, y1, u2, v2, w2, x2, y2, u3, v3, w3, x3, y3,
     viscous, stiffness, theta_min, theta_max) = constants
    s = math.sin(0.5 * theta)
    c = math.cos(0.5 * theta)
    slope = ((u0 * c - v0 * s) / math.sqrt(w0 + x0 * s + y0 * c)
             + (u1 * c - v1 * s) / math.sqrt(w1 + x1 * s + y1 * c)
             + (u2 * c - v2 * s) / math.sqrt(w2 + x2 * s + y2 * c)
             + (u3 * c - v3 * s) / math.sqrt(w3 + x3 * s + y3 * c))
    over = theta - theta_max
    under = theta_min - theta
    penalty = (over if over > 0.0 else 0.0) - (under if under > 0.0 else 0.0)
    return omega, viscous * omega + slope + stiffness * penalty


def _one_trajectory(theta: float, omega: float, t_end: float, constants: tuple[float, ...],
                    rtol: float, atol: float, first_step: float, max_step: float,
                    max_steps: int) -> tuple[float, float, int, int, bool]:
    """Integrate one trajectory as integrate_many does; return (theta, omega, steps, rejected)."""
    rhs = peq_reduced
    t = 0.0
    h = first_step
    previous_error = 1.0
    steps = rejected = 0
    kt1, ko1 = rhs(theta, omega, constants)
    while t < t_end:
        if steps + rejected > max_steps:
            return theta, omega, steps, rejected, False
        # min(h, t_end - t), written out as are the min, max and squares below: numba
        # compiles its min, max and x ** 2 as functions of their own (a few tenths of a
        # second of the first call). Each as Python's min or max picks, NaN alike.
        step = t_end - t if t_end - t < h else h
        kt2, ko2 = rhs(theta + step * (_A21 * kt1), omega + step * (_A21 * ko1), constants)
        kt3, ko3 = rhs(theta + step * (_A31 * kt1 + _A32 * kt2),
                       omega + step * (_A31 * ko1 + _A32 * ko2), constants)
        kt4, ko4 = rhs(theta + step * (_A41 * kt1 + _A42 * kt2 + _A43 * kt3),
                       omega + step * (_A41 * ko1 + _A42 * ko2 + _A43 * ko3), constants)
        kt5, ko5 = rhs(theta + step * (_A51 * kt1 + _A52 * kt2 + _A53 * kt3 + _A54 * kt4),
                       omega + step * (_A51 * ko1 + _A52 * ko2 + _A53 * ko3 + _A54 * ko4),
                       constants)
        kt6, ko6 = rhs(theta + step * (_A61 * kt1 + _A62 * kt2 + _A63 * kt3 + _A64 * kt4
                                       + _A65 * kt5),
                       omega + step * (_A61 * ko1 + _A62 * ko2 + _A63 * ko3 + _A64 * ko4
                                       + _A65 * ko5), constants)
        new_theta = theta + step * (_B1 * kt1 + _B3 * kt3 + _B4 * kt4 + _B5 * kt5 + _B6 * kt6)
        new_omega = omega + step * (_B1 * ko1 + _B3 * ko3 + _B4 * ko4 + _B5 * ko5 + _B6 * ko6)
        kt7, ko7 = rhs(new_theta, new_omega, constants)
        err_t = step * (_E1 * kt1 + _E3 * kt3 + _E4 * kt4 + _E5 * kt5 + _E6 * kt6 + _E7 * kt7)
        err_o = step * (_E1 * ko1 + _E3 * ko3 + _E4 * ko4 + _E5 * ko5 + _E6 * ko6 + _E7 * ko7)
        scale_t = atol + rtol * (abs(new_theta) if abs(new_theta) > abs(theta) else abs(theta))
        scale_o = atol + rtol * (abs(new_omega) if abs(new_omega) > abs(omega) else abs(omega))
        ratio_t, ratio_o = err_t / scale_t, err_o / scale_o
        error = math.sqrt(0.5 * (ratio_t * ratio_t + ratio_o * ratio_o))
        safe_error = 1e-10 if 1e-10 > error else error
        if error <= 1.0:
            factor = _SAFETY * safe_error ** -_ALPHA * previous_error ** _BETA
            largest = _MAX_FACTOR
            theta, omega = new_theta, new_omega
            kt1, ko1 = kt7, ko7
            t = t_end if step >= t_end - t else t + step
            previous_error = 1e-4 if 1e-4 > error else error
            steps += 1
        else:
            factor = _SAFETY * safe_error ** -0.2
            largest = 1.0
            rejected += 1
        factor = _MIN_FACTOR if _MIN_FACTOR > factor else factor
        factor = largest if largest < factor else factor
        h = max_step if max_step < step * factor else step * factor
    return theta, omega, steps, rejected, True


def _run_batch(theta0: FloatArray, omega0: FloatArray, t_end: float,
               constants: tuple[float, ...], rtol: float, atol: float, first_step: float,
               max_step: float, max_steps: int, theta: FloatArray, omega: FloatArray,
               steps: CountArray, rejected: CountArray, finished: npt.NDArray[np.bool_]
               ) -> None:
    """
    Integrate every trajectory of a chunk, one after another, into the arrays given.

    The results go into ``theta`` ... ``finished``, the caller's (see
    _integrate_compiled): allocating them here would compile numba's
    ``np.empty`` for three dtypes, some 0.3 s of the first call.
    """
    for i in range(theta0.size):
        theta[i], omega[i], steps[i], rejected[i], finished[i] = _one_trajectory(
            theta0[i], omega0[i], t_end, constants, rtol, atol, first_step, max_step,
            max_steps)


_COMPILED: dict[str, Any] = {}


def _compiled() -> tuple[Callable[..., Any], int]:
    """Return the compiled chunk function and the threads to run it on (compiled once)."""
    if not _COMPILED:
        import numba
        # Each function is compiled from a copy that sees the compiled versions of the
        # ones it calls under their own names; the module's own names stay the Python
        # functions. numba finds a copy's cache by its code's file, name and line, as it
        # would the original's.
        namespace = dict(globals())

        def compile_in_namespace(function: Callable[..., Any], inner: bool = True) -> Any:
            copy = types.FunctionType(function.__code__, namespace, function.__name__,
                                      function.__defaults__)
            copy.__qualname__ = function.__qualname__
            # nogil: the threads of _integrate_compiled run it at once. An inner function
            # (called only by compiled code) needs neither the wrappers through which
            # Python or C would call it nor a cache entry of its own (the cached
            # _run_batch holds its code): theirs were some 0.4 s of the first call.
            # no_*_wrapper are options of numba's CPU target that its hints for njit
            # leave out, hence the dict.
            options: dict[str, Any] = {'cache': not inner, 'nogil': True,
                                       'no_cpython_wrapper': inner, 'no_cfunc_wrapper': inner}
            compiled = numba.njit(**options)(copy)
            namespace[function.__name__] = compiled
            return compiled
        compile_in_namespace(peq_reduced)
        compile_in_namespace(_one_trajectory)
        _COMPILED['run'] = compile_in_namespace(_run_batch, inner=False)
        # numba's own count (NUMBA_NUM_THREADS, by default the CPUs this process may use;
        # numba.config sets its names at import, where mypy does not see them).
        _COMPILED['threads'] = int(getattr(numba.config, 'NUMBA_NUM_THREADS'))
    return _COMPILED['run'], _COMPILED['threads']


# Trajectories a thread of the compiled engine takes at a time: small, since the stiff
# ones (in contact with a limit) lie together in a grid and one core must not get them
# all; large enough that handing them out (some microseconds) costs nothing.
_THREAD_CHUNK = 64


def _integrate_compiled(theta: FloatArray, omega: FloatArray, t_end: float,
                        constants: tuple[float, ...], rtol: float, atol: float,
                        first_step: float, max_step: float, max_steps: int) -> BatchResult:
    """
    Run the batch compiled, in chunks handed to the next free thread, each without the GIL.

    Python threads rather than numba's ``parallel=True``: the same
    scheduling (one trajectory per core at a time, chunk by chunk), and a
    compilation that takes a second less.
    """
    run, threads = _compiled()
    arguments = (t_end, reduced_constants(constants), rtol, atol, first_step, max_step,
                 max_steps)
    count = theta.size
    result = BatchResult(np.empty(count), np.empty(count), np.empty(count, np.int64),
                         np.empty(count, np.int64))
    finished = np.empty(count, np.bool_)

    def chunk(start: int) -> None:
        part = slice(start, start + _THREAD_CHUNK)
        run(theta[part], omega[part], *arguments, result.theta[part], result.omega[part],
            result.steps[part], result.rejected[part], finished[part])
    starts = range(0, count, _THREAD_CHUNK)
    if threads > 1 and len(starts) > 1:
        pool = ThreadPoolExecutor(min(threads, len(starts)))
        try:
            list(pool.map(chunk, starts))  # list: an exception in a thread is raised here
        finally:
            # On an exception (KeyboardInterrupt too) the chunks not yet begun are
            # dropped: the call ends after those running, not after the whole batch.
            pool.shutdown(cancel_futures=True)
    else:
        for start in starts:
            chunk(start)
    if not finished.all():
        raise RuntimeError(f'a trajectory needed more than {max_steps} steps')
    return result
