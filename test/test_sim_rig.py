"""``sim_rig``: in process where DDS is not the point, over DDS where it is."""

import math
import re
import time

from conftest import DEADLINE, Inbox, wait_until
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import internal_force, joint_torque
from musculo_ros.core.sim_schedule import MAX_BURST
from musculo_ros.nodes import topics
from musculo_ros.nodes.sim_rig import MAX_LAG, SimRig
from musculo_ros.tools.closed_loop import NodeProcess, ros_arguments
import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray
from test_dynamics import STEP_HORIZON, step_reference


def _sim(in_process, **parameters):
    """Start SimRig in process with a probe that publishes setpoints and reads states."""
    sim = in_process.node(SimRig, **parameters)
    probe = in_process.probe()
    states = Inbox(probe, topics.JOINT_STATES)
    setpoints = topics.publisher(probe, topics.TENSION_SETPOINTS)
    assert in_process.spin_until(lambda: len(states) > 0
                                 and setpoints.get_subscription_count() > 0)
    return sim, states, setpoints


def _joint(message):
    return topics.parse_joint_state(message, 'joint1')


def test_malformed_and_over_limit_setpoints_are_dropped_and_the_rig_keeps_working(
        in_process, capfd):
    _, states, setpoints = _sim(in_process, theta0=0.1, rate=200.0)
    bad = [[1.0], [1.0, 2.0, 3.0], [math.nan, 1.0], [1.0, -2.0], [math.inf, 1.0],
           [1e9, 1e9], [7.84, 20.5]]  # the last two above control.max_tension (20 N)
    for data in bad:
        setpoints.publish(Float64MultiArray(data=data))
    count = len(states)
    assert in_process.spin_until(lambda: len(states) > count + 100)
    assert _joint(states.last).theta == 0.1  # limp and at rest: nothing was applied
    assert _joint(states.last).effort == 0.0
    # And it keeps working: a good setpoint moves the rig.
    setpoints.publish(topics.setpoint_message([7.84, 7.0]))
    assert in_process.spin_until(lambda: _joint(states.last).theta != 0.1)
    output = capfd.readouterr().err
    assert 'dropped a setpoint on /tension_setpoints: data' in output
    # Throttled: a burst of bad messages gives one warning, not one each.
    assert output.count('dropped a setpoint') < len(bad)


@pytest.mark.parametrize('bad,field', [
    ([1.0], 'data: expected 2 tensions'), ([1.0, 2.0, 3.0], 'data: expected 2 tensions'),
    ([math.nan, 1.0], 'data[0]: tension must be finite'),
    ([1.0, math.inf], 'data[1]: tension must be finite'),
    ([1.0, -2.0], 'data[1]: a muscle cannot push'),
    ([7.84, 20.5], 'data[1]: 20.5 N exceeds control.max_tension')])
def test_after_a_bad_setpoint_the_last_good_tensions_stay(in_process, paper_config, capfd,
                                                          bad, field):
    config = paper_config('paper_rig_stable')
    _, states, setpoints = _sim(in_process, rate=200.0)
    good = internal_force(config.geometry, config.theta_d, 7.84)
    marker = internal_force(config.geometry, config.theta_d, 5.0)  # another good one

    def applied(forces):
        sample = _joint(states.last)
        return sample.effort == pytest.approx(
            float(joint_torque(config.geometry, sample.theta, forces)), abs=1e-12)
    setpoints.publish(topics.setpoint_message(good))
    assert in_process.spin_until(lambda: _joint(states.last).effort != 0.0 and applied(good))
    first_loaded = len(states) - 1
    setpoints.publish(Float64MultiArray(data=bad))
    warnings = []

    def warned():
        warnings.append(capfd.readouterr().err)
        return f'dropped a setpoint on /tension_setpoints: {field}' in ''.join(warnings)
    assert in_process.spin_until(warned)
    count = len(states)
    assert in_process.spin_until(lambda: len(states) > count + 20)
    # The marker comes after the bad setpoint on the same topic: once it acts,
    # the bad one has long been taken.
    setpoints.publish(topics.setpoint_message(marker))
    assert in_process.spin_until(lambda: not applied(good) and applied(marker))
    samples = [_joint(m) for m in states.messages[first_loaded:]]
    switch = next(i for i, s in enumerate(samples)
                  if s.effort != pytest.approx(float(joint_torque(config.geometry, s.theta, good)),
                                               abs=1e-12))
    assert switch > 20  # the good tensions, sample after sample, the bad one in between
    for sample in samples[:switch]:
        assert sample.effort == pytest.approx(
            float(joint_torque(config.geometry, sample.theta, good)), abs=1e-12)
    for sample in samples[switch:]:
        assert sample.effort == pytest.approx(
            float(joint_torque(config.geometry, sample.theta, marker)), abs=1e-12)


def test_over_limit_warning_names_max_tension(in_process, capfd):
    _, states, setpoints = _sim(in_process, rate=100.0)
    setpoints.publish(topics.setpoint_message([1e9, 1e9]))
    count = len(states)
    assert in_process.spin_until(lambda: len(states) > count + 20)
    assert 'exceeds control.max_tension (20 N)' in capfd.readouterr().err
    assert _joint(states.last).effort == 0.0


def _grid_indices(stamps, rate):
    """Return the sample numbers k of ``stamps`` (s), asserting each lies on the grid k / rate."""
    stamps = np.asarray(stamps)
    k = np.round(stamps * rate)
    assert np.all(np.abs(stamps * rate - k) < 1e-6)
    return k


def test_samples_lie_on_the_grid_and_a_late_tick_catches_up(in_process):
    sim, states, _ = _sim(in_process, publish_clock=True, rate=200.0)
    # The executor does not run (a stalled process) until the simulation owes
    # at least 30 samples past the newest one received: then it catches up.
    newest = _joint(states.last).t
    assert wait_until(lambda: sim.sim_time() >= newest + 30 / 200.0, interval=0.005)
    owed_until = sim.sim_time()
    assert in_process.spin_until(lambda: _joint(states.last).t >= owed_until - 1 / 200.0)
    k = _grid_indices([_joint(m).t for m in states.messages], 200.0)
    # Every sample k / rate, none missing and none twice, across the stall too.
    assert np.array_equal(np.diff(k), np.ones(len(k) - 1))
    assert k[-1] - round(newest * 200.0) >= 30


class SteppedWall:
    """A wall clock that the test moves: what sim_rig and its integrator read as time.monotonic."""

    def __init__(self):
        self.now = time.monotonic()

    def monotonic(self):
        return self.now

    @staticmethod
    def time():
        return time.time()


@pytest.fixture
def stepped_wall(monkeypatch):
    from musculo_ros.core import dynamics
    from musculo_ros.nodes import sim_rig
    wall = SteppedWall()
    monkeypatch.setattr(sim_rig, 'time', wall)
    monkeypatch.setattr(dynamics, 'time', wall)  # the integrator's deadline
    return wall


def test_clock_goes_out_once_a_clock_period_and_never_ahead_of_the_samples(in_process,
                                                                           stepped_wall):
    # The wall clock moves only when the test moves it, 10 ms at a time, and
    # each step waits until the samples it makes due have arrived: a tick of
    # sim_rig has run at that wall time. clock_rate 20 Hz: one /clock for every
    # 50 ms period of the wall clock that a tick ran in, whatever the number
    # of ticks, and none more.
    rate, clock_period, step = 500.0, 1.0 / 20.0, 0.01
    origin = stepped_wall.now  # where sim_rig's grid of clock periods starts
    sim = in_process.node(SimRig, publish_clock=True, rate=rate, clock_rate=20.0)
    probe = in_process.probe()
    states = Inbox(probe, topics.JOINT_STATES)
    clocks = Inbox(probe, topics.CLOCK)

    def move_to(wall_time):
        stepped_wall.now = wall_time
        due = math.floor(sim.sim_time() * rate + 1e-9)
        assert in_process.spin_until(lambda: len(states) > 0
                                     and round(_joint(states.last).t * rate) >= due)
    # Discovery: what is published before it is lost, so the clock moves on until
    # the probe hears both topics.
    for _ in range(1000):
        stepped_wall.now += step
        if in_process.spin_until(lambda: len(states) > 0 and len(clocks) > 0, 0.1):
            break
    assert len(states) > 0 and len(clocks) > 0
    # From the start of a period no tick has run in yet (3 ms into it, off the
    # period boundaries), 100 steps: a second of wall time, 20 periods.
    first_period = math.floor((stepped_wall.now - origin) / clock_period) + 1
    start = origin + first_period * clock_period + 0.003
    # The newest sample at the first step (real-time factor 1: simulated time is
    # wall time since start); every earlier /clock carries an earlier one.
    window_start = math.floor((start - origin) * rate + 1e-9) / rate
    step_times = [start + i * step for i in range(100)]
    for wall_time in step_times:
        move_to(wall_time)
    # One step into a period of its own: its /clock comes after every earlier one.
    last_period = math.floor((step_times[-1] - origin) / clock_period)
    end = origin + (last_period + 1) * clock_period + 0.003
    move_to(end)
    end_stamp = math.floor(sim.sim_time() * rate + 1e-9) / rate
    assert in_process.spin_until(lambda: topics.seconds(clocks.last.clock) >= end_stamp - 1e-9)
    clock_times = [topics.seconds(m.clock) for m in clocks.messages]
    in_window = [t for t in clock_times if window_start - 1e-9 <= t < end_stamp - 1e-9]
    periods = {math.floor((t - origin) / clock_period) for t in step_times}
    assert len(periods) == 20
    assert len(in_window) == len(periods)
    # Each /clock carries the stamp of a sample published: the newest one, at
    # the first step of its period.
    sample_numbers = set(_grid_indices([_joint(m).t for m in states.messages], rate))
    assert set(_grid_indices(clock_times, rate)) <= sample_numbers
    firsts = [min(t for t in step_times if math.floor((t - origin) / clock_period) == period)
              for period in sorted(periods)]
    expected = [math.floor((t - origin) * rate + 1e-9) / rate for t in firsts]
    assert in_window == pytest.approx(expected, abs=1e-9)
    assert sim.sim_time() >= clock_times[-1]


def test_a_simulation_that_falls_behind_slows_down_says_by_how_much_and_skips_nothing(
        in_process, paper_config, capfd):
    # Falling behind for real: a penalty 10^4 times stiffer than the paper's, and
    # the link resting on it, pressed into theta_min by the unstable case's
    # tensions. DOP853's steps are then bounded by the contact's stiffness
    # (some 30 wall seconds a simulated second here), far below real time.
    config = paper_config('paper_sim_unstable')
    values = config.as_parameters()
    values.update({'dynamics.penalty_epsilon': 1e-7, 'theta0': values['dynamics.theta_min']})
    forces = internal_force(config.geometry, config.theta_d, config.control.muscle1_tension)
    sim, states, _ = _sim(in_process, publish_clock=True, rate=100.0, real_time_factor=1.0,
                          initial_tensions=[float(f) for f in forces], **values)
    logged = []

    def warned():
        logged.append(capfd.readouterr().err)
        return 'running slower than real_time_factor 1' in ''.join(logged)
    assert in_process.spin_until(warned, DEADLINE * 3)
    held_back = re.search(r'simulated time held back by (\d+\.\d+) s so far', ''.join(logged))
    assert held_back, ''.join(logged)
    # It slowed down only once it was more than MAX_LAG behind (rate x 1).
    assert float(held_back.group(1)) > MAX_LAG
    count = len(states)
    assert in_process.spin_until(lambda: len(states) > count + 5, DEADLINE * 3)
    # Every sample, before and after it slowed down: none skipped, none twice.
    samples = [_joint(m) for m in states.messages]
    k = _grid_indices([s.t for s in samples], 100.0)
    assert np.array_equal(np.diff(k), np.ones(len(k) - 1))
    assert all(s.theta <= config.dynamics.theta_min for s in samples)  # in the stiff contact


def test_a_simulation_too_fast_to_publish_slows_down_in_bursts_and_goes_on_answering(
        in_process, paper_config, capfd):
    # 500 Hz at a real-time factor of 1000: 500000 joint states a wall second,
    # far more than rclpy can publish. The limp rig at rest needs no integration
    # step, so only the callback's own bounds (time and MAX_BURST) keep it short.
    config = paper_config('paper_rig_stable')
    sim, states, setpoints = _sim(in_process, publish_clock=True, rate=500.0,
                                  real_time_factor=1000.0, wake_rate=1000.0)
    published, bursts = [], [0]
    publish, catch_up = sim._joint_states.publish, sim._catch_up

    def recorded_publish(message):
        bursts[-1] += 1
        if bursts[-1] > 10 * MAX_BURST:  # a callback that would never end
            raise AssertionError(f'{bursts[-1]} joint states in one callback')
        published.append(_joint(message))
        publish(message)

    def counted_catch_up(now, deadline):
        bursts.append(0)
        catch_up(now, deadline)
    sim._joint_states.publish, sim._catch_up = recorded_publish, counted_catch_up
    logged = []

    def warned():
        logged.append(capfd.readouterr().err)
        return 'running slower than real_time_factor 1000' in ''.join(logged)
    assert in_process.spin_until(warned)
    held_back = re.search(r'simulated time held back by (\d+\.\d+) s so far', ''.join(logged))
    assert held_back and float(held_back.group(1)) > MAX_LAG * 1000.0
    # It still answers: a setpoint acts on the samples that follow it.
    forces = internal_force(config.geometry, config.theta_d, 7.84)
    setpoints.publish(topics.setpoint_message(forces))
    assert in_process.spin_until(lambda: published[-1].effort != 0.0)
    assert max(bursts) <= MAX_BURST
    k = _grid_indices([sample.t for sample in published], 500.0)
    assert np.array_equal(np.diff(k), np.ones(len(k) - 1))  # none skipped, none twice


def test_a_tension_change_applies_at_the_simulated_time_it_arrived(in_process, paper_config):
    config = paper_config('paper_rig_stable')
    _, states, setpoints = _sim(in_process, publish_clock=True, rate=200.0)
    forces = internal_force(config.geometry, config.theta_d, 7.84)
    setpoints.publish(topics.setpoint_message(forces))
    assert in_process.spin_until(lambda: _joint(states.last).effort != 0.0)
    samples = [_joint(m) for m in states.messages]
    first = next(i for i, s in enumerate(samples) if s.effort != 0.0)
    # Before: limp. From the first loaded sample on: the commanded torque at each angle.
    assert all(s.effort == 0.0 for s in samples[:first])
    for s in samples[first:]:
        assert s.effort == pytest.approx(float(joint_torque(config.geometry, s.theta, forces)),
                                         abs=1e-12)


@pytest.mark.parametrize('case', ['paper_sim_stable', 'paper_rig_unstable'])
@pytest.mark.node_processes
def test_published_angle_over_dds_matches_the_reference(observer, paper_config, config_dir,
                                                        tmp_path, case):
    # What a subscriber in another process receives, against an independent
    # solution: a case that converges and one that ends in contact with a limit
    # (test_dynamics compares all four in process).
    config = paper_config(case)
    forces = internal_force(config.geometry, config.theta_d, config.control.muscle1_tension)
    sim = NodeProcess('sim_rig', ros_arguments(
        config_dir / f'{case}.yaml', publish_clock=True, real_time_factor=5.0, rate=100.0,
        initial_tensions=[float(f) for f in forces]), log_dir=tmp_path)
    # Whatever part of the first 20 s the observer hears (discovery takes the
    # first samples), at least 5 s of it, contact included for the unstable cases.
    horizon = STEP_HORIZON
    try:
        assert observer.spin_until(lambda: len(observer.trajectory) >= 500
                                   and observer.trajectory[-1][0] >= horizon, DEADLINE * 3)
    finally:
        assert sim.stop() == 0
    stamps, positions = np.array([(t, p) for t, p, _, _ in observer.trajectory
                                  if t <= horizon]).T
    assert stamps[-1] - stamps[0] >= 5.0
    reference = step_reference(case)
    assert np.max(np.abs(positions - reference(stamps))) < 1e-6
    # Stamps are simulated time on the 10 ms grid, in order.
    assert np.all(np.diff(stamps) > 0)
    assert np.all(np.abs(stamps * 100.0 - np.round(stamps * 100.0)) < 1e-6)
    if case.endswith('unstable'):
        assert np.any(positions < config.dynamics.theta_min)  # contact was exercised


def test_several_setpoints_between_two_samples_apply_in_order(in_process, paper_config):
    # 10 Hz: two setpoints land between two samples (a commander's ramp on a
    # slow clock). Both apply, in order, and the rig goes on with the second.
    config = paper_config('paper_rig_stable')
    _, states, setpoints = _sim(in_process, rate=10.0)
    full = internal_force(config.geometry, config.theta_d, 7.84)
    for share in (0.5, 1.0):
        setpoints.publish(topics.setpoint_message(share * full))
    count = len(states)
    assert in_process.spin_until(lambda: len(states) > count + 3)
    last = _joint(states.last)
    assert last.effort == pytest.approx(float(joint_torque(config.geometry, last.theta, full)),
                                        abs=1e-12)


# --- wake_rate: bursts of samples ----------------------------------------------------

def _running_timer_periods(sim):
    # The timers that run (the one-shot that answers a setpoint waits cancelled), in ns.
    return [timer.timer_period_ns for timer in sim.timers if not timer.is_canceled()]


def test_a_slow_wake_rate_publishes_every_sample_in_bursts_on_the_grid(in_process):
    # 1000 samples a second, at most 100 wake-ups: the timer wakes every 10 ms and
    # each wake-up publishes the ten samples due, none lost, stamps unchanged.
    sim, states, _ = _sim(in_process, publish_clock=True, rate=1000.0, wake_rate=100.0)
    assert _running_timer_periods(sim) == [10_000_000]
    count = len(states)
    assert in_process.spin_until(lambda: len(states) > count + 300)
    stamps = np.array([_joint(m).t for m in states.messages])
    k = np.round(stamps * 1000.0)
    assert np.all(np.abs(stamps * 1000.0 - k) < 1e-6)
    assert np.array_equal(np.diff(k), np.ones(len(k) - 1))


def test_a_setpoint_shows_in_a_joint_state_without_waiting_for_the_bursts_wake_up(
        in_process, paper_config):
    # Bursts of ten, as at the defaults, but 20 ms a sample: the first sample that
    # shows a setpoint is hardly ever due already when it arrives. Then the
    # bursts' timer is stopped, so that no next wake-up of theirs ever comes:
    # each setpoint must wake the node itself, which publishes the samples due
    # and, once it is due, the first one that shows it.
    config = paper_config('paper_rig_stable')
    sim, states, setpoints = _sim(in_process, publish_clock=True, rate=50.0, wake_rate=5.0)
    bursts, = [timer for timer in sim.timers if not timer.is_canceled()]
    bursts.cancel()
    full = internal_force(config.geometry, config.theta_d, 7.84)
    previous = np.zeros(2)
    for share in (0.5, 1.0):
        forces = share * full
        count, sent_at = len(states), sim.sim_time()
        setpoints.publish(topics.setpoint_message(forces))

        def shown(count=count, forces=forces):
            return any(_shows(_joint(m), config, forces) for m in states.messages[count:])
        assert in_process.spin_until(shown)
        samples = [_joint(m) for m in states.messages]
        first = next(i for i in range(count, len(samples))
                     if _shows(samples[i], config, forces))
        # Before it the tensions in force, from it on the new ones; its stamp on
        # the grid, not before the setpoint was sent.
        assert all(_shows(s, config, previous) for s in samples[count:first])
        assert all(_shows(s, config, forces) for s in samples[first:])
        assert samples[first].t >= sent_at
        previous = forces
    k = _grid_indices([_joint(m).t for m in states.messages], 50.0)
    assert np.array_equal(np.diff(k), np.ones(len(k) - 1))  # none skipped, none twice


def _shows(sample, config, forces):
    """Return whether a joint state's effort is the torque of ``forces`` at its angle."""
    return sample.effort == pytest.approx(
        float(joint_torque(config.geometry, sample.theta, forces)), abs=1e-12)


def test_a_sample_rate_below_wake_rate_wakes_once_a_sample(in_process):
    sim, _, _ = _sim(in_process, rate=40.0, real_time_factor=2.0, wake_rate=100.0)
    assert _running_timer_periods(sim) == [12_500_000]


def test_a_wake_rate_that_would_overfill_the_queue_is_refused_with_the_reason(in_process):
    # One wake-up a second at 1000 samples a second: bursts of 1000, the whole
    # /joint_states queue.
    assert MAX_BURST <= topics.JOINT_STATE_DEPTH // 2
    with pytest.raises(InvalidParameter) as error:
        in_process.node(SimRig, rate=1000.0, wake_rate=1.0)
    assert error.value.parameter == 'wake_rate'
    assert 'would publish 1000 joint states a wake-up' in str(error.value)
    assert 'use at least 2 Hz' in str(error.value)
    with pytest.raises(InvalidParameter, match=r'wake_rate: must lie in \[1, 1000\] Hz'):
        in_process.node(SimRig, wake_rate=5000.0)


def test_on_can_the_encoder_keeps_its_cycle_whatever_the_wake_rate(in_process):
    import uuid
    channel = f'sim-{uuid.uuid4().hex[:8]}'
    sim = in_process.node(SimRig, encoder_output='can', can__interface='virtual',
                          can__channel=channel, rate=500.0, wake_rate=100.0)
    assert _running_timer_periods(sim) == [2_000_000]


# --- hold and release, and sim_rig as a CAN encoder ---------------------------------

def _release(in_process, probe):
    from std_srvs.srv import Trigger
    client = probe.create_client(Trigger, '/sim_rig/release')
    assert in_process.spin_until(client.service_is_ready)
    future = client.call_async(Trigger.Request())
    assert in_process.spin_until(future.done)
    return future.result()


def test_a_held_link_stays_put_under_load_until_released(in_process, paper_config):
    config = paper_config('paper_sim_stable')
    sim, states, setpoints = _sim(in_process, hold_until_release=True, rate=200.0,
                                  theta0=config.theta0)
    forces = internal_force(config.geometry, config.theta_d, config.control.muscle1_tension)
    setpoints.publish(topics.setpoint_message(forces))
    # Loaded (the weights hang), but held: the angle does not move.
    assert in_process.spin_until(lambda: _joint(states.last).effort != 0.0)
    count = len(states)
    assert in_process.spin_until(lambda: len(states) > count + 40)
    assert {_joint(m).theta for m in states.messages} == {config.theta0}
    answer = _release(in_process, in_process.nodes[-1])
    assert answer.success, answer.message
    assert in_process.spin_until(lambda: abs(_joint(states.last).theta - config.theta0) > 0.01)
    again = _release(in_process, in_process.nodes[-1])
    assert not again.success and 'not held' in again.message


def test_as_a_can_encoder_it_publishes_no_joint_states_and_sends_tpdo1(in_process):
    import uuid
    import can
    from musculo_ros.can import cia406
    channel = f'sim-{uuid.uuid4().hex[:8]}'
    master = can.Bus(interface='virtual', channel=channel)
    try:
        in_process.node(SimRig, encoder_output='can', can__interface='virtual',
                        can__channel=channel, encoder__counts_per_revolution=4096,
                        theta0=math.pi / 4, rate=200.0)
        probe = in_process.probe()
        states = Inbox(probe, topics.JOINT_STATES)
        master.send(can.Message(arbitration_id=0, is_extended_id=False,
                                data=bytes([cia406.NmtCommand.START, 1])))
        received = []

        def tpdo_arrives():
            message = master.recv(0.0)
            if message is not None and message.arbitration_id == cia406.tpdo1_cob_id(1):
                received.append(cia406.decode_position(message.data, False))
            return len(received) >= 5
        assert in_process.spin_until(tpdo_arrives)
        assert set(received) == {512}  # pi/4 of 4096 counts, at rest
        assert len(states) == 0
    finally:
        master.shutdown()
