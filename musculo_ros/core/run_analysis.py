"""
A recorded run, measured, compared with the model and fitted: the core of ``analyze_bag``.

Pure numpy/scipy on arrays (no ROS, no bag library): a
:class:`Recording` holds what a bag of a run contains, and
:func:`analyse_recording` turns it into a :class:`BagAnalysis`:

- **the run**: the command is the last setpoint and the setpoints before
  it in the same direction (a ramp up from zero is one command, as the
  monitor counts it, :data:`musculo_ros.core.monitor_rules.SAME_COMMAND`);
  its start is found by the monitor's own
  :class:`musculo_ros.core.convergence.OnsetDetector`: the first joint
  state whose effort shows the commanded torque (timed from the command),
  or, for joint states without effort (an encoder), the release: the
  first sample ``release_threshold`` from the angle the link was held at;
- **the measures**: final error, the settling time into a band of 2 % of
  the step ``|theta_d - theta(0)|`` (theta(0) the angle at the run's start)
  for good, the overshoot, and the monitor's own verdict and settling
  time (:class:`musculo_ros.core.convergence.ConvergenceStateMachine`:
  ``|theta - theta_d| < tolerance`` for ``settle_window``), and where the
  link came to rest (:class:`musculo_ros.core.convergence.RestingPlace`);
- **the model**: eq:peq integrated from the recorded state at the run's
  start under the recorded tensions, piecewise constant
  (:func:`simulate`), and its RMS and largest deviation from the record;
- **the fit**: inertia, viscosity and an encoder zero offset fitted to
  the recorded angle by ``scipy.optimize.least_squares``
  (:func:`fit_rig`), with standard errors from the Jacobian.

Joint states with a non-finite angle or velocity, or with one no rig
sends (:data:`PLAUSIBLE_ANGLE_MARGIN`, :data:`PLAUSIBLE_SPEED`), are dropped
first, with a note of how many and when (:func:`usable_samples`).

Setpoints carry no stamp: a setpoint is put on the joint states' clock
at the stamp of the first joint state the bag received after it, and,
where the joint states carry effort, moved to just before the first one
that shows it applied.
"""

from dataclasses import dataclass, field, replace
import enum
import math

from musculo_ros.core.config import check_value, MONITOR_PARAMETERS
from musculo_ros.core.convergence import (ConvergenceStateMachine, JointSample, Onset,
                                          OnsetDetector, RestingPlace, RunState, SettlingFrom)
from musculo_ros.core.dynamics import acceleration
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import commanded_tensions, joint_torque
from musculo_ros.core.monitor_rules import balanced, SAME_COMMAND
from musculo_ros.core.stability import analyse
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

# The settling band: this share of the step |theta_d - theta(0)| (the usual 2 % criterion).
SETTLING_BAND = 0.02
# How far (s) before a setpoint's arrival in the bag the rig may already show it:
# the recorder hears the setpoint and the joint states over different connections.
_ARRIVAL_SLACK = 0.5
# Integration tolerances: the comparison (fine) and each evaluation of a fit.
COMPARE_RTOL, COMPARE_ATOL = 1e-10, 1e-12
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
# start state); fewer give standard errors that mean nothing.
FIT_SAMPLES_PER_UNKNOWN = 10
# The Jacobian of a fit whose smallest singular value is below this share of its
# largest (columns in units of each unknown's scale) is rank-deficient: the record
# does not tell those unknowns apart (a link at rest shows no inertia).
FIT_RANK_TOLERANCE = 1e-7
# Steps of the finite differences of the fit's Jacobian: relative for inertia and
# viscosity, absolute (in units of each one's scale) for the offset and the start state.
_DIFFERENCE_STEP = 1e-6
_ABSOLUTE_STEP = 1e-4


class FitParameter(str, enum.Enum):
    """What :func:`fit_rig` may fit."""

    INERTIA = 'inertia'  # dynamics.inertia, kg m^2
    VISCOSITY = 'viscosity'  # dynamics.viscosity, N m s/rad
    ZERO_OFFSET = 'zero_offset'  # rad added to every recorded angle (encoder zero)

    def __str__(self):
        return self.value


FIT_UNITS = {FitParameter.INERTIA: 'kg m^2', FitParameter.VISCOSITY: 'N m s/rad',
             FitParameter.ZERO_OFFSET: 'rad'}


def parse_fit_names(text):
    """Return the :class:`FitParameter` tuple of ``inertia,viscosity[,zero_offset]``."""
    names = [name.strip() for name in str(text).split(',') if name.strip()]
    known = [p.value for p in FitParameter]
    if not names:
        raise InvalidParameter('--fit', f'names none of {", ".join(known)}')
    chosen = []
    for name in names:
        if name not in known:
            raise InvalidParameter('--fit', f'unknown parameter {name!r}: choose from '
                                            f'{", ".join(known)}')
        if FitParameter(name) in chosen:
            raise InvalidParameter('--fit', f'{name} is named twice')
        chosen.append(FitParameter(name))
    return tuple(chosen)


@dataclass
class Recording:
    """
    What a bag of a run holds, as arrays on the joint states' clock.

    ``t`` (s, the joint states' stamps, increasing), ``theta`` (rad),
    ``omega`` (rad/s), ``effort`` (N m, NaN where none was sent) and
    ``received`` (s, when the bag got each joint state); setpoints
    ``(K, 2)`` N and targets (rad) with their receive times (s).
    """

    t: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    effort: np.ndarray
    received: np.ndarray
    setpoint_received: np.ndarray
    setpoints: np.ndarray
    theta_d_received: np.ndarray
    theta_d_values: np.ndarray
    joint_name: str = 'joint1'
    source: str = ''
    storage: str = ''
    recovered: str = ''  # why the bag was read up to where it was cut short, if it was

    @property
    def has_effort(self):
        """Whether any joint state carries an effort (a simulator's; an encoder has none)."""
        return bool(np.any(np.isfinite(self.effort)))

    def on_joint_clock(self, received_times):
        """
        Put events received by the bag at ``received_times`` on the joint states' clock.

        Each goes to the stamp of the first joint state received at or
        after it; one after the last joint state goes past it by the
        difference in receive times.
        """
        order = np.argsort(self.received, kind='stable')
        received, stamps = self.received[order], self.t[order]
        events = np.asarray(received_times, dtype=float)
        index = np.searchsorted(received, events, side='left')
        inside = np.minimum(index, len(received) - 1)
        return np.where(index < len(received), stamps[inside],
                        stamps[-1] + (events - received[-1]))


@dataclass(frozen=True)
class MonitorSettings:
    """The stability monitor's parameters that the measures use (defaults: the monitor's)."""

    tolerance: float
    settle_window: float
    rest_velocity: float
    effort_tolerance: float
    release_threshold: float

    @classmethod
    def from_parameters(cls, values=None):
        """Take the monitor's parameters from flat ``values`` (a parameter file), else defaults."""
        values = values or {}
        chosen = {}
        for spec in MONITOR_PARAMETERS:
            if spec.name in cls.__dataclass_fields__:
                chosen[spec.name] = check_value(spec, values.get(spec.name, spec.default))
        return cls(**chosen)


@dataclass
class TensionSchedule:
    """Piecewise-constant tensions: ``tensions[k]`` (N) act from ``times[k]`` (s) on."""

    times: np.ndarray
    tensions: np.ndarray

    def tensions_at(self, t):
        """Return the tensions (2,) in force at time ``t``."""
        index = max(int(np.searchsorted(self.times, t, side='right')) - 1, 0)
        return self.tensions[index]

    def changes_within(self, start, end):
        """Return the indices of changes strictly inside (start, end)."""
        return [k for k, at in enumerate(self.times) if start < at < end]


@dataclass
class FitResult:
    """Fitted parameters, their standard errors and the deviation before and after."""

    names: tuple
    values: dict  # FitParameter -> fitted value (SI)
    errors: dict  # FitParameter -> standard error (SI)
    initial: dict
    rms_before: float
    max_before: float
    rms_after: float
    max_after: float
    model_theta: np.ndarray  # rad, the fitted model at the run's samples
    residual_std: float  # rad, s of the fit
    evaluations: int
    converged: bool
    message: str
    start_theta: float = math.nan  # rad, the fitted start state of the model
    start_omega: float = math.nan  # rad/s
    start_errors: tuple = (math.nan, math.nan)  # their standard errors
    warnings: list = field(default_factory=list)  # parameters the record barely determines

    def as_dict(self):
        return {
            'parameters': {str(p): {'value': self.values[p], 'standard_error': _json(
                self.errors[p]), 'initial': self.initial[p], 'unit': FIT_UNITS[p]}
                for p in self.names},
            'rms_deviation_before_rad': self.rms_before,
            'max_deviation_before_rad': self.max_before,
            'rms_deviation_after_rad': self.rms_after,
            'max_deviation_after_rad': self.max_after,
            'start_theta_rad': {'value': self.start_theta,
                                'standard_error': _json(self.start_errors[0])},
            'start_omega_rad_s': {'value': self.start_omega,
                                  'standard_error': _json(self.start_errors[1])},
            'residual_std_rad': self.residual_std,
            'evaluations': self.evaluations,
            'converged': self.converged,
            'message': self.message,
        }


@dataclass
class BagAnalysis:
    """
    Everything measured of one recorded run, and what figures need to draw it.

    Times ``t`` and ``model_t`` run from the run's start (s); the stamp of
    that start is ``t_start``. NaN where a measure does not exist (a run
    that never settled has no settling time).
    """

    source: str
    storage: str
    joint_name: str
    params_source: str
    config: object  # RigConfig of the analysis
    geometry: object  # RigGeometry
    dynamics: object  # Dynamics
    tensions: tuple  # N, the command's (final) tensions
    schedule: TensionSchedule  # s on the joint states' clock, N
    theta_d: float
    theta_d_source: str
    theta_min: float
    theta_max: float
    stability: object  # StabilityAnalysis of theta_d under the tensions
    timed_from: SettlingFrom
    t_start: float
    theta_start: float
    omega_start: float
    t: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    final_error: float
    settling_time: float
    settling_band: float
    monitor_settling_time: float
    overshoot: float
    overshoot_percent: float
    verdict: RunState
    at_rest: bool
    ended_at: RestingPlace
    consistent: bool
    prediction: str
    monitor: MonitorSettings
    model_t: np.ndarray
    model_theta: np.ndarray
    model_rms: float
    model_max: float
    recording: Recording
    fit: FitResult = None
    notes: list = field(default_factory=list)

    @property
    def equilibria(self):
        return self.stability.equilibria

    @property
    def theorem_interval(self):
        return self.stability.theorem.interval

    @property
    def duration(self):
        return float(self.t[-1]) if len(self.t) else 0.0

    def as_dict(self):
        """Return the summary as JSON-ready values, SI units in the keys."""
        stability = self.stability
        document = {
            'bag': self.source,
            'storage': self.storage,
            'joint_name': self.joint_name,
            'params': self.params_source,
            'theta_d_rad': self.theta_d,
            'theta_d_source': self.theta_d_source,
            'tensions_n': list(self.tensions),
            'tension_changes': [{'t_s': _json(float(at)), 'tensions_n': [float(x) for x in f]}
                                for at, f in zip(self.schedule.times, self.schedule.tensions)],
            'joint_range_rad': [self.theta_min, self.theta_max],
            'timed_from': self.timed_from.value,
            'run_start_stamp_s': self.t_start,
            'theta_start_rad': self.theta_start,
            'omega_start_rad_s': self.omega_start,
            'duration_s': self.duration,
            'samples': int(len(self.t)),
            'final_theta_rad': float(self.theta[-1]),
            'final_omega_rad_s': float(self.omega[-1]),
            'final_error_rad': self.final_error,
            'settling_time_s': _json(self.settling_time),
            'settling_band_rad': self.settling_band,
            'monitor_settling_time_s': _json(self.monitor_settling_time),
            'monitor_tolerance_rad': self.monitor.tolerance,
            'monitor_settle_window_s': self.monitor.settle_window,
            'overshoot_rad': self.overshoot,
            'overshoot_percent': _json(self.overshoot_percent),
            'verdict': self.verdict.value,
            'at_rest': self.at_rest,
            'ended_at': self.ended_at.value,
            'consistent': self.consistent,
            'prediction': self.prediction,
            'exact_verdict': stability.exact_verdict,
            'stiffness_n_m_per_rad': stability.stiffness,
            'theorem_holds': stability.theorem.holds,
            'theorem_interval_rad': _interval(stability.theorem.interval),
            'equilibria': [e.as_dict() for e in stability.equilibria],
            'basin_rad': _interval(stability.basin),
            'model': {
                'inertia_kg_m2': self.dynamics.inertia,
                'viscosity_n_m_s_per_rad': self.dynamics.viscosity,
                'rms_deviation_rad': self.model_rms,
                'max_deviation_rad': self.model_max,
            },
            'fit': None if self.fit is None else self.fit.as_dict(),
            'notes': list(self.notes),
        }
        return document


def _json(value):
    return None if value is None or not math.isfinite(value) else float(value)


def _interval(interval):
    return None if interval is None else [float(interval[0]), float(interval[1])]


# --------------------------------------------------------------------------
# The command and the run's start
# --------------------------------------------------------------------------

def _distinct_setpoints(recording):
    """Return ``(received, tensions)`` with consecutive repeats (the commander's resends) out."""
    received, tensions = recording.setpoint_received, recording.setpoints
    if len(tensions) == 0:
        return received, tensions
    keep = np.ones(len(tensions), dtype=bool)
    keep[1:] = np.any(tensions[1:] != tensions[:-1], axis=1)
    return received[keep], tensions[keep]


def _same_direction(tensions, reference):
    total, reference_total = float(np.sum(tensions)), float(np.sum(reference))
    return total > 0.0 and np.allclose(tensions / total, reference / reference_total,
                                       rtol=SAME_COMMAND, atol=0.0)


def command_of(recording, config):
    """
    Return ``(theta_d, theta_d_source, schedule, command_start, notes)`` of the run.

    The command is the last setpoint with the setpoints before it in the
    same direction (a ramp); ``command_start`` is when its first one was
    received, on the joint states' clock (the first stamp without
    setpoints: the tensions are then the commander's v(theta_d) of
    ``config``, weights hung by hand).
    """
    notes = []
    if len(recording.theta_d_values):
        theta_d = float(recording.theta_d_values[-1])
        source = '/theta_d'
        if np.any(recording.theta_d_values != theta_d):
            notes.append('the bag holds several targets: the run of the last one is analysed')
    else:
        theta_d, source = float(config.theta_d), 'params'
    received, tensions = _distinct_setpoints(recording)
    if len(tensions) == 0:
        command = commanded_tensions(config.geometry, theta_d, config.control.muscle1_tension,
                                     config.control.max_tension)
        notes.append('no setpoints in the bag: tensions v(theta_d) from the parameters')
        schedule = TensionSchedule(np.array([-math.inf]), command[None, :])
        return theta_d, source, schedule, float(recording.t[0]), notes
    if not np.any(tensions[-1]):
        raise InvalidParameter(recording.source or 'bag',
                               'the last setpoint is (0, 0) N: the rig ended limp, with no '
                               'command to analyse')
    first = len(tensions) - 1
    while first > 0 and _same_direction(tensions[first - 1], tensions[-1]):
        first -= 1
    times = recording.on_joint_clock(received[first:])
    schedule = TensionSchedule(times, tensions[first:].copy())
    if not balanced(config.geometry, theta_d, tensions[-1]):
        notes.append('the tensions do not balance at theta_d for this geometry: '
                     "is the parameter file the rig's?")
    return theta_d, source, schedule, float(times[0]), notes


def _sample(recording, index):
    effort = recording.effort[index]
    return JointSample(float(recording.t[index]), float(recording.theta[index]),
                       float(recording.omega[index]),
                       float(effort) if math.isfinite(effort) else None)


def find_onset(recording, geometry, schedule, command_start, settings):
    """
    Return ``(index, Onset)`` of the run's start, with the monitor's onset detector.

    Joint states with effort are watched from the last one before the
    command arrived that shows other tensions (the rig may show the
    command before the bag has it, and a rig loaded from its first sample
    on shows it throughout); without effort, from the first one after the
    command, which is the angle the link is held at. None for the Onset
    when the start is never seen.
    """
    detector = OnsetDetector(settings.effort_tolerance,
                             release_threshold=settings.release_threshold)
    detector.arm(geometry, schedule.tensions[0])
    for tensions in schedule.tensions[1:]:
        detector.widen(tensions)
    t = recording.t
    start = min(int(np.searchsorted(t, command_start, side='left')), len(t) - 1)
    if recording.has_effort:
        early = int(np.searchsorted(t, command_start - _ARRIVAL_SLACK, side='left'))
        shows = np.zeros(early, dtype=bool)
        for tensions in schedule.tensions:
            shows |= np.abs(recording.effort[:early] - joint_torque(
                geometry, recording.theta[:early], tensions)) <= settings.effort_tolerance
        other = np.flatnonzero(~shows)
        start = min(int(other[-1]) if len(other) else 0, start)
    for index in range(start, len(t)):
        sample = _sample(recording, index)
        detector.record(sample)
        onset = detector.observe(sample)
        if onset is not None:
            return index, onset
    return start, None


def _place_changes(recording, geometry, dynamics, schedule, onset_index, tolerance):
    """
    Move each later change of tension to when the joint states say it acted.

    The rig took the change between the last sample that shows the old
    tensions and the first that shows the new. Where in between follows
    from the velocity of that first sample: integrated over the interval
    from the sample before, the old tensions give one velocity, the new
    another, and a change a share s of the way through gives, to first
    order, the old one plus (1 - s) times the difference. Without effort
    the times stay those of arrival.
    """
    if not recording.has_effort:
        return schedule
    times = schedule.times.copy()
    t, theta, omega, effort = recording.t, recording.theta, recording.omega, recording.effort
    for k in range(1, len(times)):
        lo = max(int(np.searchsorted(t, times[k] - _ARRIVAL_SLACK)), onset_index + 1)
        hi = (len(t) if k + 1 == len(times)
              else int(np.searchsorted(t, times[k + 1] + _ARRIVAL_SLACK)))
        if lo >= hi:
            continue
        shows = np.abs(effort[lo:hi] - joint_torque(geometry, theta[lo:hi], schedule.tensions[k])
                       ) <= tolerance
        hits = np.flatnonzero(shows)
        if len(hits):
            index = lo + int(hits[0])
            times[k] = _change_time(geometry, dynamics, t[index - 1:index + 1],
                                    theta[index - 1], omega[index - 1], omega[index],
                                    schedule.tensions[k - 1], schedule.tensions[k])
    order = np.argsort(times, kind='stable')
    return TensionSchedule(times[order], schedule.tensions[order])


def _change_time(geometry, dynamics, interval, theta0, omega0, omega1, old, new):
    """Return when in ``interval`` (two stamps) tensions ``old`` became ``new``."""
    ends = []
    for tensions in (old, new):
        constant = TensionSchedule(np.array([-math.inf]), np.asarray(tensions)[None, :])
        state = simulate(geometry, dynamics, constant, interval, theta0, omega0,
                         with_velocity=True)
        ends.append(state[1][-1])
    spread = ends[1] - ends[0]
    share = 0.5 if spread == 0.0 else 1.0 - (omega1 - ends[0]) / spread
    return float(interval[0] + min(max(share, 0.0), 1.0) * (interval[1] - interval[0]))


# --------------------------------------------------------------------------
# Measures of the step
# --------------------------------------------------------------------------

def settling_time(t, theta, theta_d, band):
    """
    Return the time (s, from ``t[0]``) after which ``|theta - theta_d| <= band`` to the end.

    NaN when the last sample is outside the band: not settled in the record.
    """
    outside = np.flatnonzero(np.abs(np.asarray(theta) - theta_d) > band)
    if len(outside) == 0:
        return 0.0
    last = int(outside[-1])
    if last == len(theta) - 1:
        return math.nan
    return float(t[last + 1] - t[0])


def overshoot(theta, theta_d, theta_start):
    """Return how far (rad, >= 0) theta went past theta_d, away from where it started."""
    direction = math.copysign(1.0, theta_d - theta_start)
    return max(0.0, float(np.max((np.asarray(theta) - theta_d) * direction)))


# --------------------------------------------------------------------------
# The model: eq:peq under the recorded tensions
# --------------------------------------------------------------------------

def simulate(geometry, dynamics, schedule, t, theta0, omega0, inertia=None, viscosity=None,
             rtol=COMPARE_RTOL, atol=COMPARE_ATOL, with_velocity=False):
    """
    Integrate eq:peq from ``(theta0, omega0)`` at ``t[0]`` and return theta at every ``t``.

    ``theta0``, ``omega0``, ``inertia`` and ``viscosity`` may be arrays of
    P parameter sets (default: the values of ``dynamics``), integrated
    together as one system (the fit's Jacobian in one integration):
    returns shape (P, len(t)), or (len(t),) when all are scalars
    (``with_velocity``: the pair ``(theta, omega)`` of such arrays). The
    tensions are those of ``schedule`` (piecewise constant: the
    integration restarts at every change, so no step straddles one),
    the right-hand side the model's own
    :func:`musculo_ros.core.dynamics.acceleration` (DOP853 of scipy).
    """
    t = np.asarray(t, dtype=float)
    inertia = dynamics.inertia if inertia is None else inertia
    viscosity = dynamics.viscosity if viscosity is None else viscosity
    scalar = all(np.ndim(x) == 0 for x in (theta0, omega0, inertia, viscosity))
    theta0, omega0, inertia, viscosity = (np.atleast_1d(np.asarray(x, dtype=float))
                                          for x in (theta0, omega0, inertia, viscosity))
    count = max(len(theta0), len(omega0), len(inertia), len(viscosity))
    batch = replace(dynamics, inertia=np.broadcast_to(inertia, count),
                    viscosity=np.broadcast_to(viscosity, count))
    state = np.concatenate([np.broadcast_to(theta0, count), np.broadcast_to(omega0, count)])
    out = np.empty((2 * count, len(t)))
    out[:, 0] = state
    edges = [t[0]] + [schedule.times[k] for k in schedule.changes_within(t[0], t[-1])] + [t[-1]]
    for start, end in zip(edges[:-1], edges[1:]):
        tensions = schedule.tensions_at(start)

        def rhs(_time, y, tensions=tensions):
            return np.concatenate([y[count:], acceleration(geometry, batch, tensions,
                                                           y[:count], y[count:])])
        if end <= start:
            continue
        inside = np.flatnonzero((t > start) & (t <= end))
        # The samples of this piece, and its end, where the next piece starts.
        evaluate = t[inside] if len(inside) and t[inside[-1]] == end \
            else np.append(t[inside], end)
        solution = solve_ivp(rhs, (start, end), state, method='DOP853', t_eval=evaluate,
                             rtol=rtol, atol=atol)
        if solution.status != 0:
            raise RuntimeError(f'integration of eq:peq failed at t = {solution.t[-1]:.6g} s: '
                               f'{solution.message}')
        out[:, inside] = solution.y[:, :len(inside)]
        state = solution.y[:, -1]
    theta, omega = out[:count], out[count:]
    if scalar:
        theta, omega = theta[0], omega[0]
    return (theta, omega) if with_velocity else theta


def deviation(recorded, modelled):
    """Return ``(rms, max)`` of |recorded - modelled| in rad."""
    difference = np.asarray(recorded) - np.asarray(modelled)
    return float(np.sqrt(np.mean(difference ** 2))), float(np.max(np.abs(difference)))


def usable_samples(recording, dynamics):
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
                   effort=recording.effort[usable],
                   received=recording.received[usable]), notes


def fit_rig(geometry, dynamics, schedule, t, theta, omega0, names, rtol=FIT_RTOL,
            atol=FIT_ATOL, progress=None):
    """
    Fit ``names`` (:class:`FitParameter`) to the recorded angle ``theta`` at times ``t``.

    The residual is ``theta + zero_offset`` minus the model, which starts
    at ``t[0]``. Its start state is fitted too (``start_theta``,
    ``start_omega``: one noisy sample is no exact initial state), from
    the recorded ``(theta[0], omega0)``. Inertia and viscosity stay
    positive. The standard errors are those of the linearised
    least-squares problem, ``cov = s^2 (J^T J)^-1`` with ``s^2`` the
    residual variance: they assume independent errors of one size, which
    a record's noise is only roughly.

    Raises :class:`InvalidParameter` (of ``--fit``) with fewer than
    :data:`FIT_SAMPLES_PER_UNKNOWN` samples an unknown, or when the
    Jacobian at the solution is rank-deficient (:data:`FIT_RANK_TOLERANCE`);
    warns (``warnings`` of the result) where the standard error of the
    inertia or the viscosity exceeds its value (not the zero offset's,
    which may well be zero). ``progress(integrations, rms)``, if given,
    hears of every integration.
    """
    t = np.asarray(t, dtype=float)
    theta = np.asarray(theta, dtype=float)
    needed = FIT_SAMPLES_PER_UNKNOWN * (len(names) + 2)
    if len(t) < needed:
        raise InvalidParameter('--fit', f'{", ".join(map(str, names))} and the start state '
                                        f'(theta, omega) are {len(names) + 2} unknowns: the '
                                        f"fit needs {needed} joint states from the run's "
                                        f'start, the run has {len(t)}')
    initial = {FitParameter.INERTIA: dynamics.inertia, FitParameter.VISCOSITY: dynamics.viscosity,
               FitParameter.ZERO_OFFSET: 0.0}
    # Every unknown is base + scale * x; x starts at 1 for the physical
    # parameters (in units of their values in the file), at 0 for the rest.
    unknowns = list(names) + ['start_theta', 'start_omega']
    base = np.array([0.0] * len(names) + [theta[0], omega0])
    scale = np.array([initial[p] if p is not FitParameter.ZERO_OFFSET else 1e-2 for p in names]
                     + [1e-2, 1e-1])
    relative = np.array([p is not FitParameter.ZERO_OFFSET for p in names] + [False, False])
    x0 = np.where(relative, 1.0, 0.0)

    def unpack(x_rows):
        values = base + np.atleast_2d(x_rows) * scale
        named = {p: values[:, k] for k, p in enumerate(unknowns)}
        return (named.get(FitParameter.INERTIA, dynamics.inertia),
                named.get(FitParameter.VISCOSITY, dynamics.viscosity),
                named.get(FitParameter.ZERO_OFFSET, np.zeros(len(values))),
                named['start_theta'], named['start_omega'])

    def model_of(x_rows):
        inertia, viscosity, offset, start_theta, start_omega = unpack(x_rows)
        return offset, simulate(geometry, dynamics, schedule, t, start_theta, start_omega,
                                inertia, viscosity, rtol=rtol, atol=atol)

    def residuals(x_rows):
        offset, model = model_of(x_rows)
        return theta[None, :] + offset[:, None] - model

    evaluations = [0]

    def told(values):
        if progress is not None:
            progress(evaluations[0], float(np.sqrt(np.mean(values ** 2))))

    def fun(x):
        evaluations[0] += 1
        values = residuals(x)[0]
        told(values)
        return values

    def jac(x):
        # Forward differences, every unknown in one integration of the batch.
        steps = np.where(relative, _DIFFERENCE_STEP * np.maximum(np.abs(x), 1e-3),
                         _ABSOLUTE_STEP)
        rows = np.vstack([x] + [x + np.eye(len(x))[k] * steps[k] for k in range(len(x))])
        evaluations[0] += 1
        values = residuals(rows)
        told(values[0])
        return ((values[1:] - values[0]) / steps[:, None]).T

    lower = np.where(relative, 1e-6, -np.inf)
    before = fun(x0)
    result = least_squares(fun, x0, jac=jac, bounds=(lower, np.inf), method='trf',
                           xtol=1e-10, ftol=1e-12, gtol=1e-10, max_nfev=200)
    after = result.fun
    variance = float(np.sum(after ** 2)) / max(len(t) - len(unknowns), 1)
    jacobian = jac(result.x)
    _, singular, directions = np.linalg.svd(jacobian, full_matrices=False)
    if not singular[-1] > FIT_RANK_TOLERANCE * singular[0]:
        weights = np.abs(directions[-1])
        tangled = [str(u) for u, w in zip(unknowns, weights) if w >= 0.3 * weights.max()]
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
    model = model_of(result.x)[1][0]
    rms_before, max_before = deviation(before, 0.0)
    rms_after, max_after = deviation(after, 0.0)
    return FitResult(
        names=tuple(names), values={p: float(v) for p, v in zip(names, values)},
        errors={p: float(e) for p, e in zip(names, errors)},
        initial={p: float(initial[p]) for p in names}, rms_before=rms_before,
        max_before=max_before, rms_after=rms_after, max_after=max_after, model_theta=model,
        residual_std=math.sqrt(variance), evaluations=evaluations[0],
        converged=bool(result.success), message=str(result.message),
        start_theta=float(values[-2]), start_omega=float(values[-1]),
        start_errors=(float(errors[-2]), float(errors[-1])), warnings=warnings)


def fitted_dynamics(dynamics, fit):
    """Return ``dynamics`` with the fitted inertia and viscosity in."""
    changes = {p.value: fit.values[p] for p in fit.names if p is not FitParameter.ZERO_OFFSET}
    return replace(dynamics, **changes)


# --------------------------------------------------------------------------
# Everything at once
# --------------------------------------------------------------------------

def analyse_recording(recording, config, settings=None, fit=(), params_source='defaults',
                      fit_progress=None):
    """
    Measure a :class:`Recording` against ``config`` (a RigConfig); return a :class:`BagAnalysis`.

    ``settings`` are the monitor's (:class:`MonitorSettings`, default its
    defaults); ``fit`` the :class:`FitParameter` to fit (none: no fit),
    ``fit_progress`` the ``progress`` of :func:`fit_rig`. Joint states it
    cannot use are dropped first (:func:`usable_samples`), with a note.
    Raises :class:`InvalidParameter` when there is nothing to analyse.
    """
    settings = settings or MonitorSettings.from_parameters()
    geometry, dynamics = config.geometry, config.dynamics
    recording, dropped = usable_samples(recording, dynamics)
    theta_d, theta_d_source, schedule, command_start, notes = command_of(recording, config)
    notes[:0] = dropped
    if recording.recovered:
        notes.insert(0, f'the bag was cut short ({recording.recovered})')
    if not dynamics.theta_min < theta_d < dynamics.theta_max:
        raise InvalidParameter('theta_d', f'{theta_d:.6g} rad from {theta_d_source} lies '
                                          'outside the joint range of the parameters')
    index, onset = find_onset(recording, geometry, schedule, command_start, settings)
    if onset is None:
        notes.append('the start of the run is not seen in the joint states (no effort showing '
                     'the command, no release): timed from the first joint state after the '
                     'command')
        index = min(int(np.searchsorted(recording.t, command_start)), len(recording.t) - 1)
        onset = Onset(_sample(recording, index), SettlingFrom.FIRST_SAMPLE)
    schedule = _place_changes(recording, geometry, dynamics, schedule, index,
                              settings.effort_tolerance)
    tensions = np.asarray(schedule.tensions[-1], dtype=float)
    stability = analyse(config, theta_d=theta_d, tensions=tensions, with_stable_set=False)
    t = recording.t[index:]
    theta = recording.theta[index:]
    omega = recording.omega[index:]
    if len(t) < 2:
        raise InvalidParameter(recording.source or 'bag',
                               'the run has fewer than two joint states after its start')
    machine = ConvergenceStateMachine(settings.tolerance, settings.settle_window,
                                      settings.rest_velocity, stability, geometry, dynamics,
                                      onset)
    for k in range(index, len(recording.t)):
        machine.update(_sample(recording, k))
    theta_start, omega_start = float(theta[0]), float(omega[0])
    step = abs(theta_d - theta_start)
    band = SETTLING_BAND * step
    beyond = overshoot(theta, theta_d, theta_start)
    at_rest = abs(float(omega[-1])) < settings.rest_velocity
    model_theta = simulate(geometry, dynamics, schedule, t, theta_start, omega_start)
    model_rms, model_max = deviation(theta, model_theta)
    analysis = BagAnalysis(
        source=recording.source, storage=recording.storage, joint_name=recording.joint_name,
        params_source=params_source, config=config, geometry=geometry, dynamics=dynamics,
        tensions=tuple(float(x) for x in tensions), schedule=schedule, theta_d=theta_d,
        theta_d_source=theta_d_source, theta_min=dynamics.theta_min,
        theta_max=dynamics.theta_max, stability=stability, timed_from=onset.settling_from,
        t_start=float(t[0]), theta_start=theta_start, omega_start=omega_start,
        t=t - t[0], theta=theta, omega=omega, final_error=float(theta[-1] - theta_d),
        settling_time=settling_time(t, theta, theta_d, band), settling_band=band,
        monitor_settling_time=float(machine.settling_time),
        overshoot=beyond, overshoot_percent=100.0 * beyond / step if step > 0.0 else math.nan,
        verdict=machine.state, at_rest=at_rest,
        ended_at=machine.resting_place(float(theta[-1])) if at_rest else RestingPlace.UNKNOWN,
        consistent=machine.consistent, prediction=machine.prediction.reason,
        monitor=settings, model_t=t - t[0], model_theta=model_theta, model_rms=model_rms,
        model_max=model_max, recording=recording, notes=notes)
    if fit:
        analysis.fit = fit_rig(geometry, dynamics, schedule, t, theta, omega_start, fit,
                               progress=fit_progress)
        analysis.notes.extend(analysis.fit.warnings)
    return analysis
