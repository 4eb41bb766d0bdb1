"""
A recorded run, measured, compared with the model and fitted: the core of ``analyze_bag``.

Pure numpy/scipy on arrays (no ROS, no bag library): a
:class:`~musculo_ros.core.recorded_run.Recording` holds what a bag of a run contains, and
:func:`analyse_recording` turns it into a :class:`~musculo_ros.core.bag_analysis.BagAnalysis`:

- **the run**: the recording's events replayed in receive order through
  the monitor's own core (:func:`musculo_ros.core.observation.replay`):
  the command (a ramp of setpoints in one direction is one), its onset
  (command, release or lost samples), the run, its verdict and *the*
  settling time (the monitor's band ``tolerance`` for ``settle_window``)
  are what the live monitor would have said of the same messages;
- **the measures** (:mod:`musculo_ros.core.step_measures`): final error,
  the step settling time into 2 % of the step ``|theta_d - theta(0)|``
  for good, the overshoot, and where the link came to rest
  (:func:`musculo_ros.core.basin_rules.resting_place`);
- **the model**: eq:peq integrated from the recorded state at the run's
  start under the recorded tensions, piecewise constant
  (:func:`musculo_ros.core.integration.simulate`, restarted at every change
  and joint-limit crossing), and its RMS and largest deviation from the record;
- **the fit**: inertia, viscosity and an encoder zero offset fitted to
  the recorded angle (:func:`musculo_ros.core.fit.fit_rig`), with
  standard errors from the Jacobian.

Joint states with a non-finite angle or velocity, or with one no rig
sends, are dropped first, with a note of how many and when
(:func:`musculo_ros.core.fit.usable_samples`).

Setpoints carry no stamp: a setpoint is put on the joint states' clock
at the stamp of the first joint state the bag received after it, and,
where the joint states carry effort, moved to just before the first one
that shows it applied.
"""

from collections.abc import Callable, Sequence
from dataclasses import replace
import math
from typing import Optional

from musculo_ros.core.bag_analysis import BagAnalysis, Release
from musculo_ros.core.basin_rules import resting_place
from musculo_ros.core.config import Dynamics, RigConfig
from musculo_ros.core.convergence import ConvergenceStateMachine
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.fit import fit_rig, FitParameter, Trial, usable_samples
from musculo_ros.core.integration import simulate, TensionSchedule, Trajectories
from musculo_ros.core.model import commanded_tensions, FloatArray, RigGeometry
from musculo_ros.core.monitor_rules import unbalanced_text
from musculo_ros.core.observation import (compare_live, Event, live_verdict, MonitorSettings,
                                          Replay, replay, Setpoint, Target)
from musculo_ros.core.onset import mid_count, Onset, release_instant, shows_tensions
from musculo_ros.core.recorded_run import Recording, sample_at
from musculo_ros.core.stability import analyse
from musculo_ros.core.step_measures import (deviation, overshoot, step_band,
                                            step_settling_time)
from musculo_ros.core.vocabulary import RestingPlace, SettlingFrom
from musculo_ros.core.wire import THETA_D
import numpy as np
import numpy.typing as npt

# How far (s) before a setpoint's arrival in the bag the rig may already show it:
# the recorder hears the setpoint and the joint states over different connections.
_ARRIVAL_SLACK = 0.5


# --------------------------------------------------------------------------
# The run's start and its tensions
# --------------------------------------------------------------------------

def _events(recording: Recording, config: RigConfig,
            notes: list[str]) -> tuple[float, str, list[Event], list[Event]]:
    """
    Return ``(theta_d, source, given, events)``: the recording's events and those of ``config``.

    Without targets, theta_d is that of ``config``; without setpoints, the
    tensions are the commander's v(theta_d) of ``config`` (weights hung by
    hand): each is given to the monitor before the first joint state.
    """
    events = recording.events()
    if len(recording.theta_d_values):
        theta_d, source = float(recording.theta_d_values[-1]), f'/{THETA_D}'
        if np.any(recording.theta_d_values != theta_d):
            notes.append('the bag holds several targets: the last run is analysed')
    else:
        theta_d, source = float(config.theta_d), 'params'
    first = float(np.min(recording.received))
    given: list[Event] = [] if len(recording.theta_d_values) else [Target(first, theta_d)]
    if len(recording.setpoints) == 0:
        command = commanded_tensions(config.geometry, theta_d, config.control.muscle1_tension,
                                     config.control.max_tension)
        notes.append('no setpoints in the bag: tensions v(theta_d) from the parameters')
        given.append(Setpoint(first, tuple(float(x) for x in command)))
    elif not np.any(recording.setpoints[-1]):
        raise InvalidParameter(recording.source or 'bag',
                               'the last setpoint is (0, 0) N: the rig ended limp, with no '
                               'command to analyse')
    return theta_d, source, given, events


def _schedule(recording: Recording, rep: Replay, notes: list[str]) -> TensionSchedule:
    """Return the run's :class:`TensionSchedule`: the monitor's command, else the last setpoint."""
    if rep.commands:
        return TensionSchedule(np.array([at for at, _ in rep.commands]),
                               np.array([f for _, f in rep.commands]))
    # Tensions that never balanced at theta_d are no command to the monitor.
    notes.append(f'{unbalanced_text()}, so the monitor took no command: is the parameter '
                 "file the rig's?")
    times = recording.on_joint_clock(recording.setpoint_received[-1:])
    return TensionSchedule(times, recording.setpoints[-1:].copy())


def _place_changes(recording: Recording, geometry: RigGeometry, dynamics: Dynamics,
                   schedule: TensionSchedule, onset_index: int,
                   tolerance: float) -> TensionSchedule:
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
        shows = shows_tensions(geometry, theta[lo:hi], effort[lo:hi], [schedule.tensions[k]],
                               tolerance)
        hits = np.flatnonzero(shows)
        if len(hits):
            index = lo + int(hits[0])
            times[k] = _change_time(geometry, dynamics, t[index - 1:index + 1],
                                    theta[index - 1], omega[index - 1], omega[index],
                                    schedule.tensions[k - 1], schedule.tensions[k])
    order = np.argsort(times, kind='stable')
    return TensionSchedule(times[order], schedule.tensions[order])


def _change_time(geometry: RigGeometry, dynamics: Dynamics, interval: FloatArray,
                 theta0: float, omega0: float, omega1: float, old: npt.ArrayLike,
                 new: npt.ArrayLike) -> float:
    """Return when in ``interval`` (two stamps) tensions ``old`` became ``new``."""
    ends: list[float] = []
    for tensions in (old, new):
        constant = TensionSchedule(np.array([-math.inf]), np.asarray(tensions)[None, :])
        model = simulate(geometry, dynamics, constant, interval, theta0, omega0)
        ends.append(float(model.omega[0, -1]))
    spread = ends[1] - ends[0]
    share = 0.5 if spread == 0.0 else 1.0 - (omega1 - ends[0]) / spread
    return float(interval[0] + min(max(share, 0.0), 1.0) * (interval[1] - interval[0]))


def _end_speed(t: FloatArray, theta: FloatArray, settings: MonitorSettings) -> float:
    """
    Return how fast (rad/s) the link moved over the last ``settle_window`` of the record.

    The largest distance of a reading in that window from the last one, less one
    count (``resolution``), over the window: not the last sample's velocity, which
    on an encoder's counts is a filtered difference quotient that jumps at every
    change of count, so that a link at rest would read as moving when the record
    ends just after one.
    """
    recent = theta[t >= t[-1] - settings.settle_window]
    moved = float(np.max(np.abs(recent - theta[-1]))) if len(recent) else 0.0
    return max(0.0, moved - settings.resolution) / settings.settle_window


# --------------------------------------------------------------------------
# A release: where the run starts
# --------------------------------------------------------------------------

def _from_rest(geometry: RigGeometry, dynamics: Dynamics, tensions: npt.ArrayLike,
               start: tuple[float, float], t: npt.ArrayLike) -> Trajectories:
    """Return the model's Trajectories at ``t`` from rest at ``start`` = (instant, angle)."""
    instant, angle = start
    times = np.asarray(t, dtype=float)
    schedule = TensionSchedule.constant(tensions)
    after = times >= instant
    if not np.any(after):
        model = simulate(geometry, dynamics, schedule, [instant], angle, 0.0)
        held = np.full((1, len(times)), angle)
        return replace(model, t=times, theta=held, omega=np.zeros_like(held))
    model = simulate(geometry, dynamics, schedule, times[after], angle, 0.0,
                     start_time=instant)
    # Before the release the link is held at rest.
    theta = np.concatenate([np.full((1, int(np.count_nonzero(~after))), angle), model.theta], 1)
    omega = np.concatenate([np.zeros((1, int(np.count_nonzero(~after)))), model.omega], 1)
    return replace(model, t=times, theta=theta, omega=omega)


def _release(recording: Recording, geometry: RigGeometry, dynamics: Dynamics,
             tensions: npt.ArrayLike, held: float, departure: int, crossing: int,
             settings: MonitorSettings) -> tuple[float, float]:
    """Return (instant s, angle rad) of the release: see :func:`.onset.release_instant`."""
    middle = float(mid_count(held, settings.resolution, settings.direction))

    def theta_from_rest(instant: float, times: FloatArray) -> FloatArray:
        return _from_rest(geometry, dynamics, tensions, (instant, middle), times).theta[0]

    instant = release_instant(recording.t, recording.theta, departure, crossing,
                              settings.resolution, theta_from_rest, settings.direction)
    return instant, middle


# --------------------------------------------------------------------------
# Everything at once
# --------------------------------------------------------------------------

def analyse_recording(recording: Recording, config: RigConfig,
                      settings: Optional[MonitorSettings] = None,
                      fit: Sequence[FitParameter] = (), params_source: str = 'defaults',
                      fit_progress: Optional[Callable[[int, float], None]] = None
                      ) -> BagAnalysis:
    """
    Measure a :class:`Recording` against ``config`` (a RigConfig); return a :class:`BagAnalysis`.

    ``settings`` are the monitor's (:class:`MonitorSettings`, default its
    defaults); ``fit`` the :class:`~musculo_ros.core.fit.FitParameter` to
    fit (none: no fit), ``fit_progress`` the ``progress`` of
    :func:`~musculo_ros.core.fit.fit_rig`. Joint states it cannot use are
    dropped first (:func:`~musculo_ros.core.fit.usable_samples`), with a note.
    Raises :class:`InvalidParameter` when there is nothing to analyse.
    """
    settings = settings or MonitorSettings.from_parameters()
    geometry, dynamics = config.geometry, config.dynamics
    recording, notes = usable_samples(recording, dynamics)
    if recording.recovered:
        notes.insert(0, f'the bag was cut short ({recording.recovered})')
    theta_d, theta_d_source, given, events = _events(recording, config, notes)
    if not dynamics.theta_min < theta_d < dynamics.theta_max:
        raise InvalidParameter('theta_d', f'{theta_d:.6g} rad from {theta_d_source} lies '
                                          'outside the joint range of the parameters')
    rep = replay(given + events, config, settings)
    tracker = rep.core.tracker
    schedule = _schedule(recording, rep, notes)
    # With a command the monitor took, its analysis; else that of the last setpoint.
    stability = tracker.analysis
    if not rep.commands or stability is None:
        stability = analyse(config, theta_d=theta_d, tensions=schedule.tensions[-1],
                            with_stable_set=False)
    machine = tracker.machine
    if machine is None:
        notes.append('the start of the run is not seen in the joint states (no effort showing '
                     'the command, no release): timed from the first joint state after the '
                     'command')
        index = min(int(np.searchsorted(recording.t, schedule.times[0])), len(recording.t) - 1)
        machine = ConvergenceStateMachine(
            settings.tolerance, settings.settle_window, settings.rest_velocity, stability,
            geometry, dynamics, Onset(sample_at(recording, index), SettlingFrom.FIRST_SAMPLE))
        for k in range(index, len(recording.t)):
            machine.update(sample_at(recording, k))
    else:
        index = int(np.searchsorted(recording.t, machine.onset.sample.t))
    schedule = _place_changes(recording, geometry, dynamics, schedule, index,
                              settings.effort_tolerance)
    tensions = np.asarray(schedule.tensions[-1], dtype=float)
    t = recording.t[index:]
    theta = recording.theta[index:]
    omega = recording.omega[index:]
    if len(t) < 2:
        raise InvalidParameter(recording.source or 'bag',
                               'the run has fewer than two joint states after its start')
    theta_start, omega_start = float(theta[0]), float(omega[0])
    step = abs(theta_d - theta_start)
    band = step_band(theta_d, theta_start)
    beyond = overshoot(theta, theta_d, theta_start)
    # One rule for where it came to rest (basin_rules); at rest is anything but moving.
    ended_at = resting_place(stability, float(theta[-1]), _end_speed(t, theta, settings),
                             settings.tolerance, settings.rest_velocity)
    at_rest = ended_at not in (RestingPlace.MOVING, RestingPlace.UNKNOWN)
    released = None
    held = machine.onset.held  # a release's (RELEASE onsets have it)
    if (machine.onset.settling_from is SettlingFrom.RELEASE and held is not None
            and settings.resolution > 0.0):
        # A link let go at rest: the model starts where the run really starts, at rest at
        # the held count's middle, at the release instant the departure's samples tell.
        released = _release(recording, geometry, dynamics, tensions, held.theta,
                            index, index + len(machine.onset.replay), settings)
        model = _from_rest(geometry, dynamics, tensions, released, t)
    else:
        model = simulate(geometry, dynamics, schedule, t, theta_start, omega_start)
    model_theta = model.theta[0]
    model_rms, model_max = deviation(theta, model_theta)
    analysis = BagAnalysis(
        source=recording.source, storage=recording.storage, joint_name=recording.joint_name,
        params_source=params_source, config=config, geometry=geometry, dynamics=dynamics,
        tensions=tuple(float(x) for x in tensions), schedule=schedule, theta_d=theta_d,
        theta_d_source=theta_d_source, theta_min=dynamics.theta_min,
        theta_max=dynamics.theta_max, stability=stability,
        timed_from=machine.onset.settling_from, t_start=float(t[0]), theta_start=theta_start,
        omega_start=omega_start, t=t - t[0], theta=theta, omega=omega,
        final_error=float(theta[-1] - theta_d), settling_time=float(machine.settling_time),
        step_settling_time=step_settling_time(t, theta, theta_d, band), step_band=band,
        overshoot=beyond, overshoot_percent=100.0 * beyond / step if step > 0.0 else math.nan,
        verdict=machine.state, at_rest=at_rest,
        ended_at=ended_at,
        consistent=machine.consistent, prediction=machine.prediction.reason,
        monitor=settings, model_t=t - t[0], model_theta=model_theta, model_rms=model_rms,
        model_max=model_max, recording=recording, replay=rep, notes=notes,
        joint_states_missed=rep.core.joint_states_missed,
        model_crossings=tuple((float(at - t[0]), th, om) for at, th, om in model.crossings[0]),
        release=None if released is None else Release(
            float(released[0] - t[0]), released[1],
            float(recording.t[index + len(machine.onset.replay)] - released[0]),
            settings.resolution))
    analysis.live = live_verdict(recording.statuses, float(np.max(recording.received)))
    if analysis.live is not None:
        # The live monitor heard only the bag's messages, not what the parameters add.
        heard = replay(events, config, settings) if given else rep
        comparison = compare_live(analysis.live, heard)
        analysis.live_differences = comparison.differences
        analysis.live_explained = comparison.explained
        analysis.live_explanation = comparison.explanation()
        notes.extend(analysis.live.notes)
    if fit:
        trial = Trial(schedule, t, theta, theta_start, omega_start, label=recording.source)
        analysis.fit = fit_rig(geometry, dynamics, [trial], fit, progress=fit_progress)
        analysis.notes.extend(analysis.fit.warnings)
    return analysis
