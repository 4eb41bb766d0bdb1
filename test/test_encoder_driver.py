"""
encoder_driver in process, on python-can's virtual bus.

The frames come from a raw virtual bus (to control every count) or from
the simulated CiA 406 encoder that sim_rig uses (to exercise NMT, SDO and
heartbeats through the canopen library). Every wait has a deadline.
"""

import logging
import math
import pathlib
import subprocess
import threading
import time
import uuid

import can
from conftest import DEADLINE, Inbox, wait_until
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from musculo_ros.can import cia406
from musculo_ros.can.bus import bus_options, open_bus
from musculo_ros.can.protocols import SDO_TIMEOUT
from musculo_ros.can.sim_encoder import SimulatedEncoder
from musculo_ros.core.config import check_value, load_parameter_file
from musculo_ros.core.encoder import EncoderScaling
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import ENCODER_DRIVER_PARAMETERS
from musculo_ros.nodes import topics
from musculo_ros.nodes.encoder_driver import EncoderDriver
from musculo_ros.tools.closed_loop import NodeProcess, ros_arguments
import pytest
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

DBC_FILE = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'joint_encoder.dbc'
TPDO1 = cia406.tpdo1_cob_id(1)
ENCODER_THERE = {'encoder__sdo_timeout': SDO_TIMEOUT}
NMT_START_NODE_1 = bytes([0x01, 0x01])


def channel():
    return f'test-{uuid.uuid4().hex[:8]}'


def driver(in_process, bus_channel, bus_factory=open_bus, **parameters):
    # No device answers SDO on a raw bus: a short SDO timeout keeps configure
    # quick there. The tests with an encoder give it the default (ENCODER_THERE).
    values = {'can.interface': 'virtual', 'can.channel': bus_channel,
              'encoder.nmt_start': False, 'encoder.cyclic_period_ms': 0,
              'encoder.sdo_timeout': 0.05}
    values.update({name.replace('__', '.'): value for name, value in parameters.items()})
    overrides = [Parameter(name, value=value) for name, value in values.items()]
    return in_process.add(EncoderDriver(bus_factory=bus_factory, context=in_process.context,
                                        parameter_overrides=overrides))


def send_counts(bus, counts, signed=False, can_id=TPDO1):
    for value in counts:
        bus.send(can.Message(arbitration_id=can_id, is_extended_id=False,
                             data=cia406.encode_position(value, signed)))


def send_each(in_process, bus, inbox, counts, signed=False):
    """
    Send frames one at a time, each once the joint state of the one before is out.

    The driver publishes only the newest of frames that queue up faster
    than it can publish; one at a time, each frame gets its joint state.
    """
    for value in counts:
        expected = len(inbox) + 1
        send_counts(bus, [value], signed)
        assert in_process.spin_until(lambda: len(inbox) >= expected)


def positions(inbox):
    return [message.position[0] for message in inbox.messages]


@pytest.fixture
def bus_channel():
    name = channel()
    bus = can.Bus(interface='virtual', channel=name)
    yield name, bus
    bus.shutdown()


# --- decoding ------------------------------------------------------------------

@pytest.mark.parametrize('direction, offset, signed, counts', [
    (1, 0.0, False, [0, 4096, 8192, 16383]),
    (-1, 0.0, False, [0, 4096, 8192]),
    (1, -5.0 * math.pi / 18.0, True, [-4096, -1, 0, 2048]),
    (-1, 0.25, True, [100, -100, 4096]),
])
def test_known_counts_give_the_expected_angle(in_process, bus_channel, direction, offset,
                                              signed, counts):
    name, bus = bus_channel
    node = driver(in_process, name, encoder__direction=direction, encoder__zero_offset=offset,
                  encoder__signed=signed, encoder__counts_per_revolution=16384)
    inbox = Inbox(in_process.probe(), topics.JOINT_STATES)
    assert in_process.spin_until(lambda: node.status_values()['active'] == 'true')
    send_each(in_process, bus, inbox, counts, signed)
    assert len(inbox) == len(counts)
    expected = [direction * 2.0 * math.pi * c / 16384 + offset for c in counts]
    assert positions(inbox) == pytest.approx(expected, abs=1e-12)
    assert all(len(m.effort) == 0 for m in inbox.messages)  # the driver cannot know it
    assert all(list(m.name) == ['joint1'] for m in inbox.messages)


def test_a_negative_position_sent_as_u32_reads_negative(in_process, bus_channel):
    name, bus = bus_channel
    node = driver(in_process, name)
    inbox = Inbox(in_process.probe(), topics.JOINT_STATES)
    assert in_process.spin_until(lambda: node.status_values()['active'] == 'true')
    send_each(in_process, bus, inbox, [2 ** 32 - 4096, 2 ** 32 - 1, 0, 4096])  # through zero
    assert positions(inbox) == pytest.approx([-math.pi / 2, -2 * math.pi / 16384, 0.0,
                                              math.pi / 2])


def test_the_angle_is_unwrapped_across_the_counter_wrap(in_process, bus_channel):
    name, bus = bus_channel
    node = driver(in_process, name, encoder__range_counts=65536,
                  encoder__counts_per_revolution=16384)
    inbox = Inbox(in_process.probe(), topics.JOINT_STATES)
    assert in_process.spin_until(lambda: node.status_values()['active'] == 'true')
    send_each(in_process, bus, inbox, [65000, 65535, 200, 1000])
    unwrapped = [65000, 65535, 65536 + 200, 65536 + 1000]
    assert positions(inbox) == pytest.approx([2 * math.pi * c / 16384 for c in unwrapped])


def test_the_velocity_of_a_constant_speed_sequence(in_process, bus_channel):
    name, _ = bus_channel
    # Frames with receive timestamps of our choosing: a bus that keeps them.
    sender = can.Bus(interface='virtual', channel=name, preserve_timestamps=True)
    node = driver(in_process, name, encoder__velocity_cutoff=30.0)
    inbox = Inbox(in_process.probe(), topics.JOINT_STATES)
    assert in_process.spin_until(lambda: node.status_values()['active'] == 'true')
    t0, period, speed = time.time() - 10.0, 0.002, 2.0  # 2 rad/s, counts of 16384/rev
    for k in range(400):
        counts = round(speed * k * period * 16384 / (2 * math.pi))
        sender.send(can.Message(arbitration_id=TPDO1, is_extended_id=False,
                                timestamp=t0 + k * period,
                                data=cia406.encode_position(counts, False)))
    # Sent in one burst: every frame is decoded, the newest of a backlog published.
    assert in_process.spin_until(lambda: node.status_values()['frames_decoded'] == '400'
                                 and inbox.last is not None
                                 and topics.seconds(inbox.last.header.stamp)
                                 > t0 + 399 * period - 1e-6)
    sender.shutdown()
    last = inbox.messages[-1]
    assert topics.seconds(last.header.stamp) == pytest.approx(t0 + 399 * period, abs=1e-6)
    # Quantised to counts (0.38 mrad a count, 0.19 rad/s over one period), the
    # filtered difference scatters about the speed by a few per cent.
    assert last.velocity[0] == pytest.approx(speed, rel=0.05)
    assert in_process.spin_until(
        lambda: int(node.status_values()['joint_states_published']) == len(inbox))


def test_the_dbc_path_decodes_a_frame_of_the_sample_file(in_process, bus_channel):
    import cantools
    name, bus = bus_channel
    message = cantools.database.load_file(str(DBC_FILE)).get_message_by_name('JointEncoder')
    node = driver(in_process, name, encoder__protocol='dbc', encoder__dbc_file=str(DBC_FILE),
                  encoder__counts_per_revolution=4000)
    inbox = Inbox(in_process.probe(), topics.JOINT_STATES)
    assert in_process.spin_until(lambda: node.status_values()['active'] == 'true')
    for counts in (-1000, 0, 3000):
        expected = len(inbox) + 1
        bus.send(can.Message(arbitration_id=message.frame_id, is_extended_id=False,
                             data=message.encode({'position_counts': counts, 'sequence': 1,
                                                  'status': 0, 'temperature': 30})))
        assert in_process.spin_until(lambda: len(inbox) == expected)
    bus.send(can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=bytes(3)))
    assert in_process.spin_until(lambda: node.status_values()['malformed_frames'] == '1')
    assert positions(inbox) == pytest.approx([2 * math.pi * c / 4000 for c in (-1000, 0, 3000)])


@pytest.mark.parametrize('parameters, name', [
    ({'encoder__protocol': 'dbc'}, 'encoder.dbc_file'),
    ({'encoder__protocol': 'dbc', 'encoder__dbc_file': str(DBC_FILE),
      'encoder__dbc_message': 'Nope'}, 'encoder.dbc_message'),
    ({'encoder__protocol': 'dbc', 'encoder__dbc_file': str(DBC_FILE),
      'encoder__dbc_signal': 'angle'}, 'encoder.dbc_signal'),
    ({'encoder__protocol': 'canopen'}, 'encoder.protocol'),
    ({'encoder__direction': 0}, 'encoder.direction'),
    ({'can__options': 'port'}, 'can.options'),
    ({'can__interface': 'nonexistent_iface'}, 'can.interface'),
    ({'can__interface': 'udp_multicast', 'can__options': 'port=99999999'}, 'can.options'),
    ({'can__interface': 'socketcand', 'can__options': 'host=127.0.0.1'}, 'can.options'),
])
def test_bad_parameters_name_the_parameter(in_process, bus_channel, parameters, name):
    with pytest.raises(InvalidParameter) as error:
        driver(in_process, bus_channel[0], **parameters)
    assert error.value.parameter == name


@pytest.mark.parametrize('name', ['encoder_cia406.yaml', 'encoder_dbc.yaml'])
def test_the_shipped_encoder_files_are_accepted(name):
    values = load_parameter_file(DBC_FILE.parent / name)
    specs = {spec.name: spec for spec in ENCODER_DRIVER_PARAMETERS}
    for key, value in values.items():
        check_value(specs[key], value)
    assert set(values) <= set(specs)


def test_bus_options_are_typed():
    assert bus_options('port=43113, hop_limit=0,fd=false,x=1.5,group=239.1.2.3') == {
        'port': 43113, 'hop_limit': 0, 'fd': False, 'x': 1.5, 'group': '239.1.2.3'}
    assert bus_options('') == {}


# --- the CANopen start sequence, with the simulated encoder ------------------------

@pytest.fixture
def encoder(bus_channel):
    name, _ = bus_channel
    simulated = SimulatedEncoder(can.Bus(interface='virtual', channel=name), 1,
                                 EncoderScaling(16384), heartbeat_ms=20)
    simulated.start()
    yield simulated
    simulated.stop()


def test_nmt_start_and_the_cyclic_timer_are_sent_and_frames_flow(
        in_process, bus_channel, encoder, capfd):
    node = driver(in_process, bus_channel[0], encoder__nmt_start=True,
                  encoder__cyclic_period_ms=5, **ENCODER_THERE)
    inbox = Inbox(in_process.probe(), topics.JOINT_STATES)
    assert wait_until(lambda: str(encoder.state) == 'operational')
    assert encoder.cyclic_period == 0.005
    t = [0.0]

    def step():
        t[0] += 0.005
        encoder.publish(t[0], 0.3)
        return len(inbox) >= 5
    assert in_process.spin_until(step)
    assert positions(inbox)[-1] == pytest.approx(0.3, abs=2 * math.pi / 16384)
    assert wait_until(lambda: node.status_values()['encoder_state'] == 'operational')
    assert 'device type 0x00020196' in capfd.readouterr().err


def test_a_reboot_of_the_encoder_sends_the_start_sequence_again(
        in_process, bus_channel, encoder):
    node = driver(in_process, bus_channel[0], encoder__nmt_start=True,
                  encoder__cyclic_period_ms=2, **ENCODER_THERE)
    assert wait_until(lambda: str(encoder.state) == 'operational')
    encoder.reboot()
    assert in_process.spin_until(lambda: node.status_values()['reboots'] == '1')
    assert in_process.spin_until(lambda: str(encoder.state) == 'operational')


def test_an_sdo_abort_is_reported_by_name(in_process, bus_channel, capfd):
    import canopen
    # A CANopen node without the cyclic timer object: the write is aborted.
    network = canopen.Network(can.Bus(interface='virtual', channel=bus_channel[0]))
    network.add_node(canopen.LocalNode(1, canopen.ObjectDictionary()))
    network.connect()
    try:
        node = driver(in_process, bus_channel[0], encoder__cyclic_period_ms=5, **ENCODER_THERE)
        assert node.status_values()['state'] in ('waiting for frames', 'ok')
        err = capfd.readouterr().err
        assert 'cyclic timer 0x6200' in err and 'Object does not exist' in err
    finally:
        network.disconnect()


# --- faults ----------------------------------------------------------------------

def test_frames_stop_error_within_the_timeout_and_no_joint_states_then_ok(
        in_process, bus_channel):
    name, bus = bus_channel
    node = driver(in_process, name, encoder__timeout=0.2, diagnostic_rate=10.0)
    inbox = Inbox(in_process.probe(), topics.JOINT_STATES)
    statuses = []
    topics.subscription(in_process.nodes[-1], topics.DIAGNOSTICS, lambda m: statuses.extend(
        topics.parse_statuses(m, name=topics.ENCODER_STATUS_NAME)))
    assert in_process.spin_until(lambda: node.status_values()['active'] == 'true')
    send_counts(bus, range(20))
    assert in_process.spin_until(lambda: node.status_values()['frames_decoded'] == '20')
    assert in_process.spin_until(lambda: statuses and statuses[-1][0] == 2)  # ERROR
    level, message, values = statuses[-1]
    assert values['state'] == 'timeout' and 'no position frame' in message
    assert float(values['last_frame_age']) > 0.2
    count, seen = len(inbox), len(statuses)
    # Through five more periodic statuses, every one of them ERROR, no joint state goes out.
    assert in_process.spin_until(lambda: len(statuses) >= seen + 5)
    assert all(level == 2 for level, _, _ in statuses[seen:])
    assert len(inbox) == count  # a stale angle is never republished
    resumed = iter(range(20, 10 ** 6))

    def frames_resume():
        send_counts(bus, [next(resumed)])  # one each spin: faster than the timeout
        return statuses[-1][0] == 0 and len(inbox) > count + 5
    assert in_process.spin_until(frames_resume)
    assert statuses[-1][2]['state'] == 'ok'


def test_malformed_error_and_unexpected_frames_are_counted_and_decoding_goes_on(
        in_process, bus_channel):
    name, bus = bus_channel
    node = driver(in_process, name)
    inbox = Inbox(in_process.probe(), topics.JOINT_STATES)
    assert in_process.spin_until(lambda: node.status_values()['active'] == 'true')
    for k in range(50):
        bus.send(can.Message(arbitration_id=TPDO1, is_extended_id=False, data=bytes(k % 4)))
        bus.send(can.Message(is_error_frame=True, arbitration_id=0, data=bytes(0)))
        bus.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8)))
        bus.send(can.Message(arbitration_id=TPDO1, is_extended_id=True, data=bytes(4)))
        bus.send(can.Message(arbitration_id=TPDO1, is_extended_id=False,
                             data=cia406.encode_position(k, False)))
    assert in_process.spin_until(lambda: node.status_values()['frames_decoded'] == '50'
                                 and len(inbox) > 0
                                 and abs(positions(inbox)[-1] - 2 * math.pi * 49 / 16384) < 1e-12)
    values = node.status_values()
    assert values['malformed_frames'] == '50'
    assert values['bus_errors'] == '50'
    assert values['unexpected_frames'] == '100'
    assert values['frames_decoded'] == '50'


class FlakyBus:
    """A virtual bus that can be unplugged: receiving and opening then fail."""

    unplugged = threading.Event()
    refused = 0  # openings refused while unplugged

    def __init__(self, channel_name, can_ids):
        if self.unplugged.is_set():
            FlakyBus.refused += 1
            raise can.CanInitializationError('no such device')
        self._bus = can.Bus(interface='virtual', channel=channel_name,
                            can_filters=[{'can_id': i, 'can_mask': 0x7FF} for i in can_ids])
        self.channel_info = self._bus.channel_info

    def recv(self, timeout=None):
        if self.unplugged.is_set():
            raise can.CanOperationError('adapter unplugged')
        return self._bus.recv(timeout)

    def send(self, message, timeout=None):
        self._bus.send(message, timeout)

    def shutdown(self):
        self._bus.shutdown()


def test_the_bus_goes_away_and_comes_back_and_the_driver_reconnects(in_process, bus_channel):
    name, bus = bus_channel
    FlakyBus.unplugged.clear()
    node = driver(in_process, name, bus_factory=lambda interface, channel_name, bitrate,
                  options, can_ids: FlakyBus(channel_name, can_ids))
    inbox = Inbox(in_process.probe(), topics.JOINT_STATES)
    assert in_process.spin_until(lambda: node.status_values()['active'] == 'true')
    send_each(in_process, bus, inbox, [1, 2, 3])
    FlakyBus.refused = 0
    FlakyBus.unplugged.set()
    assert in_process.spin_until(lambda: node.status_values()['state'] == 'bus down')
    assert node.status_values()['bus_errors'] == '1'
    assert in_process.spin_until(lambda: FlakyBus.refused >= 3)  # failed reopen attempts
    assert node.status_values()['state'] == 'bus down'
    FlakyBus.unplugged.clear()
    assert in_process.spin_until(lambda: node.status_values()['reconnects'] == '1')
    send_each(in_process, bus, inbox, [4, 5])
    assert positions(inbox)[-1] == pytest.approx(2 * math.pi * 5 / 16384)
    assert node.status_values()['state'] == 'ok'


# --- lifecycle and the zero service ------------------------------------------------

def _call(in_process, client, request):
    assert in_process.spin_until(client.service_is_ready)
    future = client.call_async(request)
    assert in_process.spin_until(future.done)
    return future.result()


def _lifecycle(in_process, probe):
    """Return ``state()`` and ``transition(id)``, through the driver's lifecycle services."""
    get_state = probe.create_client(GetState, '/encoder_driver/get_state')
    change = probe.create_client(ChangeState, '/encoder_driver/change_state')

    def state():
        return _call(in_process, get_state, GetState.Request()).current_state.id

    def transition(transition_id):
        return _call(in_process, change, ChangeState.Request(
            transition=Transition(id=transition_id))).success
    return state, transition


def test_lifecycle_transitions_through_the_services(in_process, bus_channel):
    name, bus = bus_channel
    node = driver(in_process, name, autostart=False)
    probe = in_process.probe()
    inbox = Inbox(probe, topics.JOINT_STATES)
    state, transition = _lifecycle(in_process, probe)
    assert state() == State.PRIMARY_STATE_UNCONFIGURED
    assert node.status_values()['state'] == 'bus down'
    assert transition(Transition.TRANSITION_CONFIGURE)
    assert state() == State.PRIMARY_STATE_INACTIVE
    send_counts(bus, [10])
    assert in_process.spin_until(lambda: node.status_values()['frames_decoded'] == '1')
    assert len(inbox) == 0  # inactive: decoded, not published
    assert transition(Transition.TRANSITION_ACTIVATE)
    assert state() == State.PRIMARY_STATE_ACTIVE
    send_counts(bus, [11])
    assert in_process.spin_until(lambda: len(inbox) == 1)
    assert transition(Transition.TRANSITION_DEACTIVATE)
    send_counts(bus, [12])
    assert in_process.spin_until(lambda: node.status_values()['frames_decoded'] == '3')
    assert len(inbox) == 1
    assert transition(Transition.TRANSITION_CLEANUP)
    assert state() == State.PRIMARY_STATE_UNCONFIGURED
    assert node.status_values()['state'] == 'bus down'


def test_zero_makes_the_current_position_read_the_reference(in_process, bus_channel):
    name, bus = bus_channel
    node = driver(in_process, name, encoder__zero_reference=-5.0 * math.pi / 18.0)
    probe = in_process.probe()
    inbox = Inbox(probe, topics.JOINT_STATES)
    zero = probe.create_client(Trigger, '/encoder_driver/zero')
    refused = _call(in_process, zero, Trigger.Request())
    assert not refused.success and 'no position' in refused.message
    send_each(in_process, bus, inbox, [3000])
    answer = _call(in_process, zero, Trigger.Request())
    assert answer.success, answer.message
    offset = node.get_parameter('encoder.zero_offset').value
    assert offset == pytest.approx(-5.0 * math.pi / 18.0 - 2 * math.pi * 3000 / 16384)
    send_each(in_process, bus, inbox, [3000, 3000 + 4096])
    assert positions(inbox)[1:] == pytest.approx([-5.0 * math.pi / 18.0,
                                                  -5.0 * math.pi / 18.0 + math.pi / 2.0])


def test_an_encoder_silent_at_start_up_is_started_once_heard(in_process, bus_channel):
    name, _ = bus_channel
    node = driver(in_process, name, encoder__nmt_start=True, encoder__cyclic_period_ms=2)
    simulated = SimulatedEncoder(can.Bus(interface='virtual', channel=name), 1,
                                 EncoderScaling(16384), heartbeat_ms=20)
    simulated.start()  # powered on after the driver: boot-up, then heartbeats
    try:
        assert in_process.spin_until(lambda: str(simulated.state) == 'operational')
        assert simulated.cyclic_period == 0.002
        assert node.status_values()['encoder_state'] in ('pre-operational', 'operational')
    finally:
        simulated.stop()


def test_a_destroyed_driver_leaves_no_garbage_that_crashes_a_collection(bus_channel):
    # A forked child (flake8's workers, multiprocessing) collects the garbage
    # it inherits: rclpy's lifecycle state machine, left to the collector,
    # crashed it with a segfault.
    import gc
    import os
    from conftest import InProcess
    harness = InProcess()
    gc.disable()
    try:
        driver(harness, bus_channel[0])
        harness.close()
        pid = os.fork()
        if pid == 0:
            gc.collect()
            os._exit(0)
        _, status = os.waitpid(pid, 0)
    finally:
        gc.enable()
    assert os.waitstatus_to_exitcode(status) == 0


def test_a_refused_cyclic_timer_still_gets_the_encoder_started(in_process, bus_channel, capfd):
    import canopen
    # A CANopen node without 0x6200 (some encoders use 0x1800:05): the write is
    # aborted, the NMT start still goes out.
    network = canopen.Network(can.Bus(interface='virtual', channel=bus_channel[0]))
    local = canopen.LocalNode(1, canopen.ObjectDictionary())
    network.add_node(local)
    network.connect()
    try:
        driver(in_process, bus_channel[0], encoder__nmt_start=True, encoder__cyclic_period_ms=5,
               encoder__heartbeat_ms=0, **ENCODER_THERE)
        assert wait_until(lambda: local.nmt.state == 'OPERATIONAL')
        assert 'NMT start sent to node 1' in capfd.readouterr().err
    finally:
        network.disconnect()


class MuteBus(FlakyBus):
    """A bus that receives but cannot send: an interface that is down."""

    def send(self, message, timeout=None):
        raise can.CanOperationError('Network is down')


def test_a_bus_that_cannot_send_is_reopened_not_a_crash(in_process, bus_channel):
    name, bus = bus_channel
    FlakyBus.unplugged.clear()
    node = driver(in_process, name, encoder__nmt_start=True,
                  bus_factory=lambda interface, channel_name, bitrate, options, can_ids:
                  MuteBus(channel_name, can_ids))
    # The start sequence could not send: the driver takes the bus for failing.
    assert in_process.spin_until(lambda: int(node.status_values()['reconnects']) >= 1)
    assert node.status_values()['bus_errors'] != '0'


def test_a_lost_nmt_start_is_sent_again(in_process, bus_channel):
    import canopen
    name, _ = bus_channel
    from musculo_ros.can.sim_encoder import object_dictionary
    network = canopen.Network(can.Bus(interface='virtual', channel=name))
    local = canopen.LocalNode(1, object_dictionary(heartbeat_ms=50, cyclic_period_ms=0))
    network.add_node(local)
    network.connect()
    starts = []
    network.subscribe(0, lambda can_id, data, timestamp: starts.append(bytes(data)))
    try:
        network.unsubscribe(0, local.nmt.on_command)  # it loses every NMT command ...
        local.nmt.send_command(0x80)  # ... and stays pre-operational, beating
        driver(in_process, name, encoder__nmt_start=True, encoder__heartbeat_ms=0,
               **ENCODER_THERE)
        assert in_process.spin_until(lambda: starts.count(bytes([0x01, 0x01])) >= 2)
    finally:
        local.nmt.stop_heartbeat()
        network.disconnect()


def test_configure_fails_on_a_bus_that_cannot_be_opened_and_says_why(
        in_process, bus_channel, capfd):
    def absent(interface, channel_name, bitrate, options, can_ids):
        raise can.CanInitializationError('no such device')
    node = driver(in_process, bus_channel[0], autostart=False, bus_factory=absent)
    state, transition = _lifecycle(in_process, in_process.probe())
    assert not transition(Transition.TRANSITION_CONFIGURE)
    assert state() == State.PRIMARY_STATE_UNCONFIGURED
    assert node.status_values()['state'] == 'bus down'
    assert (f'cannot open virtual {bus_channel[0]} at 1000000 bit/s: no such device'
            in capfd.readouterr().err)


def test_under_autostart_a_failed_configure_is_tried_again_until_the_bus_opens(
        in_process, bus_channel, capfd):
    name, bus = bus_channel
    attempts = []

    def late(interface, channel_name, bitrate, options, can_ids):
        attempts.append(channel_name)
        if len(attempts) < 4:
            raise can.CanInitializationError('no such device')
        return open_bus(interface, channel_name, bitrate, options, can_ids)
    node = driver(in_process, name, bus_factory=late)
    inbox = Inbox(in_process.probe(), topics.JOINT_STATES)
    assert in_process.spin_until(lambda: node.status_values()['active'] == 'true')
    assert len(attempts) == 4  # three failures, each retried after its back-off
    err = capfd.readouterr().err
    assert 'no such device' in err and 'configure failed: trying again in 0.1 s' in err
    send_each(in_process, bus, inbox, [7])
    assert positions(inbox) == pytest.approx([2 * math.pi * 7 / 16384])


def test_emcy_frames_are_counted_and_logged_with_their_error_code(
        in_process, bus_channel, capfd):
    name, bus = bus_channel
    node = driver(in_process, name)
    assert in_process.spin_until(lambda: node.status_values()['active'] == 'true')
    emcy = cia406.emcy_cob_id(1)
    for data in (bytes([0x10, 0x73, 0x01, 1, 2, 3, 4, 5]),  # 0x7310, register 0x01
                 bytes([0x00, 0x42, 0x09, 0, 0, 0, 0, 0]),
                 bytes(3)):  # no EMCY frame: malformed
        bus.send(can.Message(arbitration_id=emcy, is_extended_id=False, data=data))
    assert in_process.spin_until(lambda: node.status_values()['emergencies'] == '2'
                                 and node.status_values()['malformed_frames'] == '1')
    err = capfd.readouterr().err
    assert ('the encoder reports an emergency: error code 0x7310, register 0x01, vendor data '
            '0102030405') in err


def _nmt_starts(listener, starts):
    """Take what ``listener`` received; return how many NMT starts of node 1 it holds so far."""
    while (message := listener.recv(0.0)) is not None:
        if message.arbitration_id == cia406.NMT_COB_ID and bytes(message.data) == NMT_START_NODE_1:
            starts.append(message)
    return len(starts)


def test_after_a_reconnect_the_start_sequence_runs_again(in_process, bus_channel, encoder):
    name, listener = bus_channel
    FlakyBus.unplugged.clear()
    node = driver(in_process, name, encoder__nmt_start=True, **ENCODER_THERE,
                  bus_factory=lambda interface, channel_name, bitrate, options, can_ids:
                  FlakyBus(channel_name, can_ids))
    starts = []
    assert in_process.spin_until(lambda: _nmt_starts(listener, starts) == 1
                                 and str(encoder.state) == 'operational')
    FlakyBus.unplugged.set()
    assert in_process.spin_until(lambda: node.status_values()['state'] == 'bus down')
    FlakyBus.unplugged.clear()
    assert in_process.spin_until(lambda: node.status_values()['reconnects'] == '1')
    assert in_process.spin_until(lambda: _nmt_starts(listener, starts) == 2)


def test_an_sdo_request_lost_once_is_sent_again(in_process, bus_channel, capfd):
    import canopen
    from musculo_ros.can.sim_encoder import object_dictionary
    name, _ = bus_channel
    network = canopen.Network(can.Bus(interface='virtual', channel=name))
    local = canopen.LocalNode(1, object_dictionary(heartbeat_ms=0, cyclic_period_ms=0))
    network.add_node(local)
    network.connect()
    requests = []

    def lossy(can_id, data, timestamp):  # the first request is lost on the way
        requests.append(bytes(data))
        if len(requests) > 1:
            local.sdo.on_request(can_id, data, timestamp)
    network.unsubscribe(local.sdo.rx_cobid, local.sdo.on_request)
    network.subscribe(local.sdo.rx_cobid, lossy)
    try:
        driver(in_process, name, encoder__heartbeat_ms=0, **ENCODER_THERE)
        assert 'device type 0x00020196' in capfd.readouterr().err
        assert len(requests) == 2 and requests[0] == requests[1]  # the same read, once more
    finally:
        network.disconnect()


def test_an_integer_range_is_shown_in_integers(in_process, bus_channel):
    with pytest.raises(InvalidParameter) as error:
        driver(in_process, bus_channel[0], encoder__counts_per_revolution=0)
    assert 'must lie in [1, 2147483647] counts/rev, got 0' in str(error.value)


@pytest.mark.parametrize('arguments, message', [
    ({'can__interface': 'nonexistent_iface'},
     "can.interface: python-can has no interface 'nonexistent_iface'"),
    ({'can__interface': 'udp_multicast', 'can__channel': '239.74.200.8',
      'can__options': 'port=99999999'},
     'can.options: python-can refuses the options port=99999999: Port config must be inside '
     '0-65535 range!'),
])
@pytest.mark.node_processes
def test_bus_settings_that_can_never_work_end_the_process_with_one_line(
        tmp_path, arguments, message):
    node = NodeProcess('encoder_driver', ros_arguments(**arguments), log_dir=tmp_path)
    try:
        code = node.process.wait(DEADLINE)
    except subprocess.TimeoutExpired:
        node.stop()
        raise AssertionError(f'still running, retrying:\n{node.output()}') from None
    output = node.output()
    assert code == 2, output
    lines = output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'encoder_driver: error: {message}'), output


def test_settings_refused_once_the_bus_appears_end_the_node_with_status_2(
        in_process, bus_channel, capfd):
    attempts = []

    def appears_then_refuses(interface, channel_name, bitrate, options, can_ids):
        attempts.append(channel_name)
        if len(attempts) == 1:
            raise can.CanInitializationError('no such device')
        raise InvalidParameter('can.options', 'the slcan interface refuses the options '
                                              'bitrate=7: Invalid bitrate')
    node = driver(in_process, bus_channel[0], bus_factory=appears_then_refuses)
    assert in_process.spin_until(lambda: node.stop_requested)
    assert node.exit_status == 2 and len(attempts) == 2  # and no more attempts
    assert 'can.options: the slcan interface refuses' in capfd.readouterr().err


def test_an_encoder_that_does_not_answer_gets_the_drivers_line_not_canopens(
        in_process, bus_channel, capfd, caplog):
    # canopen logs through Python's logging (bare lines on stderr in a node; pytest
    # takes them here): its lines of the timed-out read must not reach a handler
    # that shows warnings.
    driver(in_process, bus_channel[0])  # nobody on the bus answers the SDO read
    assert 'no SDO answer from node 1 reading the device type 0x1000' in capfd.readouterr().err
    canopen = [r for r in caplog.records if r.name.startswith('canopen')]
    assert any('Transfer aborted by client with code 0x05040000' in r.getMessage()
               for r in canopen)  # it did abort the transfer ...
    assert all(r.levelno == logging.DEBUG for r in canopen)  # ... and says so at debug


def _reader_threads():
    return [t for t in threading.enumerate() if t.name == 'can-reader' and t.is_alive()]


def test_a_socketcand_server_that_goes_and_comes_back_is_reconnected(in_process):
    from test_bus import SocketcandServer
    server = SocketcandServer()
    options = f'host=127.0.0.1,port={server.port}'
    try:
        node = driver(in_process, 'can0', can__interface='socketcand', can__options=options)
        inbox = Inbox(in_process.probe(), topics.JOINT_STATES)
        assert in_process.spin_until(lambda: node.status_values()['active'] == 'true'
                                     and server.clients == 1)
        assert len(_reader_threads()) == 1
        for counts in (1, 2):
            expected = len(inbox) + 1
            server.frame(TPDO1, cia406.encode_position(counts, False))
            assert in_process.spin_until(lambda: len(inbox) == expected)
        first = server
        first.stop()  # the server is gone: the end of its stream is a vanished bus
        assert in_process.spin_until(lambda: node.status_values()['state'] == 'bus down')
        assert node.status_values()['bus_errors'] == '1'
        assert _reader_threads() == []  # closed, in back-off: no reader left to spin
        server = SocketcandServer(first.port)  # back, on the same port
        assert in_process.spin_until(lambda: node.status_values()['reconnects'] == '1'
                                     and server.clients == 1)
        assert len(_reader_threads()) == 1
        # The start sequence ran again on the new connection: the device type read.
        assert in_process.spin_until(lambda: (0x601, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]))
                                     in server.received)
        for counts in (3, 4):
            expected = len(inbox) + 1
            server.frame(TPDO1, cia406.encode_position(counts, False))
            assert in_process.spin_until(lambda: len(inbox) == expected)
        assert positions(inbox)[-1] == pytest.approx(2 * math.pi * 4 / 16384)
        assert node.status_values()['state'] == 'ok'
    finally:
        server.stop()


def test_a_configure_through_the_service_on_refused_settings_fails_naming_them(
        in_process, bus_channel, capfd):
    def refuses(interface, channel_name, bitrate, options, can_ids):
        raise InvalidParameter('can.options', 'the slcan interface refuses the options '
                                              'bitrate=7: Invalid bitrate')
    node = driver(in_process, bus_channel[0], autostart=False, bus_factory=refuses)
    state, transition = _lifecycle(in_process, in_process.probe())
    assert not transition(Transition.TRANSITION_CONFIGURE)
    assert state() == State.PRIMARY_STATE_UNCONFIGURED
    assert not node.stop_requested  # not at start-up: the transition fails, the node stays
    assert 'can.options: the slcan interface refuses' in capfd.readouterr().err
