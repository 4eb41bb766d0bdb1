"""The bus side: options, the reader thread, its batches and its failure."""

import threading

import can
from conftest import wait_until
from musculo_ros.can.bus import (Backoff, bus_options, BusReader, MAX_BATCH, open_bus,
                                 receive_filters)
from musculo_ros.core.errors import InvalidParameter
import pytest


def test_options_are_parsed_and_typed():
    assert bus_options('port=43113,hop_limit=0') == {'port': 43113, 'hop_limit': 0}
    assert bus_options(' receive_own_messages = true ') == {'receive_own_messages': True}
    for bad in ('port', '=3', '1x=2'):
        with pytest.raises(InvalidParameter) as error:
            bus_options(bad)
        assert error.value.parameter == 'can.options'


def test_only_socketcan_gets_receive_filters():
    # The kernel filters for SocketCAN; python-can's own filters would drop error frames.
    assert receive_filters('socketcan', (0x181, 0x701)) == [
        {'can_id': 0x181, 'can_mask': 0x7FF, 'extended': False},
        {'can_id': 0x701, 'can_mask': 0x7FF, 'extended': False}]
    for interface in ('virtual', 'udp_multicast', 'pcan', 'slcan'):
        assert receive_filters(interface, (0x181,)) is None


def test_open_bus_passes_errors_and_every_id_on_the_virtual_bus():
    sender = can.Bus(interface='virtual', channel='unfiltered')
    bus = open_bus('virtual', 'unfiltered', 0, {}, (0x181,))
    try:
        sender.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=b'\1'))
        sender.send(can.Message(is_error_frame=True, arbitration_id=0, data=b''))
        assert bus.recv(1.0).arbitration_id == 0x100
        assert bus.recv(1.0).is_error_frame
    finally:
        bus.shutdown()
        sender.shutdown()


class ScriptedBus:
    """A bus that hands out prepared frames, then raises."""

    def __init__(self, frames, error=None):
        self.frames = list(frames)
        self.error = error
        self.released = threading.Event()

    def recv(self, timeout=None):
        if self.frames:
            return self.frames.pop(0)
        if self.error is not None:
            self.released.wait(5.0)
            raise self.error
        self.released.wait(timeout or 0.0)
        return None


def test_frames_that_queued_up_come_in_one_batch_in_order():
    frames = [can.Message(arbitration_id=1, data=bytes([k % 256])) for k in range(600)]
    batches = []
    reader = BusReader(ScriptedBus(frames), batches.append, lambda error: None)
    try:
        assert wait_until(lambda: sum(map(len, batches)) == 600)
    finally:
        reader.stop()
    assert max(map(len, batches)) <= MAX_BATCH
    assert [m.data[0] for batch in batches for m in batch] == [k % 256 for k in range(600)]


def test_a_failing_bus_is_reported_once_and_reading_stops():
    failures = []
    bus = ScriptedBus([can.Message(arbitration_id=1)], can.CanOperationError('unplugged'))
    reader = BusReader(bus, lambda batch: None, failures.append)
    bus.released.set()
    assert wait_until(lambda: not reader.alive)
    assert len(failures) == 1 and isinstance(failures[0], can.CanOperationError)
    assert reader.failed is failures[0]


def test_a_stop_ends_the_reader_without_a_failure():
    failures = []
    bus = ScriptedBus([])
    reader = BusReader(bus, lambda batch: None, failures.append)
    reader.stop()
    bus.released.set()
    assert wait_until(lambda: not reader.alive)
    assert failures == []


def test_backoff_doubles_up_to_its_maximum_and_resets():
    backoff = Backoff(0.1, 1.0)
    assert [backoff.next_delay() for _ in range(6)] == [0.1, 0.2, 0.4, 0.8, 1.0, 1.0]
    backoff.reset()
    assert backoff.next_delay() == 0.1


def test_the_driver_reopens_from_a_tenth_of_a_second_up_to_five_seconds():
    # The schedule the encoder driver uses (its defaults), as the README states it.
    backoff = Backoff()
    delays = [backoff.next_delay() for _ in range(10)]
    assert delays == pytest.approx([0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 5.0, 5.0, 5.0, 5.0])
