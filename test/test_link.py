"""The encoder's link without ROS, on python-can's virtual bus: readings, counters, reopening."""

import math
import threading
import time
import uuid

import can
from conftest import wait_until
from musculo_ros.can import cia406
from musculo_ros.can.bus import open_bus
from musculo_ros.can.link import (BusArguments, ClockMapping, EncoderLink, PLAUSIBLE_STAMP,
                                  RECEIVE_BUFFER)
from musculo_ros.can.protocols import Cia406Protocol
from musculo_ros.core.encoder import EncoderScaling, LinkState
import pytest

TPDO1 = cia406.tpdo1_cob_id(1)
CPR = 16384


class RecordingLog:
    """A LinkLog that keeps each line as (level, message)."""

    def __init__(self):
        self.lines = []

    def info(self, message, **filters):
        self.lines.append(('info', message))

    def warning(self, message, **filters):
        self.lines.append(('warning', message))

    def error(self, message, **filters):
        self.lines.append(('error', message))

    def messages(self, level):
        return [message for kind, message in self.lines if kind == level]


class UnpluggableBus:
    """A virtual bus that can be unplugged: receiving and sending then fail."""

    def __init__(self, channel_name, mute=False):
        self._bus = can.Bus(interface='virtual', channel=channel_name)
        self.unplugged = threading.Event()
        self.mute = mute  # it receives and cannot send: an interface that is down
        self.shut_down = False

    def recv(self, timeout=None):
        if self.unplugged.is_set():
            raise can.CanOperationError('adapter unplugged')
        return self._bus.recv(timeout)

    def send(self, message, timeout=None):
        if self.mute or self.unplugged.is_set():
            raise can.CanOperationError('Network is down')
        self._bus.send(message, timeout)

    def shutdown(self):
        self.shut_down = True
        self._bus.shutdown()


class Opener:
    """A bus factory that fails the openings listed in ``refused`` (0 is the first)."""

    def __init__(self, refused=(), mute=False):
        self.refused = set(refused)
        self.mute = mute
        self.buses = []
        self.attempts = 0

    def __call__(self, interface, channel_name, bitrate, options, can_ids):
        attempt, self.attempts = self.attempts, self.attempts + 1
        if attempt in self.refused:
            raise can.CanInitializationError('no such device')
        self.buses.append(UnpluggableBus(channel_name, self.mute))
        return self.buses[-1]


@pytest.fixture
def bus():
    name = f'link-{uuid.uuid4().hex[:8]}'
    # A sender that keeps the receive stamps it is given: frames at chosen times.
    sender = can.Bus(interface='virtual', channel=name, preserve_timestamps=True)
    yield name, sender
    sender.shutdown()


def make_link(channel_name, bus_factory=open_bus, nmt_start=False, log=None):
    """Return ``(link, readings, log)``: a CiA 406 node 1 on the virtual bus ``channel_name``."""
    readings, log = [], log or RecordingLog()
    link = EncoderLink(Cia406Protocol(nmt_start=nmt_start, sdo_timeout=0.05),
                       BusArguments('virtual', channel_name), EncoderScaling(CPR),
                       velocity_cutoff=0.0, timeout=1.0, log=log, on_reading=readings.append,
                       frame_warning_period=1.0, bus_factory=bus_factory)
    return link, readings, log


def position(counts, t=None, can_id=TPDO1, **fields):
    return can.Message(arbitration_id=can_id, is_extended_id=False,
                       timestamp=time.time() if t is None else t,
                       data=cia406.encode_position(counts, False), **fields)


def test_position_frames_become_readings_at_their_receive_times(bus):
    name, sender = bus
    link, readings, _ = make_link(name)
    link.connect()
    try:
        t0 = time.time() - 10.0
        counts, times = [0, 100, 300], [t0, t0 + 0.01, t0 + 0.03]
        for k, (value, t) in enumerate(zip(counts, times)):
            sender.send(position(value, t))  # one at a time: each gives its own reading
            assert wait_until(lambda: len(readings) == k + 1)
    finally:
        link.disconnect()
    step = 2.0 * math.pi / CPR
    assert [r.t for r in readings] == times  # wall-clock stamps are kept as they are
    assert [r.theta for r in readings] == pytest.approx([step * c for c in counts])
    # Velocity cut-off 0: the plain difference quotients over the receive times.
    assert [r.omega for r in readings] == pytest.approx([0.0, step * 100 / 0.01,
                                                         step * 200 / 0.02])
    assert link.status(time.monotonic())['frames_decoded'] == '3'


def test_error_malformed_and_unexpected_frames_are_counted_and_give_no_reading(bus):
    name, sender = bus
    link, readings, log = make_link(name)
    link.connect()
    try:
        sender.send(can.Message(arbitration_id=TPDO1, is_extended_id=False, data=bytes(3)))
        sender.send(can.Message(is_error_frame=True, arbitration_id=0, data=b''))
        sender.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8)))
        sender.send(can.Message(arbitration_id=TPDO1, is_extended_id=True, data=bytes(4)))
        sender.send(position(7))
        assert wait_until(lambda: link.status(time.monotonic())['frames_decoded'] == '1')
        status = link.status(time.monotonic())
    finally:
        link.disconnect()
    assert (status['malformed_frames'], status['bus_errors'], status['unexpected_frames']) \
        == ('1', '1', '2')
    assert [r.theta for r in readings] == pytest.approx([2.0 * math.pi * 7 / CPR])
    assert any(m.startswith('dropped a frame 0x181: dlc') for m in log.messages('warning'))


def test_a_failed_bus_is_reopened_at_the_backoff_delays(bus):
    name, sender = bus
    opener = Opener(refused=(1, 2))  # the first two reopenings fail
    link, readings, log = make_link(name, bus_factory=opener)
    link.connect()
    try:
        opener.buses[0].unplugged.set()  # the reader thread sees the bus fail
        assert wait_until(lambda: link.status(time.monotonic())['bus_errors'] == '1')
        start = time.monotonic()  # the supervisor's clock, moved by hand from here
        seen = []
        # Just before and just after each due time: the back-off counts from each
        # attempt (0.101 s: the next at 0.301 s, then 0.702 s).
        for offset in (0.0, 0.099, 0.101, 0.3, 0.302, 0.701, 0.703, 0.8):
            state = link.supervise(start + offset)
            seen.append((offset, opener.attempts, state))
        assert seen == [(0.0, 1, LinkState.BUS_DOWN),  # closed, to be reopened in 0.1 s
                        (0.099, 1, None),
                        (0.101, 2, None),  # refused: next in 0.2 s
                        (0.3, 2, None),
                        (0.302, 3, None),  # refused: next in 0.4 s
                        (0.701, 3, None),
                        (0.703, 4, LinkState.WAITING),  # open again, no frame yet
                        (0.8, 4, None)]
        assert opener.buses[0].shut_down
        assert link.status(start + 0.8)['reconnects'] == '1'
        sender.send(position(5))  # and frames are read again
        assert wait_until(lambda: len(readings) == 1)
    finally:
        link.disconnect()
    still_away = [m for m in log.messages('warning') if 'still away' in m]
    assert [m.rpartition('next attempt in ')[2] for m in still_away] == ['0.2 s', '0.4 s']
    assert f'bus virtual {name} is back' in log.messages('info')


def test_a_stop_joins_the_reader_thread_closes_the_bus_and_cancels_a_reopening(bus):
    name, _ = bus
    opener = Opener()
    link, _, _ = make_link(name, bus_factory=opener)
    before = set(threading.enumerate())
    link.connect()
    started = [t for t in threading.enumerate() if t not in before and t.name == 'can-reader']
    assert len(started) == 1 and started[0].is_alive()
    opener.buses[0].unplugged.set()
    assert wait_until(lambda: link.status(time.monotonic())['bus_errors'] == '1')
    now = time.monotonic()
    assert link.supervise(now) is LinkState.BUS_DOWN  # closed, a reopening due in 0.1 s
    assert not started[0].is_alive() and opener.buses[0].shut_down
    link.connect()  # as a configure does
    second = [t for t in threading.enumerate() if t not in before and t.is_alive()
              and t.name == 'can-reader']
    link.disconnect()
    assert len(second) == 1 and not second[0].is_alive()  # joined before disconnect returned
    assert opener.buses[1].shut_down and not link.is_open
    assert link.status(now)['state'] == 'bus down'
    link.supervise(now + 60.0)
    assert opener.attempts == 2 and not link.is_open  # disconnect() cancelled the reopening


def test_a_start_sequence_that_cannot_send_fails_the_bus(bus):
    name, _ = bus
    opener = Opener(mute=True)
    link, _, log = make_link(name, bus_factory=opener, nmt_start=True)
    link.connect()
    try:
        link.start_encoder()  # the device type read cannot go out
        assert link.status(time.monotonic())['bus_errors'] == '1'
        assert any(m.startswith('the start sequence failed: cannot send on the bus')
                   for m in log.messages('error'))
        assert link.supervise(time.monotonic()) is LinkState.BUS_DOWN
        assert opener.buses[0].shut_down
    finally:
        link.disconnect()


def test_zero_gives_the_offset_that_makes_the_last_position_read_the_reference(bus):
    name, sender = bus
    link, readings, _ = make_link(name)
    scaling = EncoderScaling(CPR)
    link.connect()
    try:
        assert link.zero(-0.5) is None  # no position yet
        sender.send(position(3000))
        assert wait_until(lambda: len(readings) == 1)
        counts, offset = link.zero(-0.5)
        assert (counts, offset) == (3000, scaling.offset_for(3000, -0.5))
        link.rescale(EncoderScaling(CPR, zero_offset=offset), 0.0, 1.0)
        sender.send(position(3000))
        assert wait_until(lambda: len(readings) == 2)
    finally:
        link.disconnect()
    assert readings[1].theta == pytest.approx(-0.5, abs=1e-12)


def test_the_bus_socket_gets_a_receive_buffer_for_a_stalled_reader(bus):
    # udp_multicast: a socket of the link's own, whose buffer the kernel grants
    # up to net.core.rmem_max (and reports doubled).
    import random
    chance = random.SystemRandom()
    arguments = BusArguments('udp_multicast', f'239.74.163.{chance.randint(3, 254)}',
                             options={'port': chance.randint(20000, 60000), 'hop_limit': 0})
    link = EncoderLink(Cia406Protocol(), arguments, EncoderScaling(CPR), velocity_cutoff=0.0,
                       timeout=1.0, log=RecordingLog(), on_reading=lambda reading: None,
                       frame_warning_period=1.0)
    link.connect()
    try:
        with open('/proc/sys/net/core/rmem_max') as limit:
            most = int(limit.read())
        assert link.receive_buffer == 2 * min(RECEIVE_BUFFER, most)
    finally:
        link.disconnect()
    # python-can's virtual bus has no socket: nothing to enlarge.
    virtual, _, _ = make_link(bus[0])
    virtual.connect()
    try:
        assert virtual.receive_buffer is None
    finally:
        virtual.disconnect()


def test_an_adapter_clock_is_mapped_onto_the_wall_clock():
    wall = [1.8e9]
    clock = ClockMapping(wall=lambda: wall[0])
    # Seconds since the adapter's power-on: moved to the wall time of the first frame.
    assert clock.stamp(1234.5) == 1.8e9
    wall[0] += 7.0  # the mapping is fixed at the first frame
    assert clock.stamp(1235.0) == pytest.approx(1.8e9 + 0.5, abs=1e-6)
    clock.reset()  # the bus reopened: the adapter's clock may have restarted
    assert clock.stamp(10.0) == 1.8e9 + 7.0
    clock.reset()
    near = wall[0] + 0.9 * PLAUSIBLE_STAMP  # a wall-clock stamp, however late: kept
    assert clock.stamp(near) == near and clock.stamp(near + 1.0) == near + 1.0
