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
core (``prange``), each step calling the simulator's
:func:`musculo_ros.core.dynamics.peq_derivative` compiled (the model's
``acceleration`` for one state, written with :mod:`math`). It is faster
on a large batch (the figures are in the performance page, from
``bench/results.json``), after a compilation of some seconds in each
process: not worth it for a small batch, and never paid by a node
(nothing imports numba until a large batch asks for it). Without numba
every batch runs on NumPy.

What the two engines share is the method, not the bits: NumPy may take
its sine and cosine from a SIMD library (SVML on AVX-512, a few ULP from
the C library's that numba calls), and a compiler may contract a
multiply and an add into one FMA. Where a step's error estimate lies
within rounding of 1, one engine accepts the step the other rejects, so
their step counts differ by a few per cent at most (most in stiff
contact) and their end states by no more than their errors against a
reference; a test checks both bounds, and none asks the two for the same bits.
"""

from dataclasses import dataclass
import enum
import math
import time

from musculo_ros.core.dynamics import acceleration, peq_derivative, ScalarModel
import numpy as np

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
    def evaluations(self):
        """Right-hand-side evaluations per trajectory (six a step tried, FSAL, plus one)."""
        return 6 * (self.steps + self.rejected) + 1


class Engine(enum.Enum):
    """What runs a batch."""

    NUMPY = 'numpy'  # vectorised across the trajectories
    COMPILED = 'compiled'  # numba, one trajectory at a time on every core


# Trajectories from which a batch runs compiled by default: where the compilation
# (seconds, once a process) costs less than the compiled engine saves on the batch;
# bench/bench_batch.py measures both.
COMPILED_FROM = 10000


def default_engine(count):
    """Return the engine for a batch of ``count`` trajectories (NumPy without numba)."""
    if count < COMPILED_FROM:
        return Engine.NUMPY
    try:
        import numba  # noqa: F401
    except ImportError:
        return Engine.NUMPY
    return Engine.COMPILED


def integrate_many(geometry, dynamics, tensions, theta0, omega0, t_end, rtol=1e-9,
                   atol=1e-11, first_step=1e-4, max_step=0.05, max_steps=10 ** 6,
                   engine=None):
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
    t = np.zeros(count)
    h = np.full(count, float(first_step))
    previous_error = np.ones(count)
    steps = np.zeros(count, dtype=np.int64)
    rejected = np.zeros(count, dtype=np.int64)

    def rhs(th, om):
        return om, acceleration(geometry, dynamics, tensions, th, om)

    # FSAL: the derivative at the start of each trajectory's next step.
    k_theta, k_omega = rhs(theta, omega)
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
            dt, do = rhs(st, so)
            kt.append(dt)
            ko.append(do)
        new_th = th + step * sum(b * k for b, k in zip(_B, kt))
        new_om = om + step * sum(b * k for b, k in zip(_B, ko))
        last_t, last_o = rhs(new_th, new_om)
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


# A batch run in chunks (integrate_in_chunks) returns to Python between chunks at
# about this interval (s): a signal is then handled, and progress shown, within it.
CHUNK_SECONDS = 0.25
# The bounds of a chunk (trajectories): 64 stiff ones (in contact with a limit) take
# some 0.3 s on two loaded cores; 16384 easy ones keep both cores busy for a while.
CHUNK_MIN, CHUNK_MAX = 64, 16384


def integrate_in_chunks(geometry, dynamics, tensions, theta0, omega0, t_end, progress=None,
                        chunk=None, engine=None, **options):
    """
    Integrate the batch as :func:`integrate_many` does, in chunks, back in Python between.

    The compiled engine holds the interpreter for all of one call, so that
    a signal waits for its end; in chunks of about :data:`CHUNK_SECONDS`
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
    parts = []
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
# two differ only by rounding (see the module docstring); compiled on first use (see
# _compiled). No cache=True: numba compiles in each process for the CPU it runs on
# (or NUMBA_CPU_NAME), so no cache can hand one CPU's machine code to another.

_A21, = _A[1]
_A31, _A32 = _A[2]
_A41, _A42, _A43 = _A[3]
_A51, _A52, _A53, _A54 = _A[4]
_A61, _A62, _A63, _A64, _A65 = _A[5]
_B1, _, _B3, _B4, _B5, _B6 = _B
_E1, _, _E3, _E4, _E5, _E6, _E7 = _E


def _one_trajectory(rhs, theta, omega, t_end, constants, rtol, atol, first_step, max_step,
                    max_steps):
    """Integrate one trajectory as integrate_many does; return (theta, omega, steps, rejected)."""
    t = 0.0
    h = first_step
    previous_error = 1.0
    steps = rejected = 0
    kt1, ko1 = rhs(theta, omega, constants)
    while t < t_end:
        if steps + rejected > max_steps:
            return theta, omega, steps, rejected, False
        step = min(h, t_end - t)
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
        scale_t = atol + rtol * max(abs(theta), abs(new_theta))
        scale_o = atol + rtol * max(abs(omega), abs(new_omega))
        error = math.sqrt(0.5 * ((err_t / scale_t) ** 2 + (err_o / scale_o) ** 2))
        safe_error = max(error, 1e-10)
        if error <= 1.0:
            factor = _SAFETY * safe_error ** -_ALPHA * previous_error ** _BETA
            factor = min(max(factor, _MIN_FACTOR), _MAX_FACTOR)
            theta, omega = new_theta, new_omega
            kt1, ko1 = kt7, ko7
            t = t_end if step >= t_end - t else t + step
            previous_error = max(error, 1e-4)
            steps += 1
        else:
            factor = min(max(_SAFETY * safe_error ** -0.2, _MIN_FACTOR), 1.0)
            rejected += 1
        h = min(step * factor, max_step)
    return theta, omega, steps, rejected, True


_COMPILED = {}


def _compiled():
    """Return the compiled batch function, compiling it on the first call in this process."""
    if not _COMPILED:
        import numba
        rhs = numba.njit(peq_derivative)
        one = numba.njit(_one_trajectory)
        prange = numba.prange

        @numba.njit(parallel=True)
        def run(theta0, omega0, t_end, constants, rtol, atol, first_step, max_step,
                max_steps):
            count = theta0.size
            theta, omega = np.empty(count), np.empty(count)
            steps, rejected = np.empty(count, np.int64), np.empty(count, np.int64)
            finished = np.empty(count, np.bool_)
            for i in prange(count):
                theta[i], omega[i], steps[i], rejected[i], finished[i] = one(
                    rhs, theta0[i], omega0[i], t_end, constants, rtol, atol, first_step,
                    max_step, max_steps)
            return theta, omega, steps, rejected, finished
        _COMPILED['run'] = run
        _COMPILED['chunks'] = numba.parallel_chunksize
    return _COMPILED['run'], _COMPILED['chunks']


def _integrate_compiled(theta, omega, t_end, constants, rtol, atol, first_step, max_step,
                        max_steps):
    run, chunks = _compiled()
    # Small chunks: the stiff trajectories (in contact with a limit) lie together in a
    # grid, and one core must not get them all.
    with chunks(64):
        theta, omega, steps, rejected, finished = run(theta, omega, t_end, constants, rtol,
                                                      atol, first_step, max_step, max_steps)
    if not finished.all():
        raise RuntimeError(f'a trajectory needed more than {max_steps} steps')
    return BatchResult(theta, omega, steps, rejected)
