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
"""

from dataclasses import dataclass

from musculo_ros.core.dynamics import acceleration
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


def integrate_many(geometry, dynamics, tensions, theta0, omega0, t_end, rtol=1e-9,
                   atol=1e-11, first_step=1e-4, max_step=0.05, max_steps=10 ** 6):
    """
    Integrate eq:peq from every (theta0[i], omega0[i]) to ``t_end`` under ``tensions``.

    Returns a :class:`BatchResult`. Raises RuntimeError if a trajectory
    needs more than ``max_steps`` steps (it would stall the batch).
    """
    theta = np.array(theta0, dtype=float).ravel()
    omega = np.broadcast_to(np.asarray(omega0, dtype=float), theta.shape).copy()
    count = theta.size
    tensions = np.asarray(tensions, dtype=float)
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
