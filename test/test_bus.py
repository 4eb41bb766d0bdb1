"""The bus side: options, the reader thread, its batches and its failure."""

import threading

import can
from conftest import wait_until
from musculo_ros.can.bus import bus_options, BusReader, MAX_BATCH, open_bus
from musculo_ros.core.errors import InvalidParameter
import pytest


def test_options_are_parsed_and_typed():
    assert bus_options('port=43113,hop_limit=0') == {'port': 43113, 'hop_limit': 0}
    assert bus_options(' receive_own_messages = true ') == {'receive_own_messages': True}
    for bad in ('port', '=3', '1x=2'):
        with pytest.raises(InvalidParameter) as error:
            bus_options(bad)
        assert error.value.parameter == 'can.options'


def test_open_bus_filters_to_the_ids_asked_for():
    sender = can.Bus(interface='virtual', channel='filters')
    bus = open_bus('virtual', 'filters', 0, {}, (0x181,))
    try:
        for can_id in (0x100, 0x181, 0x281):
            sender.send(can.Message(arbitration_id=can_id, is_extended_id=False, data=b'\1'))
        assert bus.recv(1.0).arbitration_id == 0x181
        assert bus.recv(0.1) is None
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
