"""The bus side: options and settings, the reader thread, its failure, socketcand, back-off."""

import logging
import socket
import threading
import time

import can
from conftest import DEADLINE, wait_until
from musculo_ros.can.bus import (Backoff, bus_options, BusReader, check_bus_settings, MAX_BATCH,
                                 open_bus, receive_filters, SocketcandBus)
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


@pytest.mark.parametrize('interface, options, name, text', [
    ('nonexistent_iface', {}, 'can.interface', "python-can has no interface 'nonexistent_iface'"),
    ('udp_multicast', {'port': 99999999}, 'can.options',
     'python-can refuses the options port=99999999: Port config must be inside 0-65535'),
    ('virtual', {'port': -1}, 'can.options', 'python-can refuses the options port=-1'),
    ('socketcand', {}, 'can.options', 'the socketcand interface needs host and port'),
])
def test_bus_settings_that_can_never_work_name_their_parameter(interface, options, name, text):
    with pytest.raises(InvalidParameter) as error:
        check_bus_settings(interface, 'can0', 0, options)
    assert error.value.parameter == name and text in str(error.value)
    with pytest.raises(InvalidParameter) as error:  # and opening refuses them the same way
        open_bus(interface, 'can0', 0, options)
    assert error.value.parameter == name


def test_settings_of_a_bus_that_is_only_absent_pass_the_check():
    check_bus_settings('socketcan', 'can0', 1000000, {})  # no can0 here: absent, not wrong
    check_bus_settings('udp_multicast', '239.74.163.2', 0, {'port': 43113, 'hop_limit': 0})
    check_bus_settings('socketcand', 'can0', 0, {'host': '127.0.0.1', 'port': 29536})
    with pytest.raises((can.CanError, OSError)):
        open_bus('socketcan', 'no_such_can9', 0, {})


class SocketcandServer:
    """
    A socketcand server of one bus, on 127.0.0.1: its handshake, then raw mode.

    As socketcand speaks (its README; python-can's client in
    ``can/interfaces/socketcand``): the server greets ``< hi >``, answers
    ``< open bus >`` and ``< rawmode >`` with ``< ok >``, then sends each
    frame as ``< frame id seconds.micros hexdata >`` and takes the client's
    as ``< send id dlc b0 b1 ... >``. :meth:`stop` closes the listening socket
    and every connection: the server is gone, as when its machine goes down.
    A new server on the same port is the server coming back.
    """

    def __init__(self, port=0):
        self._listener = socket.create_server(('127.0.0.1', port))  # SO_REUSEADDR
        self._listener.settimeout(0.05)
        self.port = self._listener.getsockname()[1]
        self.received = []  # (can_id, data) the clients sent
        self._clients = []  # connections in raw mode
        self._stopped = threading.Event()
        self._lock = threading.Lock()
        self._threads = [threading.Thread(target=self._accept, daemon=True)]
        self._threads[0].start()

    def _accept(self):
        while not self._stopped.is_set():
            try:
                connection, _ = self._listener.accept()
            except (socket.timeout, OSError):
                continue
            thread = threading.Thread(target=self._serve, args=(connection,), daemon=True)
            self._threads.append(thread)
            thread.start()

    def _serve(self, connection):
        with connection:
            try:
                connection.sendall(b'< hi >')
                buffer = ''
                while not self._stopped.is_set():
                    chunk = connection.recv(4096)
                    if not chunk:
                        return  # the client left (or probed, and closed)
                    buffer += chunk.decode('ascii')
                    while '>' in buffer:
                        command, buffer = buffer.split('>', 1)
                        self._command(connection, command.strip(' <'))
            except OSError:
                return  # stopped under us

    def _command(self, connection, command):
        words = command.split()
        if words[:1] == ['open']:
            connection.sendall(b'< ok >')
        elif words[:1] == ['rawmode']:
            connection.sendall(b'< ok >')
            with self._lock:
                self._clients.append(connection)
        elif words[:1] == ['send']:
            can_id, dlc = int(words[1], 16), int(words[2], 16)
            self.received.append((can_id, bytes(int(b, 16) for b in words[3:3 + dlc])))

    @property
    def clients(self):
        with self._lock:
            return len(self._clients)

    def frame(self, can_id, data):
        """Send one frame to every client in raw mode."""
        line = f'< frame {can_id:03X} {time.time():.6f} {bytes(data).hex().upper()} >'
        with self._lock:
            for connection in self._clients:
                connection.sendall(line.encode('ascii'))

    def stop(self):
        self._stopped.set()
        self._listener.close()
        with self._lock:
            for connection in self._clients:
                try:
                    connection.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
            self._clients.clear()
        for thread in self._threads:
            thread.join(2.0)


@pytest.fixture
def socketcand_server():
    server = SocketcandServer()
    yield server
    server.stop()


def test_a_socketcand_bus_carries_frames_both_ways(socketcand_server):
    bus = open_bus('socketcand', 'can0', 0, {'host': '127.0.0.1',
                                             'port': socketcand_server.port})
    try:
        assert wait_until(lambda: socketcand_server.clients == 1)
        socketcand_server.frame(0x181, bytes([1, 2, 3, 4]))
        message = bus.recv(DEADLINE)
        assert (message.arbitration_id, bytes(message.data)) == (0x181, bytes([1, 2, 3, 4]))
        bus.send(can.Message(arbitration_id=0x601, is_extended_id=False,
                             data=bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0])))
        assert wait_until(lambda: socketcand_server.received == [
            (0x601, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]))])
        assert bus.recv(0.0) is None  # open and quiet: no frame, no error
    finally:
        bus.shutdown()


def test_a_socketcand_server_that_goes_away_is_an_error_not_a_quiet_bus(socketcand_server):
    bus = open_bus('socketcand', 'can0', 0, {'host': '127.0.0.1',
                                             'port': socketcand_server.port})
    try:
        assert wait_until(lambda: socketcand_server.clients == 1)
        socketcand_server.stop()
        with pytest.raises(can.CanOperationError, match='closed the connection'):
            deadline = time.monotonic() + DEADLINE
            while time.monotonic() < deadline:  # python-can's own returns None forever
                bus.recv(0.1)
    finally:
        bus.shutdown()


def test_a_socketcand_server_that_is_not_there_is_one_quick_refusal(caplog):
    with socket.create_server(('127.0.0.1', 0)) as placeholder:
        port = placeholder.getsockname()[1]  # a port nobody listens on once closed
    with caplog.at_level(logging.WARNING, logger='can'):
        with pytest.raises(can.CanInitializationError, match='no socketcand server'):
            SocketcandBus('can0', '127.0.0.1', port)
    # python-can's own connect retries for 10 s, a warning each time round.
    assert not [r for r in caplog.records if 'Failed to connect' in r.getMessage()]
