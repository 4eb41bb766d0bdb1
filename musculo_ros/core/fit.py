"""
The rig fitted to recorded runs: inertia, viscosity and an encoder zero offset.

:func:`fit_rig` fits the parameters named by :class:`FitParameter` to the
recorded angle of one or more :class:`Trial` (each one bag's run: its
samples, its tensions and its own start state) by
``scipy.optimize.least_squares``: one inertia, one viscosity and one zero
offset for all the trials, each trial with its start state fitted too.
This is how the rig's parameters are identified from repeated releases:
a small step shows the viscosity but barely the inertia, a large one both.
The model of each evaluation is :func:`musculo_ros.core.integration.simulate`.

:func:`usable_samples` drops the joint states no analysis can use, first.
No ROS.
"""

from dataclasses import dataclass, field, replace
import enum
import math
from typing import Any, Callable, Optional, Sequence, TYPE_CHECKING

from musculo_ros.core.config import Dynamics
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.integration import simulate, TensionSchedule
from musculo_ros.core.model import RigGeometry
from musculo_ros.core.monitor_rules import classify_command, CommandKind, unbalanced_text
from musculo_ros.core.step_measures import deviation
import numpy as np
from scipy.optimize import least_squares

if TYPE_CHECKING:  # the analysis imports this module
    from musculo_ros.core.bag_analysis import BagAnalysis
    from musculo_ros.core.recorded_run import Recording

# Integration tolerances of each evaluation of a fit (the comparison with a record
# takes integration.COMPARE_RTOL, COMPARE_ATOL).
FIT_RTOL, FIT_ATOL = 1e-9, 1e-11
# Joint states no rig of this kind sends, dropped with a note rather than analysed:
# an angle more than a full turn beyond either joint limit (no link passes its stop
# by a turn, and an encoder zero mis-set by less than a turn stays inside) ...
PLAUSIBLE_ANGLE_MARGIN = 2.0 * math.pi
# ... or a speed above 1000 rad/s (160 turns a second): a hundred times what the
# paper's rig, pulled by weights of a few newtons, reaches, and more than an encoder
# read at 1 kHz can tell (half a turn a sample, 3142 rad/s).
PLAUSIBLE_SPEED = 1e3
# The fit wants this many joint states for each unknown (its parameters and the
# start states); fewer give standard errors that mean nothing.
FIT_SAMPLES_PER_UNKNOWN = 10
# The Jacobian of a fit whose smallest singular value is below this share of its
# largest (columns in units of each unknown's scale) is rank-deficient: the record
# does not tell those unknowns apart (a link at rest shows no inertia).
FIT_RANK_TOLERANCE = 1e-7
# Steps of the finite differences of the fit's Jacobian: relative for inertia and
# viscosity, absolute (in units of each one's scale) for the offset and the start state.
_DIFFERENCE_STEP = 1e-6
_ABSOLUTE_STEP = 1e-4
# The scales of the unknowns that have no value in the parameter file (rad, rad/s).
_OFFSET_SCALE, _THETA_SCALE, _OMEGA_SCALE = 1e-2, 1e-2, 1e-1


class FitParameter(str, enum.Enum):
    """What :func:`fit_rig` may fit."""

    INERTIA = 'inertia'  # dynamics.inertia, kg m^2
    VISCOSITY = 'viscosity'  # dynamics.viscosity, N m s/rad
    ZERO_OFFSET = 'zero_offset'  # rad added to every recorded angle (encoder zero)

    def __str__(self) -> str:
        return self.value


FIT_UNITS = {FitParameter.INERTIA: 'kg m^2', FitParameter.VISCOSITY: 'N m s/rad',
             FitParameter.ZERO_OFFSET: 'rad'}


def parse_fit_names(text: str) -> tuple[FitParameter, ...]:
    """Return the :class:`FitParameter` tuple of ``inertia,viscosity[,zero_offset]``."""
    names = [name.strip() for name in str(text).split(',') if name.strip()]
    known = [p.value for p in FitParameter]
    if not names:
        raise InvalidParameter('--fit', f'names none of {", ".join(known)}')
    chosen: list[FitParameter] = []
    for name in names:
        if name not in known:
            raise InvalidParameter('--fit', f'unknown parameter {name!r}: choose from '
                                            f'{", ".join(known)}')
        if FitParameter(name) in chosen:
            raise InvalidParameter('--fit', f'{name} is named twice')
        chosen.append(FitParameter(name))
    return tuple(chosen)


@dataclass(frozen=True, eq=False)
class Trial:
    """
    One recorded run to fit: its samples from the run's start, its tensions, its start.

    ``t`` (s, on the clock of ``schedule``) and ``theta`` (rad) are the
    joint states from the run's start on; ``(start_theta, start_omega)``
    the recorded state there, where the fit of the start state begins.
    """

    schedule: TensionSchedule
    t: np.ndarray
    theta: np.ndarray
    start_theta: float
    start_omega: float
    label: str = ''


@dataclass
class TrialFit:
    """What the fit made of one trial: its start state and the deviation before and after."""

    label: str
    start_theta: float  # rad, the fitted start state of the model
    start_omega: float  # rad/s
    start_errors: tuple[float, float]  # their standard errors
    rms_before: float
    max_before: float
    rms_after: float
    max_after: float
    model_theta: np.ndarray  # rad, the fitted model at the trial's samples

    def as_dict(self) -> dict[str, Any]:
        return {
            'trial': self.label,
            'start_theta_rad': {'value': self.start_theta,
                                'standard_error': _json(self.start_errors[0])},
            'start_omega_rad_s': {'value': self.start_omega,
                                  'standard_error': _json(self.start_errors[1])},
            'rms_deviation_before_rad': self.rms_before,
            'max_deviation_before_rad': self.max_before,
            'rms_deviation_after_rad': self.rms_after,
            'max_deviation_after_rad': self.max_after,
        }


@dataclass
class FitResult:
    """Fitted parameters, their standard errors, each trial's start and the deviations."""

    names: tuple[FitParameter, ...]
    values: dict[FitParameter, float]  # fitted value (SI), one for all trials
    errors: dict[FitParameter, float]  # standard error (SI)
    initial: dict[FitParameter, float]
    rms_before: float  # rad, over the samples of all trials
    max_before: float
    rms_after: float
    max_after: float
    residual_std: float  # rad, s of the fit
    evaluations: int
    converged: bool
    message: str
    trials: list[TrialFit]
    warnings: list[str] = field(default_factory=list)  # parameters the record barely determines

    # One trial's start and model, as a fit of one bag reports them.
    @property
    def start_theta(self) -> float:
        return self.trials[0].start_theta

    @property
    def start_omega(self) -> float:
        return self.trials[0].start_omega

    @property
    def start_errors(self) -> tuple[float, float]:
        return self.trials[0].start_errors

    @property
    def model_theta(self) -> np.ndarray:
        return self.trials[0].model_theta

    def as_dict(self) -> dict[str, Any]:
        document = {
            'parameters': {str(p): {'value': self.values[p], 'standard_error': _json(
                self.errors[p]), 'initial': self.initial[p], 'unit': FIT_UNITS[p]}
                for p in self.names},
            'rms_deviation_before_rad': self.rms_before,
            'max_deviation_before_rad': self.max_before,
            'rms_deviation_after_rad': self.rms_after,
            'max_deviation_after_rad': self.max_after,
        }
        if len(self.trials) == 1:
            trial = self.trials[0].as_dict()
            document.update(start_theta_rad=trial['start_theta_rad'],
                            start_omega_rad_s=trial['start_omega_rad_s'])
        else:
            document['trials'] = [trial.as_dict() for trial in self.trials]
        document.update(residual_std_rad=self.residual_std, evaluations=self.evaluations,
                        converged=self.converged, message=self.message)
        return document


def trial_of(analysis: 'BagAnalysis') -> Trial:
    """Return the :class:`Trial` of one analysed run: its samples from the run's start on."""
    return Trial(analysis.schedule, analysis.t + analysis.t_start, analysis.theta,
                 analysis.theta_start, analysis.omega_start, label=analysis.source)


def check_one_arrangement(analyses: Sequence['BagAnalysis']) -> None:
    """
    Refuse runs that are not trials of one arrangement, naming the first that differs.

    Every run's command (theta_d and the final tensions) must be the
    first's, as the monitor tells one command from another
    (:func:`musculo_ros.core.monitor_rules.classify_command`); the geometry
    and the joint range are those of one parameter file. Raises
    :class:`InvalidParameter` of the run's source.
    """
    first = analyses[0]
    for other in analyses[1:]:
        kind = classify_command(other.geometry, other.theta_d, other.tensions,
                                (first.theta_d, first.tensions))
        if kind is CommandKind.SAME and other.geometry == first.geometry \
                and other.dynamics == first.dynamics:
            continue
        if other.theta_d != first.theta_d:
            differs = (f"theta_d {other.theta_d:.6g} rad differs from {first.source}'s "
                       f'{first.theta_d:.6g} rad')
        elif kind is CommandKind.UNBALANCED:
            differs = unbalanced_text(other.tensions, other.theta_d)  # the monitor's words
        elif kind is not CommandKind.SAME:
            differs = (f'tensions ({other.tensions[0]:.6g}, {other.tensions[1]:.6g}) N differ '
                       f"from {first.source}'s ({first.tensions[0]:.6g}, "
                       f'{first.tensions[1]:.6g}) N')
        else:
            differs = f"the parameters differ from {first.source}'s"
        raise InvalidParameter(other.source, f'{differs}: several runs must be trials of one '
                                             'arrangement')


def _json(value: Optional[float]) -> Optional[float]:
    return None if value is None or not math.isfinite(value) else float(value)


def usable_samples(recording: 'Recording', dynamics: Dynamics) -> tuple['Recording', list[str]]:
    """
    Return ``(recording, notes)``: ``recording`` without the joint states it cannot use.

    Dropped: those with a non-finite angle or velocity (as the monitor
    drops them) and those no rig sends, an angle more than
    :data:`PLAUSIBLE_ANGLE_MARGIN` beyond the joint range of ``dynamics`` or
    a speed above :data:`PLAUSIBLE_SPEED`. One note for each kind dropped
    gives the count and the stamps. Raises :class:`InvalidParameter` when
    none is left.
    """
    theta, omega, t = recording.theta, recording.omega, recording.t
    finite = np.isfinite(theta) & np.isfinite(omega)
    low = dynamics.theta_min - PLAUSIBLE_ANGLE_MARGIN
    high = dynamics.theta_max + PLAUSIBLE_ANGLE_MARGIN
    with np.errstate(invalid='ignore'):
        usable = finite & (theta >= low) & (theta <= high) & (np.abs(omega) <= PLAUSIBLE_SPEED)
    notes = []
    for dropped, what in (
            (~finite, 'a non-finite angle or velocity'),
            (finite & ~usable, f'an angle outside [{low:.4g}, {high:.4g}] rad (a turn beyond '
                               f'the joint limits) or a speed above {PLAUSIBLE_SPEED:g} rad/s')):
        if np.any(dropped):
            stamps = t[dropped] - t[0]
            notes.append(f'dropped {np.count_nonzero(dropped)} of {len(t)} joint states with '
                         f'{what}, stamped {stamps.min():.3f} s to {stamps.max():.3f} s '
                         'after the first')
    if not np.any(usable):
        raise InvalidParameter(recording.source or 'bag',
                               f'no usable joint state of {recording.joint_name!r}: '
                               + '; '.join(notes))
    if np.all(usable):
        return recording, notes
    return replace(recording, t=t[usable], theta=theta[usable], omega=omega[usable],
                   effort=recording.effort[usable], received=recording.received[usable],
                   joint_order=None if recording.joint_order is None
                   else recording.joint_order[usable]), notes


def fit_rig(geometry: RigGeometry, dynamics: Dynamics, trials: Sequence[Trial],
            names: Sequence[FitParameter], rtol: float = FIT_RTOL, atol: float = FIT_ATOL,
            progress: Optional[Callable[[int, float], None]] = None) -> FitResult:
    """
    Fit ``names`` (:class:`FitParameter`) to the recorded angle of every trial at once.

    The residual of a trial is its ``theta + zero_offset`` minus the
    model, which starts at its ``t[0]``; the residuals of all trials are
    fitted together, with one value of each parameter for all of them.
    Each trial's start state is fitted too (one noisy sample is no exact
    initial state), from its recorded ``(start_theta, start_omega)``.
    Inertia and viscosity stay positive. The Jacobian is forward
    differences, one integration of each trial for its unknowns (the
    shared ones and its own start). The standard errors are those of the
    linearised least-squares problem, ``cov = s^2 (J^T J)^-1`` with
    ``s^2`` the residual variance: they assume independent errors of one
    size, which a record's noise is only roughly.

    Raises :class:`InvalidParameter` (of ``--fit``) with fewer than
    :data:`FIT_SAMPLES_PER_UNKNOWN` samples an unknown, or when the
    Jacobian at the solution is rank-deficient (:data:`FIT_RANK_TOLERANCE`);
    warns (``warnings`` of the result) where the standard error of the
    inertia or the viscosity exceeds its value (not the zero offset's,
    which may well be zero). ``progress(integrations, rms)``, if given,
    hears of every integration of the trials.
    """
    names = tuple(names)
    shared = len(names)
    times = [np.asarray(trial.t, dtype=float) for trial in trials]
    recorded = [np.asarray(trial.theta, dtype=float) for trial in trials]
    samples = sum(len(t) for t in times)
    unknown_count = shared + 2 * len(trials)
    needed = FIT_SAMPLES_PER_UNKNOWN * unknown_count
    if samples < needed:
        starts = ('the start state (theta, omega)' if len(trials) == 1
                  else f'the start states (theta, omega) of {len(trials)} trials')
        runs = ("the run's start, the run has" if len(trials) == 1
                else "the runs' starts, the runs have")
        raise InvalidParameter('--fit', f'{", ".join(map(str, names))} and {starts} are '
                                        f'{unknown_count} unknowns: the fit needs {needed} joint '
                                        f'states from {runs} {samples}')
    initial = {FitParameter.INERTIA: dynamics.inertia, FitParameter.VISCOSITY: dynamics.viscosity,
               FitParameter.ZERO_OFFSET: 0.0}
    # Every unknown is base + scale * x; x starts at 1 for the physical parameters
    # (in units of their values in the file), at 0 for the rest.
    unknowns = [str(p) for p in names]
    for trial in trials:
        suffix = '' if len(trials) == 1 else f' of {trial.label}'
        unknowns += [f'start_theta{suffix}', f'start_omega{suffix}']
    base = np.array([0.0] * shared + [v for trial in trials
                                      for v in (trial.start_theta, trial.start_omega)])
    scale = np.array([initial[p] if p is not FitParameter.ZERO_OFFSET else _OFFSET_SCALE
                      for p in names] + [_THETA_SCALE, _OMEGA_SCALE] * len(trials))
    relative = np.array([p is not FitParameter.ZERO_OFFSET for p in names]
                        + [False, False] * len(trials))
    x0 = np.where(relative, 1.0, 0.0)

    def residuals_of(index: int, rows: np.ndarray) -> np.ndarray:
        """Return the residuals (P, T) of trial ``index`` for P rows of unknowns."""
        values = base + np.atleast_2d(rows) * scale
        named = {p: values[:, k] for k, p in enumerate(names)}
        own = shared + 2 * index
        model = simulate(geometry, dynamics, trials[index].schedule, times[index],
                         values[:, own], values[:, own + 1],
                         inertia=named.get(FitParameter.INERTIA, dynamics.inertia),
                         viscosity=named.get(FitParameter.VISCOSITY, dynamics.viscosity),
                         rtol=rtol, atol=atol).theta
        offset = named.get(FitParameter.ZERO_OFFSET, np.zeros(len(values)))
        return recorded[index][None, :] + offset[:, None] - model

    evaluations = [0]

    def told(values: np.ndarray) -> None:
        evaluations[0] += 1
        if progress is not None:
            progress(evaluations[0], float(np.sqrt(np.mean(values ** 2))))

    def fun(x: np.ndarray) -> np.ndarray:
        values = np.concatenate([residuals_of(k, x)[0] for k in range(len(trials))])
        told(values)
        return values

    def jac(x: np.ndarray) -> np.ndarray:
        # Forward differences: each trial depends on the shared unknowns and its own
        # start, all of them in one integration of the trial.
        steps = np.where(relative, _DIFFERENCE_STEP * np.maximum(np.abs(x), 1e-3),
                         _ABSOLUTE_STEP)
        jacobian = np.zeros((samples, len(x)))
        first = 0
        base_values = []
        for k in range(len(trials)):
            columns = list(range(shared)) + [shared + 2 * k, shared + 2 * k + 1]
            rows = np.vstack([x] + [x + np.eye(len(x))[c] * steps[c] for c in columns])
            values = residuals_of(k, rows)
            last = first + len(times[k])
            jacobian[first:last, columns] = ((values[1:] - values[0])
                                             / steps[columns][:, None]).T
            base_values.append(values[0])
            first = last
        told(np.concatenate(base_values))
        return jacobian

    lower = np.where(relative, 1e-6, -np.inf)
    before = fun(x0)
    result = least_squares(fun, x0, jac=jac, bounds=(lower, np.inf), method='trf',
                           xtol=1e-10, ftol=1e-12, gtol=1e-10, max_nfev=200)
    after = result.fun
    variance = float(np.sum(after ** 2)) / max(samples - unknown_count, 1)
    jacobian = jac(result.x)
    _, singular, directions = np.linalg.svd(jacobian, full_matrices=False)
    small = ~(singular > FIT_RANK_TOLERANCE * singular[0])
    if np.any(small):
        # Every unknown that weighs in a direction the record does not see.
        weights = np.max(np.abs(directions[small]), axis=0)
        tangled = [u for u, w in zip(unknowns, weights) if w >= 0.3 * weights.max()]
        raise InvalidParameter('--fit', f'the record does not determine {" and ".join(tangled)}'
                                        f': the Jacobian of the fit is rank-deficient (singular '
                                        f'values {singular[-1]:.2g} to {singular[0]:.2g})')
    try:
        covariance = variance * np.linalg.inv(jacobian.T @ jacobian)
        errors = np.sqrt(np.clip(np.diag(covariance), 0.0, None)) * scale
    except np.linalg.LinAlgError:
        errors = np.full(len(unknowns), math.inf)
    values = base + result.x * scale
    warnings = [f'fit: the standard error of {p} ({e:.2g} {FIT_UNITS[p]}) exceeds its value '
                f'({v:.2g} {FIT_UNITS[p]}): the record barely determines it'
                for p, v, e in zip(names, values, errors)
                if p is not FitParameter.ZERO_OFFSET and not e <= abs(v)]
    offset = (values[names.index(FitParameter.ZERO_OFFSET)]
              if FitParameter.ZERO_OFFSET in names else 0.0)
    fitted = []
    first = 0
    for k, trial in enumerate(trials):
        last = first + len(times[k])
        own = shared + 2 * k
        fitted.append(TrialFit(
            label=trial.label, start_theta=float(values[own]), start_omega=float(values[own + 1]),
            start_errors=(float(errors[own]), float(errors[own + 1])),
            rms_before=deviation(before[first:last], 0.0)[0],
            max_before=deviation(before[first:last], 0.0)[1],
            rms_after=deviation(after[first:last], 0.0)[0],
            max_after=deviation(after[first:last], 0.0)[1],
            model_theta=recorded[k] + offset - after[first:last]))
        first = last
    rms_before, max_before = deviation(before, 0.0)
    rms_after, max_after = deviation(after, 0.0)
    return FitResult(
        names=names, values={p: float(v) for p, v in zip(names, values)},
        errors={p: float(e) for p, e in zip(names, errors)},
        initial={p: float(initial[p]) for p in names}, rms_before=rms_before,
        max_before=max_before, rms_after=rms_after, max_after=max_after,
        residual_std=math.sqrt(variance), evaluations=evaluations[0],
        converged=bool(result.success), message=str(result.message), trials=fitted,
        warnings=warnings)


def fitted_dynamics(dynamics: Dynamics, fit: FitResult) -> Dynamics:
    """Return ``dynamics`` with the fitted inertia and viscosity in."""
    changes = {p.value: fit.values[p] for p in fit.names if p is not FitParameter.ZERO_OFFSET}
    return replace(dynamics, **changes)
