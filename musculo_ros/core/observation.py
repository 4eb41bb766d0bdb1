"""
One observation stream: what the stability monitor decides, live and over a recording.

Free of ROS. The monitor's inputs are :data:`Event` values, each with the
time it was received (s): a :class:`Target` (theta_d), a :class:`Setpoint`
(the tensions) or a :class:`Joint` (one joint state).
:class:`MonitorCore` takes them one by one and decides everything the
``stability_monitor`` node decides: whether a command is new, the same,
a ramp or unbalanced (:func:`musculo_ros.core.monitor_rules.classify_command`,
:class:`musculo_ros.core.monitor_rules.MismatchWatch`), its analysis, and
the run (:class:`musculo_ros.core.convergence.ConvergenceTracker`). The
node only turns messages into events and the core's status into
``/diagnostics``.

:func:`replay` runs the same core over a recording's events in receive
order: that is how ``analyze_bag`` finds the command, the onset and the
verdict, by the monitor's own rules. :func:`live_verdict` reads what the
live monitor said (its statuses in the bag) and :func:`compare_live`
names every difference between the two, and which of them the live
monitor's own lost joint states explain.
"""

import collections
from dataclasses import dataclass, field
import math
from typing import Iterable, Mapping, Optional, Sequence, Union

from musculo_ros.core.config import check_value, RigConfig
from musculo_ros.core.convergence import ConvergenceTracker
from musculo_ros.core.monitor_rules import (classify_command, CommandKind,
                                            level_and_message, MismatchWatch, settled_text,
                                            several_sources, status_values)
from musculo_ros.core.node_parameters import MONITOR_PARAMETERS, specs
from musculo_ros.core.onset import (JointSample, missing_samples, RECENT_SAMPLES,
                                    resolution_warning)
from musculo_ros.core.stability import analyse, StabilityAnalysis
from musculo_ros.core.vocabulary import RunState, SettlingFrom
from musculo_ros.core.wire import Status, STATUS_NAME
import numpy as np


@dataclass(frozen=True)
class Target:
    """A target theta_d (rad) received at ``received`` (s)."""

    received: float
    theta_d: float


@dataclass(frozen=True)
class Setpoint:
    """Tensions (N) received at ``received`` (s)."""

    received: float
    tensions: tuple


@dataclass(frozen=True)
class Joint:
    """One joint state received at ``received`` (s); its own stamp is ``sample.t``."""

    received: float
    sample: JointSample


Event = Union[Target, Setpoint, Joint]


@dataclass(frozen=True)
class MonitorSettings:
    """
    The stability monitor's parameters that decide a run.

    No field has a default: :meth:`from_parameters` takes each from the
    monitor's parameter specs, the one home of their defaults.
    """

    tolerance: float
    settle_window: float
    rest_velocity: float
    effort_tolerance: float
    release_threshold: float
    stale_timeout: float
    resolution: float  # rad, one count of the encoder (0: exact)
    # The encoder's direction: which way from the angle a floor-quantised reading lies.
    direction: int

    @classmethod
    def from_parameters(cls, values: Optional[Mapping[str, object]] = None
                        ) -> 'MonitorSettings':
        """Take the monitor's parameters from flat ``values`` (a parameter file), else defaults."""
        values = values or {}
        chosen: dict = {}
        for spec in MONITOR_PARAMETERS:
            if spec.name in cls.__dataclass_fields__:
                chosen[spec.name] = check_value(spec, values.get(spec.name, spec.default))
        # One count of the encoder is the resolution of a reading: the departure of a
        # release is the last sample within it of the held angle.
        counts, direction = specs('encoder.counts_per_revolution', 'encoder.direction')
        per_revolution = check_value(counts, values.get(counts.name, counts.default))
        chosen['resolution'] = 2.0 * math.pi / per_revolution
        chosen['direction'] = check_value(direction, values.get(direction.name, direction.default))
        return cls(**chosen)


@dataclass(frozen=True)
class Change:
    """What one input did: the state before and after, and what the node should say."""

    before: RunState
    after: RunState
    run: int
    kind: Optional[CommandKind] = None  # what a target or setpoint was to the monitor
    new_command: Optional[StabilityAnalysis] = None  # a NEW command, analysed: a new run
    mismatch: bool = False  # unbalanced tensions that have lasted: nodes disagree on the rig
    warning: Optional[str] = None  # to log once: the band is too narrow for the encoder


# The status key of the joint states the monitor missed in the current run.
MISSED_KEY = 'joint_states_missed'


class MonitorCore:
    """
    Everything the stability monitor decides, fed one input at a time.

    ``commands`` holds ``(received, tensions)`` of the current command:
    its NEW setpoint and every RESCALED one after it (a ramp).

    It also counts the joint states missing from its stream (gaps in
    their stamps: :func:`musculo_ros.core.onset.missing_samples`): those of
    the current run, from the sample before its onset on, are
    :attr:`joint_states_missed`, in the status as ``joint_states_missed``.
    """

    def __init__(self, config: RigConfig, settings: MonitorSettings) -> None:
        self.config = config
        self.settings = settings
        self.tracker = ConvergenceTracker(settings.tolerance, settings.settle_window,
                                          settings.rest_velocity, settings.effort_tolerance,
                                          settings.release_threshold, settings.resolution)
        self.mismatch = MismatchWatch()
        self.theta_d: Optional[float] = None
        self.tensions: Optional[np.ndarray] = None
        self.commands: list = []
        self.publishers: tuple = ()  # the nodes publishing the joint states
        self._analysed: Optional[tuple] = None
        self._last_joint: Optional[float] = None  # when the last joint state came (s)
        self._last_stamp: Optional[float] = None  # the last joint state's own stamp (s)
        # (stamp after the gap, samples missing) of the recent gaps: a command's onset
        # may lie among the recent samples it replays (as far back as the detector keeps).
        self._gaps: collections.deque = collections.deque(maxlen=RECENT_SAMPLES)
        self._missed = 0  # joint states missing from the stream since the start
        self._run_base = 0  # ... of them before the current run's onset
        self._counted: Optional[tuple] = None  # (run, onset stamp) _run_base is of
        # Said once, at the first joint state without effort (an encoder's reading).
        self._resolution_note = resolution_warning(settings.tolerance, settings.resolution)

    def target(self, theta_d: float, now: float) -> Change:
        """Take a target theta_d (rad) received at ``now`` (s, any steady clock)."""
        self.theta_d = float(theta_d)
        return self._take_command(now)

    def setpoint(self, tensions: Sequence[float], now: float) -> Change:
        """Take tensions (N) received at ``now`` (s)."""
        self.tensions = np.array(tensions, dtype=float)
        return self._take_command(now)

    def _take_command(self, now: float) -> Change:
        tracker = self.tracker
        before = tracker.state
        kind = classify_command(self.config.geometry, self.theta_d, self.tensions,
                                self._analysed)
        mismatch = self.mismatch.observe(kind, now, self.tensions)
        if kind not in (CommandKind.NEW, CommandKind.RESCALED) or self.tensions is None:
            return Change(before, tracker.state, tracker.run, kind, mismatch=mismatch)
        tensions = self.tensions.copy()
        self._analysed = (self.theta_d, tensions)
        analysis = analyse(self.config, theta_d=self.theta_d, tensions=tensions,
                           with_stable_set=False)
        if kind is CommandKind.RESCALED:
            self.commands.append((now, tensions))
            tracker.rescale(analysis)
            self._follow_run()
            return Change(before, tracker.state, tracker.run, kind, mismatch=mismatch)
        self.commands = [(now, tensions)]
        tracker.command(analysis, self.config.geometry, self.config.dynamics)
        self._follow_run()
        return Change(before, tracker.state, tracker.run, kind, analysis, mismatch)

    def joint_state(self, sample: JointSample, now: float) -> Change:
        """Take one joint state received at ``now`` (s)."""
        tracker = self.tracker
        before = tracker.state
        self._last_joint = now
        if len(self.publishers) > 1:
            # Two rigs' samples interleaved: judged by nobody (the status says ERROR).
            return Change(before, before, tracker.run)
        if (before is RunState.STALE and self._last_stamp is not None
                and 0.0 <= sample.t - self._last_stamp <= self.settings.stale_timeout):
            # Silent in wall time only (this monitor, or the rig, descheduled on a loaded
            # machine): the stream's own time went on from where it stopped, as did the run.
            tracker.resume()
        self._count_gap(sample.t)
        after = tracker.update(sample.t, sample.theta, sample.omega, sample.effort)
        self._follow_run()
        warning = None
        if sample.effort is None and self._resolution_note is not None:
            warning, self._resolution_note = self._resolution_note, None
        return Change(before, after, tracker.run, warning=warning)

    def _count_gap(self, stamp: float) -> None:
        """Count the samples missing between the last joint state's stamp and ``stamp``."""
        last, self._last_stamp = self._last_stamp, stamp
        if last is not None and stamp < last:
            self._gaps.clear()  # the clock went back (the tracker starts a new run)
            return
        if last is None:
            return
        # The period of the samples before this one (the detector's, of its recent samples).
        missing = missing_samples(stamp - last, self.tracker.detector.sample_period())
        if missing:
            self._missed += missing
            self._gaps.append((stamp, missing))

    def _follow_run(self) -> None:
        """At a new onset, set aside the samples missed before it: they are no loss of the run."""
        started = self.tracker.run_started
        key = None if started is None else (self.tracker.run, started)
        if key == self._counted:
            return
        self._counted = key
        # The gap that ends at the onset counts: it is what hid the step.
        self._run_base = self._missed - sum(missing for stamp, missing in self._gaps
                                            if started is not None and stamp >= started)

    @property
    def joint_states_missed(self) -> int:
        """Return the joint states missing from the current run, from its onset's gap on."""
        return 0 if self._counted is None else self._missed - self._run_base

    def check_stale(self, now: float) -> Change:
        """At ``now`` (s): the run goes stale after ``stale_timeout`` without joint states."""
        tracker = self.tracker
        before = tracker.state
        if (self._last_joint is not None and before is not RunState.STALE
                and now - self._last_joint > self.settings.stale_timeout):
            tracker.mark_stale()
        return Change(before, tracker.state, tracker.run)

    def set_publishers(self, publishers: Sequence[str]) -> Optional[str]:
        """Take the publishers of the joint states; return the error to log when they changed."""
        publishers = tuple(sorted(publishers))
        if publishers == self.publishers:
            return None
        self.publishers = publishers
        return several_sources(publishers)

    def status(self, session: str) -> tuple:
        """Return ``(level, message, values)`` of the status as it stands."""
        level, message = level_and_message(self.tracker, self.mismatch.mismatched,
                                           several_sources(self.publishers))
        values = status_values(self.tracker, session, self.mismatch.mismatched,
                               self.publishers)
        values[MISSED_KEY] = str(self.joint_states_missed)
        return level, message, values

    def transition_line(self, change: Change) -> Optional[str]:
        """Return the line the monitor logs for ``change``, None when the state stayed."""
        if change.after is change.before:
            return None
        tracker = self.tracker
        detail = ''
        if change.after is RunState.CONVERGED:
            detail = ' ' + settled_text(tracker.settling_time, tracker.settling_from)
        elif change.after is RunState.DIVERGED:
            detail = f': at {tracker.theta:+.6f} rad, {tracker.resting_place().phrase}'
        elif change.after is RunState.STALE:
            detail = f': no joint state for {self.settings.stale_timeout:g} s'
        return f'run {change.run}: {change.before} -> {change.after}{detail}'


@dataclass(frozen=True)
class Transition:
    """A change of the run's state in a replay, at the stamp of the joint state that made it."""

    stamp: float
    run: int
    before: RunState
    after: RunState
    settling_time: float
    settling_from: SettlingFrom


@dataclass
class Replay:
    """
    A recording replayed through :class:`MonitorCore`.

    ``commands`` are ``(stamp, tensions)`` of the last run's command, each
    put on the joint states' clock at the stamp of the first joint state
    received at or after it (one received after the last goes past that
    by the difference in receive times). ``period`` is the median
    interval of the joint states' stamps (s).
    """

    core: MonitorCore
    transitions: list = field(default_factory=list)
    commands: list = field(default_factory=list)
    period: float = math.nan
    joint_states: int = 0

    @property
    def states(self) -> list:
        """Return the states the runs went through, from ``waiting``."""
        return [RunState.WAITING] + [t.after for t in self.transitions]


def _note(result: Replay, change: Change, stamp: float) -> None:
    """Keep the transitions of ``change`` in ``result``."""
    if change.after is change.before:
        return
    tracker = result.core.tracker
    steps = [change.before, change.after]
    verdicts = (RunState.CONVERGED, RunState.DIVERGED)
    if change.before is RunState.WAITING and change.after in verdicts:
        # Every run starts converging at its onset (ConvergenceStateMachine): a run that
        # started and ended within one input went through it.
        steps.insert(1, RunState.CONVERGING)
    for before, after in zip(steps[:-1], steps[1:]):
        result.transitions.append(Transition(stamp, change.run, before, after,
                                             float(tracker.settling_time),
                                             tracker.settling_from))


def replay(events: Iterable[Event], config: RigConfig, settings: MonitorSettings) -> Replay:
    """
    Run a :class:`MonitorCore` over ``events`` in receive order; return its :class:`Replay`.

    Everything the monitor decides is replayed but staleness
    (:meth:`MonitorCore.check_stale`), which cannot be honestly: the live
    monitor times ``stale_timeout`` on its own steady clock, which no bag
    holds. The receive times are the recorder's node clock: sim time on
    ``use_sim_time``, which stops with ``/clock`` (no gap where the live
    monitor saw one) and runs at ``real_time_factor`` (gaps scaled); and,
    on wall time too, they are when the recorder heard each message, not
    the monitor, so a gap near the timeout falls either side. A live run
    that went stale and came back as a new one shows up in
    :func:`compare_live` as a difference of run and states.
    """
    core = MonitorCore(config, settings)
    result = Replay(core)
    stamps: list = []
    pending: list = []  # the current command's inputs not yet on the joint clock
    on_clock: list = []
    last = None  # (received, stamp) of the last joint state
    for event in events:
        if isinstance(event, Joint):
            change = core.joint_state(event.sample, event.received)
            stamps.append(event.sample.t)
            on_clock += [(event.sample.t, tensions) for _, tensions in pending]
            pending = []
            last = (event.received, event.sample.t)
            _note(result, change, event.sample.t)
            continue
        if isinstance(event, Target):
            change = core.target(event.theta_d, event.received)
        else:
            change = core.setpoint(event.tensions, event.received)
        if change.kind is CommandKind.NEW:
            pending, on_clock = [], []
        if change.kind in (CommandKind.NEW, CommandKind.RESCALED):
            pending.append(core.commands[-1])
        # A command heard after the rig took it is replayed from the recent samples at
        # once: its run may start and end in this one step. Stamped at the last joint state.
        _note(result, change, math.nan if last is None else last[1])
    if last is not None:
        on_clock += [(last[1] + received - last[0], tensions) for received, tensions in pending]
    result.commands = on_clock
    result.joint_states = len(stamps)
    intervals = np.diff(np.sort(np.asarray(stamps, dtype=float)))
    intervals = intervals[intervals > 0.0]
    result.period = float(np.median(intervals)) if len(intervals) else math.nan
    return result


# --------------------------------------------------------------------------
# What the live monitor said, against the replay
# --------------------------------------------------------------------------

# The keys of the monitor's status that must be the same live and replayed (as text).
COMPARED_KEYS = ('state', 'settling_from', 'consistent', 'resting_place')


@dataclass(frozen=True)
class LiveVerdict:
    """
    What the live monitor said of the last run of a recording: its last status.

    ``states`` are the states its statuses went through, consecutive
    repeats out, without the ``stale`` after the last joint state (the
    rig stops first). ``values`` are the key/values of its last status.
    """

    session: str
    run: int
    states: tuple
    values: Mapping[str, str]
    statuses: int  # how many statuses of this session the bag holds
    notes: tuple = ()

    @property
    def state(self) -> RunState:
        return RunState(self.values['state'])

    @property
    def settling_time(self) -> float:
        return float(self.values['settling_time'])

    @property
    def settling_from(self) -> SettlingFrom:
        return SettlingFrom(self.values['settling_from'])

    @property
    def consistent(self) -> bool:
        return self.values['consistent'] == 'true'

    @property
    def joint_states_missed(self) -> Optional[int]:
        """Return the joint states the live monitor missed in its run, None if not said."""
        said = self.values.get(MISSED_KEY)
        return None if said is None else int(said)

    def as_dict(self) -> dict:
        """Return what it says as JSON-ready values."""
        settling = self.settling_time
        return {'session': self.session, 'run': self.run,
                'states': [s.value for s in self.states], 'state': self.state.value,
                'settling_time_s': settling if math.isfinite(settling) else None,
                'settling_from': self.settling_from.value, 'consistent': self.consistent,
                'resting_place': self.values.get('resting_place', 'none'),
                'joint_states_missed': self.joint_states_missed,
                'statuses': self.statuses, 'notes': list(self.notes)}


def live_verdict(statuses: Sequence[Status], last_joint: float,
                 name: str = STATUS_NAME) -> Optional[LiveVerdict]:
    """
    Return the :class:`LiveVerdict` of the statuses called ``name``, None if there are none.

    ``last_joint`` is when the last joint state was received (s, the
    statuses' clock). With statuses of several monitoring sessions the
    last session's are taken, with a note naming them all.
    """
    mine = sorted((s for s in statuses if s.name == name and 'session' in s.values
                   and 'state' in s.values), key=lambda s: s.stamp)
    if not mine:
        return None
    sessions = list(dict.fromkeys(s.values['session'] for s in mine))
    notes: tuple[str, ...] = () if len(sessions) == 1 else (
        f'statuses of {len(sessions)} monitoring sessions ({", ".join(sessions)}): '
        f'those of {sessions[-1]} are compared',)
    mine = [s for s in mine if s.values['session'] == sessions[-1]]
    # The rig stops before the monitor does: a stale after its last joint state is the end.
    # On sim time the monitor's clock stops with the rig's /clock, at that joint state's
    # stamp: a stale at the very instant of the last joint state is the end too.
    kept = [s for s in mine
            if not (RunState(s.values['state']) is RunState.STALE and s.stamp >= last_joint)] \
        or mine[:1]
    # A stale that its run outlived was a pause of the joint states in wall time, not in
    # theirs (MonitorCore.joint_state resumes the run): no state of the run.
    resumed, outlived = set(), set()
    for status in reversed(kept):
        if RunState(status.values['state']) is not RunState.STALE:
            outlived.add(status.values['run'])
        elif status.values['run'] in outlived:
            resumed.add(id(status))
    if resumed:
        notes += ('the live monitor went stale within a run that went on (its joint states '
                  'paused in wall time, not in their own)',)
    states = [RunState(s.values['state']) for s in kept if id(s) not in resumed]
    distinct = tuple(s for k, s in enumerate(states) if k == 0 or s is not states[k - 1])
    last = kept[-1].values
    return LiveVerdict(sessions[-1], int(last['run'].rpartition('/')[2]), distinct,
                       dict(last), len(mine), notes)


def _is_subsequence(part: Sequence, whole: Sequence) -> bool:
    remaining = iter(whole)
    return all(any(item is other for other in remaining) for item in part)


# What lost joint states can move: where the run is timed from, and so its settling time.
LOSS_MOVABLE = ('settling_from', 'settling_time')


@dataclass(frozen=True)
class LiveComparison:
    """
    What the live monitor said against the replay.

    ``differences``: every difference the live monitor's losses do not
    explain ([]: it agrees). ``explained``: those they do (then
    ``differences`` is empty): the live monitor missed ``missed`` more
    joint states of its run than the replay finds missing in the
    recording, and only where the run is timed from (the live run from
    after lost samples) and its settling time differ.
    """

    differences: list
    explained: list = field(default_factory=list)
    missed: int = 0

    def explanation(self) -> Optional[str]:
        """Say what the losses explain, None when they explain nothing."""
        if not self.explained:
            return None
        return (f'the live monitor missed {self.missed} joint states the recorder kept: '
                + '; '.join(self.explained))


def compare_live(live: LiveVerdict, rep: Replay) -> LiveComparison:
    """
    Return every difference between what the live monitor said and the replay.

    The live states must be a subsequence of the replay's (statuses come
    a few times a second of wall time: they may miss a short state,
    never invent one); the last state, where it was timed from, the
    consistency, the resting place and the run number must be equal, and
    the settling times agree to one sample period (NaN only with NaN).

    A live monitor that lost joint states the recorder kept (its
    ``joint_states_missed`` more than the replay's) may time its run from
    the first sample after the loss, and so settle at another time: when
    these are all that differ, they are explained
    (:class:`LiveComparison`), not differences. Anything else that
    differs is a difference, losses or not.
    """
    replayed = rep.core.status(live.session)[2]
    differences = []  # (key, text)
    if not _is_subsequence(live.states, rep.states):
        differences.append(('states', 'states ' + ' -> '.join(s.value for s in live.states)
                            + ' against ' + ' -> '.join(s.value for s in rep.states)))
    for key in COMPARED_KEYS:
        if live.values.get(key) != replayed[key]:
            differences.append((key, f'{key} {replayed[key]} against {live.values.get(key)}'))
    if live.run != rep.core.tracker.run:
        differences.append(('run', f'run {rep.core.tracker.run} against {live.run}'))
    settling, ours = live.settling_time, float(rep.core.tracker.settling_time)
    if math.isnan(settling) != math.isnan(ours) or (
            not math.isnan(ours) and not abs(ours - settling) <= rep.period):
        differences.append(('settling_time', f'settling_time {ours:.3f} against '
                            f'{settling:.3f} s (one sample: {rep.period:.3g} s)'))
    texts = [text for _, text in differences]
    missed = (live.joint_states_missed or 0) - rep.core.joint_states_missed
    keys = {key for key, _ in differences}
    # A loss hides a step (the live run is timed from after it), never invents one.
    explained = (keys and missed > 0 and keys <= set(LOSS_MOVABLE)
                 and ('settling_from' not in keys
                      or live.settling_from is SettlingFrom.AFTER_LOSS))
    if explained:
        return LiveComparison([], texts, missed)
    return LiveComparison(texts, [], max(missed, 0))
