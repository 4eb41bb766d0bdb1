"""The simulated CiA 406 encoder: counts, NMT, SDO, TPDO1 (on python-can's virtual bus)."""

import math
import time
import uuid

import can
import canopen
from conftest import DEADLINE, wait_until
from hypothesis import given, strategies as st
from musculo_ros.can import cia406
from musculo_ros.can.sim_encoder import counts_of, SimulatedEncoder
from musculo_ros.core.encoder import EncoderScaling, Unwrapper
import pytest


@given(st.floats(-3.0, 3.0), st.sampled_from([1, -1]), st.floats(-1.0, 1.0),
       st.sampled_from([4096, 16384]))
def test_counts_are_the_inverse_of_the_scaling_to_one_count(theta, direction, offset, cpr):
    scaling = EncoderScaling(cpr, direction, offset)
    counts = counts_of(theta, scaling, signed=True)
    assert abs(scaling.angle(counts) - theta) <= 2.0 * math.pi / cpr + 1e-12


def test_counts_wrap_at_the_range_and_unwrap_back():
    scaling = EncoderScaling(16384, 1, 0.0, range_counts=65536)
    unwrap = Unwrapper(65536)
    angles = [k * 0.1 for k in range(400)]  # 40 rad: past the wrap, 4 turns = 25.1 rad
    readings = [scaling.angle(unwrap(counts_of(a, scaling, signed=False))) for a in angles]
    assert all(0 <= counts_of(a, scaling, signed=False) < 65536 for a in angles)
    assert readings == pytest.approx(angles, abs=2 * math.pi / 16384)


@pytest.fixture
def rig_bus():
    name = f'sim-{uuid.uuid4().hex[:8]}'
    master = can.Bus(interface='virtual', channel=name)
    encoder = SimulatedEncoder(can.Bus(interface='virtual', channel=name), 2,
                               EncoderScaling(4096), heartbeat_ms=10)
    yield master, encoder
    encoder.stop()
    master.shutdown()


def _frames_until(bus, can_id, last, timeout=DEADLINE):
    """
    Return the frames of ``can_id`` received up to the first for which ``last(frame)`` holds.

    None when none comes within ``timeout`` s.
    """
    found = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        message = bus.recv(max(0.0, deadline - time.monotonic()))
        if message is not None and message.arbitration_id == can_id:
            found.append(message)
            if last(message):
                return found
    return None


def _all_sent_before(bus, moment):
    """
    Return every frame received before the first heartbeat of node 2 sent after ``moment``.

    The virtual bus stamps each frame as it is sent and delivers in order:
    what comes before a heartbeat sent after ``moment`` holds everything
    that was sent until then.
    """
    found = []
    deadline = time.monotonic() + DEADLINE
    while time.monotonic() < deadline:
        message = bus.recv(max(0.0, deadline - time.monotonic()))
        if message is None:
            continue
        if message.arbitration_id == 0x702 and message.timestamp > moment:
            return found
        found.append(message)
    raise AssertionError(f'no heartbeat within {DEADLINE} s')


def test_it_boots_up_sends_heartbeats_and_tpdo1_only_when_operational(rig_bus):
    master, encoder = rig_bus
    encoder.start()
    heartbeats = _frames_until(master, 0x702, lambda m: m.data == bytearray([0x7F]))
    assert heartbeats[0].data == bytearray([0x00])  # boot-up, then pre-operational
    assert not encoder.publish(0.0, 0.5)
    master.send(can.Message(arbitration_id=0, is_extended_id=False, data=bytes([0x01, 0x02])))
    assert wait_until(lambda: str(encoder.state) == 'operational')
    assert encoder.publish(1.0, math.pi / 2)
    sent = _all_sent_before(master, time.time())
    tpdo = [m for m in sent if m.arbitration_id == 0x182]
    assert len(tpdo) == 1 and cia406.decode_position(tpdo[0].data, False) == 1024


def test_the_cyclic_timer_written_by_sdo_paces_tpdo1(rig_bus):
    master, encoder = rig_bus
    encoder.start()
    network = canopen.Network(master)
    node = canopen.RemoteNode(2, canopen.ObjectDictionary())
    network.add_node(node)
    network.connect()
    try:
        node.sdo.download(0x6200, 0, (10).to_bytes(2, 'little'))
        assert int.from_bytes(node.sdo.upload(0x1000, 0), 'little') == 0x00020196
        node.nmt.send_command(0x01)
        assert wait_until(lambda: str(encoder.state) == 'operational')
        sent = [encoder.publish(k * 0.001, 0.1) for k in range(100)]
        assert sum(sent) == 10  # every 10 ms of the caller's time
    finally:
        network.disconnect()


def test_an_nmt_reset_reboots_it(rig_bus):
    master, encoder = rig_bus
    encoder.start()
    master.send(can.Message(arbitration_id=0, is_extended_id=False, data=bytes([0x01, 0x00])))
    assert wait_until(lambda: str(encoder.state) == 'operational')
    # Past the first boot-up frame: read up to an operational heartbeat.
    assert _frames_until(master, 0x702, lambda m: m.data == bytearray([0x05]))
    master.send(can.Message(arbitration_id=0, is_extended_id=False, data=bytes([0x81, 0x02])))
    assert wait_until(lambda: str(encoder.state) == 'pre-operational')
    assert _frames_until(master, 0x702, lambda m: m.data == bytearray([0x00]))  # boot-up


@pytest.mark.parametrize('rate, expected', [(500, 1000), (1000, 1000), (200, 800)])
def test_the_cyclic_timer_on_a_sample_grid_sends_every_due_frame(rig_bus, rate, expected):
    # Samples on the k / rate grid with a 2 ms timer: rounding must skip none.
    master, encoder = rig_bus
    encoder.start()
    encoder._node.sdo[0x6200].raw = 2
    master.send(can.Message(arbitration_id=0, is_extended_id=False, data=bytes([0x01, 0x02])))
    assert wait_until(lambda: str(encoder.state) == 'operational')
    duration = 2.0 if rate >= 500 else 4.0
    sent = sum(encoder.publish(k / rate, 0.0) for k in range(int(duration * rate)))
    assert sent == expected
