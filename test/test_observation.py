"""The monitor's core fed events, live and replayed, and the live verdict against the replay."""

import math

from musculo_ros.core.convergence import ConvergenceTracker
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.model import commanded_tensions
from musculo_ros.core.observation import (compare_live, Joint, live_verdict, MonitorCore,
                                          MonitorSettings, replay, Setpoint, Target)
from musculo_ros.core.onset import JointSample
from musculo_ros.core.stability import analyse
from musculo_ros.core.vocabulary import RunState, SettlingFrom
from musculo_ros.core.wire import Status, STATUS_NAME
import numpy as np
import pytest

SETTINGS = MonitorSettings.from_parameters()


def command(config):
    return commanded_tensions(config.geometry, config.theta_d, config.control.muscle1_tension,
                              config.control.max_tension)


def run_of(config, changes, t_end=4.0, rate=200.0):
    """Return the joint states, with effort, of a rig whose tensions change at ``changes``."""
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    pending = list(changes)
    samples = []
    for t in np.arange(0.0, t_end, 1.0 / rate):
        while pending and pending[0][0] <= t:
            at, tensions = pending.pop(0)
            rig.set_tensions(tensions, at)
        theta, omega = rig.advance(t)
        samples.append(JointSample(float(t), float(theta), float(omega), float(rig.torque())))
    return samples


def test_replay_equals_a_tracker_fed_directly(paper_config):
    config = paper_config('paper_rig_stable')
    tensions = command(config)
    samples = run_of(config, [(0.5011, tensions)])
    events = [Target(0.0, config.theta_d)]
    tracker = ConvergenceTracker(SETTINGS.tolerance, SETTINGS.settle_window,
                                 SETTINGS.rest_velocity, SETTINGS.effort_tolerance,
                                 SETTINGS.release_threshold)
    states = [tracker.state]
    for sample in samples:
        if sample.t >= 0.5011 and not any(isinstance(e, Setpoint) for e in events):
            events.append(Setpoint(0.5011, tuple(tensions)))
            tracker.command(analyse(config, theta_d=config.theta_d, tensions=tensions,
                                    with_stable_set=False), config.geometry, config.dynamics)
            states.append(tracker.state)
        events.append(Joint(sample.t, sample))
        states.append(tracker.update(sample.t, sample.theta, sample.omega, sample.effort))
    rep = replay(events, config, SETTINGS)
    distinct = [s for k, s in enumerate(states) if k == 0 or s is not states[k - 1]]
    assert rep.states == distinct == [RunState.WAITING, RunState.CONVERGING,
                                      RunState.CONVERGED]
    # The same code twice over the same samples: the same numbers.
    assert rep.core.tracker.settling_time == tracker.settling_time
    assert rep.core.tracker.run_started == tracker.run_started
    assert rep.core.tracker.settling_from is SettlingFrom.COMMAND
    assert rep.period == pytest.approx(0.005)
    assert rep.joint_states == len(samples)


def test_a_setpoint_heard_after_the_rig_took_it_is_replayed(paper_config):
    # The rig took the command at 0.5011 s; the monitor hears it 0.3 s later.
    config = paper_config('paper_rig_stable')
    tensions = command(config)
    samples = run_of(config, [(0.5011, tensions)])
    events = [Target(0.0, config.theta_d)] + [Joint(s.t, s) for s in samples]
    late = next(k for k, e in enumerate(events) if isinstance(e, Joint) and e.received > 0.8)
    events.insert(late, Setpoint(0.8, tuple(tensions)))
    rep = replay(events, config, SETTINGS)
    tracker = rep.core.tracker
    assert tracker.settling_from is SettlingFrom.COMMAND
    assert 0.5011 <= tracker.run_started < 0.5011 + 0.005
    assert tracker.state is RunState.CONVERGED
    # Placed on the joint clock where the monitor heard it; the run is timed from the rig.
    assert 0.8 <= rep.commands[0][0] <= 0.805 + 1e-9


def test_a_ramp_is_one_run(paper_config):
    config = paper_config('paper_rig_stable')
    final = command(config)
    changes = [(0.2013 + 0.02 * k, final * (k + 1) / 10.0) for k in range(10)]
    samples = run_of(config, changes)
    events = [Target(0.0, config.theta_d)] + [Joint(s.t, s) for s in samples] \
        + [Setpoint(at, tuple(f)) for at, f in changes]
    events.sort(key=lambda e: e.received)
    rep = replay(events, config, SETTINGS)
    assert rep.core.tracker.run == 1
    assert len(rep.commands) == 10
    assert np.allclose(rep.commands[-1][1], final)
    assert rep.core.tracker.settling_from is SettlingFrom.COMMAND
    assert rep.core.tracker.run_started == pytest.approx(0.2013, abs=0.005)
    assert rep.states[-1] is RunState.CONVERGED


def test_unbalanced_tensions_that_last_are_a_mismatch_and_no_command(paper_config):
    config = paper_config('paper_rig_stable')
    core = MonitorCore(config, SETTINGS)
    core.target(config.theta_d, 0.0)
    wrong = command(paper_config('paper_sim_unstable'))
    changes = [core.setpoint(wrong, now) for now in (0.0, 1.0, 2.5)]
    assert [c.mismatch for c in changes] == [False, False, True]
    assert all(c.new_command is None for c in changes)
    level, message, values = core.status('s')
    assert values['parameter_mismatch'] == 'true' and int(level) == 2
    assert core.tracker.analysis is None


def test_joint_states_of_two_publishers_are_judged_by_nobody(paper_config):
    config = paper_config('paper_rig_stable')
    core = MonitorCore(config, SETTINGS)
    core.target(config.theta_d, 0.0)
    core.setpoint(command(config), 0.0)
    assert core.set_publishers(['/a/sim_rig', '/b/sim_rig']) is not None
    assert core.set_publishers(['/b/sim_rig', '/a/sim_rig']) is None  # no change, no error
    core.joint_state(JointSample(0.0, config.theta0, 0.0, None), 0.0)
    assert math.isnan(core.tracker.theta)
    level, message, _ = core.status('s')
    assert int(level) == 2 and 'publishers of /joint_states' in message


def test_a_stream_that_stops_goes_stale_after_the_timeout(paper_config):
    config = paper_config('paper_rig_stable')
    core = MonitorCore(config, SETTINGS)
    assert core.check_stale(100.0).after is RunState.WAITING  # nothing heard yet
    core.joint_state(JointSample(0.0, config.theta0, 0.0, None), 10.0)
    assert core.check_stale(10.0 + SETTINGS.stale_timeout).after is RunState.WAITING
    change = core.check_stale(10.0 + SETTINGS.stale_timeout + 0.01)
    assert change.after is RunState.STALE
    assert core.transition_line(change).startswith('run 0: waiting -> stale')


def converged_replay(config):
    tensions = command(config)
    events = [Target(0.0, config.theta_d), Setpoint(0.5011, tuple(tensions))] + [
        Joint(s.t, s) for s in run_of(config, [(0.5011, tensions)])]
    events.sort(key=lambda e: e.received)
    return replay(events, config, SETTINGS)


def statuses_of(session, rows):
    """Return monitor statuses ``(received, state, settling_time, settling_from)``, run 1."""
    return [Status(at, STATUS_NAME, 0, state, {
        'session': session, 'run': f'{session}/1', 'state': state,
        'settling_time': settling, 'settling_from': origin, 'consistent': 'true',
        'resting_place': 'none'}) for at, state, settling, origin in rows]


def test_the_live_statuses_of_the_same_run_agree_with_its_replay(paper_config):
    config = paper_config('paper_rig_stable')
    rep = converged_replay(config)
    settling = rep.core.tracker.settling_time
    # Live, a status a few times a second: it saw converging, then converged a little
    # more than half a sample later (another float path, the same rule).
    live = live_verdict(statuses_of('s', [
        (0.2, 'waiting', 'nan', 'first joint state'),
        (1.2, 'converging', 'nan', 'command'),
        (3.7, 'converged', f'{settling + 0.6 * rep.period:.9g}', 'command')]), last_joint=4.0)
    assert live.state is RunState.CONVERGED and live.run == 1
    assert live.states == (RunState.WAITING, RunState.CONVERGING, RunState.CONVERGED)
    assert compare_live(live, rep).differences == []


def test_compare_live_names_each_difference(paper_config):
    config = paper_config('paper_rig_stable')
    rep = converged_replay(config)
    settling = rep.core.tracker.settling_time
    late = live_verdict(statuses_of('s', [
        (3.7, 'converged', f'{settling + 1.5 * rep.period:.9g}', 'command')]), 4.0)
    (difference,) = compare_live(late, rep).differences
    assert difference.startswith('settling_time ')
    diverged = live_verdict(statuses_of('s', [(3.7, 'diverged', 'nan', 'release')]), 4.0)
    differences = compare_live(diverged, rep).differences
    assert [d.split()[0] for d in differences] == ['states', 'state', 'settling_from',
                                                   'settling_time']
    assert 'state converged against diverged' in differences


def test_a_stale_after_the_last_joint_state_is_not_a_difference(paper_config):
    config = paper_config('paper_rig_stable')
    rep = converged_replay(config)
    settling = f'{rep.core.tracker.settling_time:.9g}'
    rows = [(3.7, 'converged', settling, 'command'), (4.5, 'stale', settling, 'command')]
    live = live_verdict(statuses_of('s', rows), last_joint=4.0)
    assert live.state is RunState.CONVERGED and compare_live(live, rep).differences == []
    # On sim time the monitor's clock stops with the rig's: its stale is stamped at the
    # instant of the last joint state, and is the end too.
    live = live_verdict(statuses_of('s', rows), last_joint=4.5)
    assert live.state is RunState.CONVERGED and compare_live(live, rep).differences == []
    # A stale while the joint states still came is a difference.
    live = live_verdict(statuses_of('s', rows), last_joint=5.0)
    assert live.state is RunState.STALE
    assert compare_live(live, rep).differences[0].startswith('states ')


def test_the_last_of_several_sessions_is_compared_with_a_note():
    rows = [(1.0, 'converged', '1.5', 'command')]
    live = live_verdict(statuses_of('first', rows) + statuses_of('second', rows)
                        + [Status(2.0, 'musculo_ros/encoder', 0, 'ok', {'state': 'x'})], 3.0)
    assert live.session == 'second' and live.statuses == 1
    assert live.notes == ('statuses of 2 monitoring sessions (first, second): those of '
                          'second are compared',)
    assert live_verdict([Status(2.0, 'musculo_ros/encoder', 0, 'ok', {})], 3.0) is None


def test_a_run_replayed_at_once_from_a_late_command_went_through_converging(paper_config):
    # The bag got the setpoint only after the rig had converged: the replay of the recent
    # samples starts and ends the run within that one input.
    config = paper_config('paper_rig_stable')
    tensions = command(config)
    samples = run_of(config, [(0.5011, tensions)])
    events = [Target(0.0, config.theta_d)] + [Joint(s.t, s) for s in samples] \
        + [Setpoint(samples[-1].t + 0.001, tuple(tensions))]
    rep = replay(events, config, SETTINGS)
    assert rep.states == [RunState.WAITING, RunState.CONVERGING, RunState.CONVERGED]
    assert rep.core.tracker.settling_from is SettlingFrom.COMMAND
    assert 0.5011 <= rep.core.tracker.run_started < 0.5011 + 0.005


def test_the_line_of_a_converged_run_says_its_settling_time_and_what_it_is_timed_from(
        paper_config):
    config = paper_config('paper_rig_stable')
    core = MonitorCore(config, SETTINGS)
    core.target(config.theta_d, 0.0)
    lines = [core.transition_line(core.setpoint(command(config), 0.5011))]
    for sample in run_of(config, [(0.5011, command(config))]):
        lines.append(core.transition_line(core.joint_state(sample, sample.t)))
    lines = [line for line in lines if line is not None]
    tracker = core.tracker
    assert tracker.state is RunState.CONVERGED
    assert lines[-1] == (f'run 1: converging -> converged after {tracker.settling_time:.3f} s '
                         'from the command')


def stream_of(config, lost=()):
    """Return the events of converged_replay's run, less the joint states stamped in ``lost``."""
    tensions = command(config)
    events = [Target(0.0, config.theta_d), Setpoint(0.5011, tuple(tensions))] + [
        Joint(s.t, s) for s in run_of(config, [(0.5011, tensions)])
        if not any(lo < s.t < hi for lo, hi in lost)]
    events.sort(key=lambda e: e.received)
    return events


def live_of(rep, session='live'):
    """Return the LiveVerdict of a replay's last status, as its monitor would have said it."""
    values = rep.core.status(session)[2]
    return live_verdict([Status(10.0, STATUS_NAME, 0, values['state'], values)], 10.0)


# Joint states lost at the step (the rig takes the command at 0.5011 s, sampled at
# 200 Hz): the sample at 0.45 s still shows the old tensions, the next one heard is 0.55 s.
AT_THE_STEP = ((0.451, 0.549),)


def test_joint_states_lost_at_the_step_are_counted_in_the_status(paper_config):
    config = paper_config('paper_rig_stable')
    lossy = replay(stream_of(config, AT_THE_STEP), config, SETTINGS)
    assert lossy.core.tracker.settling_from is SettlingFrom.AFTER_LOSS
    # 0.45 to 0.55 s is twenty periods of 5 ms: nineteen samples missing.
    assert lossy.core.status('s')[2]['joint_states_missed'] == '19'
    full = replay(stream_of(config), config, SETTINGS)
    assert full.core.status('s')[2]['joint_states_missed'] == '0'


def test_joint_states_lost_before_the_run_are_no_loss_of_the_run(paper_config):
    # Lost while waiting, long before the step: the run's onset is witnessed.
    config = paper_config('paper_rig_stable')
    lossy = replay(stream_of(config, ((0.101, 0.199),)), config, SETTINGS)
    assert lossy.core.tracker.settling_from is SettlingFrom.COMMAND
    assert lossy.core.joint_states_missed == 0


def test_a_live_monitor_that_lost_the_step_is_explained_not_a_difference(paper_config):
    config = paper_config('paper_rig_stable')
    full = replay(stream_of(config), config, SETTINGS)
    live = live_of(replay(stream_of(config, AT_THE_STEP), config, SETTINGS))
    assert live.joint_states_missed == 19
    comparison = compare_live(live, full)
    assert comparison.differences == []
    assert [d.split()[0] for d in comparison.explained] == ['settling_from', 'settling_time']
    assert comparison.explanation().startswith(
        'the live monitor missed 19 joint states the recorder kept: settling_from command '
        'against first joint state after lost samples; settling_time ')


def test_lost_joint_states_do_not_explain_another_verdict(paper_config):
    config = paper_config('paper_rig_stable')
    full = replay(stream_of(config), config, SETTINGS)
    lossy = live_of(replay(stream_of(config, AT_THE_STEP), config, SETTINGS))
    values = dict(lossy.values, state='diverged', consistent='false')
    live = live_verdict([Status(10.0, STATUS_NAME, 2, 'diverged', values)], 10.0)
    comparison = compare_live(live, full)
    assert comparison.explained == [] and comparison.explanation() is None
    assert [d.split()[0] for d in comparison.differences] == [
        'states', 'state', 'settling_from', 'consistent', 'settling_time']


def test_a_difference_without_a_loss_of_the_live_monitor_is_not_explained(paper_config):
    # The same live statuses, but the live monitor says it missed nothing (or a bag of
    # before the count): where the run is timed from is a difference.
    config = paper_config('paper_rig_stable')
    full = replay(stream_of(config), config, SETTINGS)
    lossy = live_of(replay(stream_of(config, AT_THE_STEP), config, SETTINGS))
    for values in (dict(lossy.values, joint_states_missed='0'),
                   {k: v for k, v in lossy.values.items() if k != 'joint_states_missed'}):
        live = live_verdict([Status(10.0, STATUS_NAME, 0, 'converged', values)], 10.0)
        comparison = compare_live(live, full)
        assert comparison.explained == []
        assert [d.split()[0] for d in comparison.differences] == ['settling_from',
                                                                  'settling_time']


def test_joint_states_back_where_they_stopped_resume_the_run(paper_config):
    # The monitor heard nothing for longer than stale_timeout of its own clock, but the
    # stream's stamps go on from where they stopped: a pause in wall time, the same run.
    config = paper_config('paper_rig_stable')
    core = MonitorCore(config, SETTINGS)
    events = stream_of(config)
    for event in events[:400]:
        if isinstance(event, Joint):
            core.joint_state(event.sample, event.received)
        elif isinstance(event, Target):
            core.target(event.theta_d, event.received)
        else:
            core.setpoint(event.tensions, event.received)
    assert core.check_stale(100.0).after is RunState.STALE
    for event in events[400:]:
        core.joint_state(event.sample, 100.0 + event.received)
    full = replay(events, config, SETTINGS)
    assert core.tracker.run == full.core.tracker.run == 1
    assert core.tracker.state is RunState.CONVERGED
    assert core.tracker.settling_time == full.core.tracker.settling_time
    # A stream back with stamps past the timeout stopped in its own time: a new run.
    core.check_stale(200.0)
    last = events[-1].sample
    core.joint_state(JointSample(last.t + 2.0 * SETTINGS.stale_timeout, last.theta, 0.0,
                                 last.effort), 200.1)
    assert core.tracker.run == 2


def test_a_stale_within_a_run_that_went_on_is_no_state_of_it(paper_config):
    config = paper_config('paper_rig_stable')
    rep = converged_replay(config)
    settling = f'{rep.core.tracker.settling_time:.9g}'
    live = live_verdict(statuses_of('s', [
        (1.2, 'converging', 'nan', 'command'), (1.5, 'stale', 'nan', 'command'),
        (1.6, 'stale', 'nan', 'command'), (1.7, 'converging', 'nan', 'command'),
        (3.7, 'converged', settling, 'command')]), last_joint=4.0)
    assert live.states == (RunState.CONVERGING, RunState.CONVERGED)
    assert 'went stale within a run that went on' in live.notes[0]
    assert compare_live(live, rep).differences == []
