"""
Encoder protocols behind one registry: what the driver asks of a CAN encoder.

A protocol says which CAN ids it needs (the bus's receive filters),
turns each received frame into an event (:class:`Position`,
:class:`Rebooted`, or nothing), and runs the encoder's start sequence.
``encoder.protocol`` picks one from :data:`PROTOCOLS` through
:func:`make_protocol`, as python-can picks an interface by name:

- ``cia406``: a CANopen encoder. NMT and SDO go through the ``canopen``
  library (a :class:`canopen.RemoteNode` on a :class:`canopen.Network`
  over the driver's bus, fed the frames the driver receives); TPDO1 is
  decoded here, since at thousands of frames a second the position
  must not go through an object dictionary.
- ``dbc``: one signal of one message of a DBC file, decoded by
  ``cantools``: encoders behind a custom microcontroller.

No ROS here: the node (:mod:`musculo_ros.nodes.encoder_driver`) wires it.
"""

import abc
from collections.abc import Callable, Mapping
from dataclasses import dataclass
import logging
import struct
import threading
import time
from typing import Any, cast, ClassVar, TypeVar

import can
import canopen
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError
from musculo_ros.can import cia406
from musculo_ros.can.bus import BusLike
from musculo_ros.can.cia406 import MalformedFrame, NmtCommand, NmtState
from musculo_ros.core.config import default_parameters
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import ENCODER_PARAMETERS

# Longest an SDO request waits for the encoder's answer (s), by default.
SDO_TIMEOUT = default_parameters(ENCODER_PARAMETERS)['encoder.sdo_timeout']
# Tries of an SDO request before it counts as unanswered: one lost frame, or
# an answer late on a loaded machine or behind a slow adapter, is not a fault.
SDO_TRIES = 2
# How often an SDO request waiting for its answer looks whether to give up (s).
_SDO_POLL = 0.05
# A pre-operational heartbeat within this long of a start sequence is that
# sequence still taking effect, not a reboot (s).
_START_GRACE = 1.0
# Shortest time between two start sequences (s): an encoder that does not
# answer must not keep the driver busy with SDO time-outs.
_RETRY = 1.0
# What a python-can bus raises when it cannot send (canopen passes them on).
_SEND_ERRORS = (can.CanError, OSError, RuntimeError)


# canopen's own lines of an SDO request left unanswered: its retry (a warning)
# and its abort of the transfer (an error), for every request that times out,
# as bare lines outside the ROS log. The driver says the same in its own words
# (which node, which object, what next), so these go to debug.
_UNANSWERED = ('No SDO response received', 'Transfer aborted by client with code 0x05040000')


def _unanswered_at_debug(record: logging.LogRecord) -> bool:
    """Lower canopen's lines of an unanswered SDO request to debug (a logging filter)."""
    if record.getMessage() in _UNANSWERED:
        record.levelno, record.levelname = logging.DEBUG, 'DEBUG'
    return True


logging.getLogger('canopen.sdo.client').addFilter(_unanswered_at_debug)


@dataclass(frozen=True)
class Position:
    """A decoded position frame: the raw counter value."""

    counts: float


@dataclass(frozen=True)
class Emergency:
    """An EMCY frame: the error code, the error register and the vendor's five bytes."""

    code: int
    register: int
    vendor: bytes


@dataclass(frozen=True)
class Rebooted:
    """The encoder rebooted (a boot-up frame) or fell back to pre-operational."""

    state: NmtState


# What a protocol makes of one frame (None: nothing the driver acts on).
Event = Position | Emergency | Rebooted


class StartFailed(Exception):
    """A step of the start sequence failed; the message says which and why."""


class BusFailed(StartFailed):
    """Nothing could be sent: the bus itself is failing."""


PROTOCOLS: dict[str, type['EncoderProtocol']] = {}
_Protocol = TypeVar('_Protocol', bound=type['EncoderProtocol'])


def register(name: str) -> Callable[[_Protocol], _Protocol]:
    """Class decorator: make a protocol available as ``encoder.protocol: <name>``."""
    def add(cls: _Protocol) -> _Protocol:
        cls.name = name
        PROTOCOLS[name] = cls
        return cls
    return add


def make_protocol(values: Mapping[str, Any]) -> 'EncoderProtocol':
    """Build the protocol that ``values['encoder.protocol']`` names, from parameter values."""
    name = values['encoder.protocol']
    if name not in PROTOCOLS:
        raise InvalidParameter('encoder.protocol', f'must be one of {", ".join(PROTOCOLS)}, '
                                                   f'got {name!r}')
    return PROTOCOLS[name].from_parameters(values)


class EncoderProtocol(abc.ABC):
    """
    What the driver asks of an encoder protocol; see the module's docstring.

    As python-can's ``BusABC`` does for an interface, this base declares
    all of it: a protocol must give what only it can know (its ids, its
    decoding, its description, how it is built from parameters), or it
    cannot be instantiated; the rest has defaults that a protocol with no
    start sequence and no NMT states (DBC) keeps.
    """

    # Set by :func:`register`: the ``encoder.protocol`` value that picks it.
    name: ClassVar[str]
    # The wrap of the position field itself (counts), 0 for none: the angle is
    # unwrapped across it when encoder.range_counts gives no other.
    field_range: ClassVar[int] = 0
    # What the encoder says of itself, for /diagnostics: the EMCY frames
    # received, and the NMT state of its last heartbeat (None: it has none).
    emergencies: int = 0
    state: NmtState | None = None
    bus: BusLike | None = None

    @staticmethod
    def abandon() -> bool:
        """Return whether to give up waiting on the encoder (the node is stopping)."""
        return False

    @classmethod
    @abc.abstractmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> 'EncoderProtocol':
        """Build the protocol from parameter values (``encoder.*``)."""

    @abc.abstractmethod
    def can_ids(self) -> tuple[int, ...]:
        """Return the 11-bit CAN ids the driver must receive."""

    @abc.abstractmethod
    def handle(self, can_id: int, data: bytes | bytearray, timestamp: float) -> Event | None:
        """Return the event of one received frame, or None; raise MalformedFrame."""

    @abc.abstractmethod
    def describe(self) -> str:
        """Return what the encoder is, for the log (``CiA 406 encoder, node 1``)."""

    def attach(self, bus: BusLike) -> None:
        """Use ``bus`` (a python-can bus) for what this protocol sends."""
        self.bus = bus

    def detach(self) -> None:
        """Stop using the bus (it is being closed)."""
        self.bus = None

    def check(self) -> str | None:
        """Ask the encoder what it is; return a line to log, None for nothing asked."""
        return None

    def start(self) -> list[tuple[bool, str]]:
        """Run the start sequence; return ``(ok, line)`` of each step; raise StartFailed."""
        return []

    def wants_start(self) -> bool:
        """Return whether the encoder needs its start sequence again (it rebooted)."""
        return False

    def defer_start(self) -> None:
        """Start later, once the encoder is heard."""


@register('cia406')
class Cia406Protocol(EncoderProtocol):
    """A CiA 406 encoder: TPDO1 position, heartbeat, NMT start, SDO cyclic timer."""

    field_range = 2 ** 32  # U32 or I32: a negative position sent as U32 wraps here

    def __init__(self, node_id: int = 1, signed: bool = False, nmt_start: bool = True,
                 cyclic_period_ms: int = 0, heartbeat_ms: int = 0,
                 sdo_timeout: float = SDO_TIMEOUT,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not 1 <= node_id <= 127:
            raise InvalidParameter('encoder.node_id', f'must lie in [1, 127], got {node_id}')
        for name, value in (('encoder.cyclic_period_ms', cyclic_period_ms),
                            ('encoder.heartbeat_ms', heartbeat_ms)):
            if not 0 <= value <= 0xFFFF:
                raise InvalidParameter(name, f'must lie in [0, 65535] ms, got {value}')
        self.node_id = node_id
        self.signed = signed
        self.nmt_start = nmt_start
        self.cyclic_period_ms = cyclic_period_ms
        self.heartbeat_ms = heartbeat_ms
        self.sdo_timeout = sdo_timeout
        self._clock = clock  # monotonic seconds; a test's own clock for the retry decisions
        self.bus = None
        self.state = None  # NmtState of the last heartbeat
        self.emergencies = 0
        self._network: Any = None  # canopen.Network over the attached bus
        self._node: Any = None  # canopen.RemoteNode: the encoder
        # The reader thread (handle) and the executor's (start) share these.
        self._lock = threading.Lock()
        self._restart = False
        self._started = False  # the start sequence went through since the last boot-up
        self._started_at = -float('inf')
        self._tpdo1 = cia406.tpdo1_cob_id(node_id)
        self._heartbeat = cia406.heartbeat_cob_id(node_id)
        self._emcy = cia406.emcy_cob_id(node_id)

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> 'Cia406Protocol':
        return cls(values['encoder.node_id'], values['encoder.signed'],
                   values['encoder.nmt_start'], values['encoder.cyclic_period_ms'],
                   values['encoder.heartbeat_ms'], values['encoder.sdo_timeout'])

    def describe(self) -> str:
        return f'CiA 406 encoder, node {self.node_id}'

    def can_ids(self) -> tuple[int, ...]:
        return (self._tpdo1, self._heartbeat, cia406.sdo_tx_cob_id(self.node_id), self._emcy)

    def attach(self, bus: BusLike) -> None:
        self.bus = bus
        # canopen's Network over our bus, without its own notifier: the driver
        # reads the bus and feeds it every frame that is not a position.
        network = canopen.Network(bus)  # type: ignore[arg-type]  # it sends and is fed, no more
        node = canopen.RemoteNode(self.node_id, canopen.ObjectDictionary())
        node.sdo.MAX_RETRIES = SDO_TRIES  # canopen counts the first request among its tries
        # canopen waits sdo_timeout in one piece; in pieces, a stop ends the wait.
        node.sdo.RESPONSE_TIMEOUT = min(_SDO_POLL, self.sdo_timeout)
        node.sdo.read_response = self._waiting_reader(node.sdo.read_response)
        network.add_node(node)
        self._network, self._node = network, node

    def _waiting_reader(self, read_response: Callable[[], bytes]) -> Callable[[], bytes]:
        """Return canopen's ``read_response`` waiting up to sdo_timeout, or until abandon()."""
        def read() -> bytes:
            deadline = time.monotonic() + self.sdo_timeout
            while True:
                try:
                    return read_response()
                except SdoCommunicationError:
                    if self.abandon() or time.monotonic() >= deadline:
                        raise
        return read

    def detach(self) -> None:
        self.bus = self._network = self._node = None

    def handle(self, can_id: int, data: bytes | bytearray, timestamp: float) -> Event | None:
        if can_id == self._tpdo1:
            return Position(cia406.decode_position(data, self.signed))
        if can_id == self._heartbeat:
            return self._on_heartbeat(cia406.decode_heartbeat(data))
        if can_id == self._emcy:
            return self._on_emergency(data)
        network = self._network  # read once: the executor may detach meanwhile
        if network is not None:
            network.notify(can_id, bytes(data), timestamp)  # SDO answers
        return None

    def _on_heartbeat(self, state: NmtState) -> Rebooted | None:
        with self._lock:
            previous, self.state = self.state, state
            settled = self._clock() - self._started_at > _START_GRACE
            # A boot-up frame, or a fall back from operational or stopped (a
            # reset the driver did not see the boot-up of), needs a new start.
            if state is NmtState.BOOT_UP or (
                    state is NmtState.PRE_OPERATIONAL
                    and previous in (NmtState.OPERATIONAL, NmtState.STOPPED) and settled):
                self._started = False
                self._restart = True
                return Rebooted(state)
            if state is not NmtState.OPERATIONAL and (not self._started or (
                    self.nmt_start and state is NmtState.PRE_OPERATIONAL and settled)):
                # Heard at last (silent at start-up), or still pre-operational
                # well after an NMT start that must have been lost.
                self._restart = True
            return None

    def _on_emergency(self, data: bytes | bytearray) -> Emergency:
        if len(data) != 8:
            raise MalformedFrame('dlc', f'an EMCY frame has 8 bytes, got {len(data)}')
        self.emergencies += 1
        code, register = struct.unpack_from('<HB', bytes(data))
        return Emergency(code, register, bytes(data[3:8]))

    def wants_start(self) -> bool:
        """Return whether to run the start sequence now (at most once a second)."""
        with self._lock:
            return self._restart and self._clock() - self._started_at >= _RETRY

    def defer_start(self) -> None:
        """Start once the encoder is heard (it did not answer at start-up)."""
        with self._lock:
            self._started = False
            self._restart = False

    def check(self) -> str:
        """Read the device type (0x1000); return a line saying what answered."""
        try:
            raw = self._node.sdo.upload(*cia406.DEVICE_TYPE)
        except SdoCommunicationError as error:
            raise StartFailed(f'no SDO answer from node {self.node_id} reading the device type '
                              f'0x1000 ({error})') from None
        except SdoAbortedError as error:
            # It answered: it is there, whatever its dictionary lacks.
            return f'node {self.node_id} did not give its device type 0x1000 (abort {error})'
        except _SEND_ERRORS as error:
            raise BusFailed(f'cannot send on the bus: {error}') from None
        device_type = struct.unpack('<I', raw[:4].ljust(4, b'\0'))[0]
        profile = device_type & 0xFFFF
        note = '' if profile == cia406.ENCODER_PROFILE else \
            f' (profile {profile}, not {cia406.ENCODER_PROFILE}: is this the encoder?)'
        return f'node {self.node_id}: device type 0x{device_type:08X}{note}'

    def start(self) -> list[tuple[bool, str]]:
        """
        Write the heartbeat time and cyclic timer, then NMT start, as configured.

        Returns the lines to log, as ``(ok, text)``: a refused or unanswered
        SDO write is reported and the sequence goes on (an encoder without
        0x6200 still starts, at its own rate). Raises BusFailed when
        nothing can be sent at all (the bus is failing).
        """
        with self._lock:
            self._restart = False
            self._started_at = self._clock()
        report: list[tuple[bool, str]] = []
        writes = ((cia406.PRODUCER_HEARTBEAT_TIME, self.heartbeat_ms, 'heartbeat time 0x1017'),
                  (cia406.CYCLIC_TIMER, self.cyclic_period_ms, 'cyclic timer 0x6200'))
        try:
            for (index, subindex), value, name in writes:
                if value > 0:
                    report.append(self._write(index, subindex, value, name))
            if self.nmt_start:
                self._node.nmt.send_command(int(NmtCommand.START))
                report.append((True, f'NMT start sent to node {self.node_id}'))
        except _SEND_ERRORS as error:
            raise BusFailed(f'cannot send on the bus: {error}') from None
        with self._lock:
            self._started = True
        return report

    def _write(self, index: int, subindex: int, value: int, name: str) -> tuple[bool, str]:
        try:
            self._node.sdo.download(index, subindex, struct.pack('<H', value))
        except SdoAbortedError as error:
            return False, f'writing the {name} = {value} ms was refused: abort {error}'
        except SdoCommunicationError as error:
            return False, (f'writing the {name} = {value} ms: no SDO answer from node '
                           f'{self.node_id} ({error})')
        return True, f'{name} = {value} ms'


@register('dbc')
class DbcProtocol(EncoderProtocol):
    """One signal of one DBC message, decoded by cantools."""

    def __init__(self, path: str, message: str, signal: str) -> None:
        import cantools  # only this protocol needs it
        if not path:
            raise InvalidParameter('encoder.dbc_file', 'the dbc protocol needs a DBC file')
        try:
            # A DBC file gives a CAN database (the other kind is CDD's diagnostics).
            database = cast(cantools.database.can.Database,
                            cantools.database.load_file(path, database_format='dbc'))
        except OSError as error:
            raise InvalidParameter('encoder.dbc_file', f'cannot read {path}: '
                                                       f'{error.strerror}') from None
        except Exception as error:  # cantools raises its parser's own errors
            raise InvalidParameter('encoder.dbc_file', f'{path} is no DBC file: '
                                                       f'{str(error).splitlines()[0]}') from None
        try:
            self._message = database.get_message_by_name(message)
        except KeyError:
            names = ', '.join(m.name for m in database.messages)
            raise InvalidParameter('encoder.dbc_message', f'{path} has no message {message!r} '
                                                          f'(it has {names})') from None
        if signal not in [s.name for s in self._message.signals]:
            names = ', '.join(s.name for s in self._message.signals)
            raise InvalidParameter('encoder.dbc_signal', f'{message} has no signal {signal!r} '
                                                         f'(it has {names})')
        if self._message.is_extended_frame:
            raise InvalidParameter('encoder.dbc_message', f'{message} is an extended frame; '
                                                          'the driver takes 11-bit ids')
        self.signal = signal
        self.bus = None

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> 'DbcProtocol':
        return cls(values['encoder.dbc_file'], values['encoder.dbc_message'],
                   values['encoder.dbc_signal'])

    @property
    def frame_id(self) -> int:
        """Return the message's 11-bit CAN id."""
        return int(self._message.frame_id)

    def describe(self) -> str:
        return f'DBC message {self._message.name} (0x{self.frame_id:03X}), signal {self.signal}'

    def can_ids(self) -> tuple[int, ...]:
        return (self.frame_id,)

    def handle(self, can_id: int, data: bytes | bytearray, timestamp: float) -> Event | None:
        if can_id != self.frame_id:
            return None
        if len(data) != self._message.length:
            raise MalformedFrame('dlc', f'{self._message.name} has {self._message.length} bytes, '
                                        f'got {len(data)}')
        # One frame of a plain message, choices off: signal name -> number.
        decoded = cast(Mapping[str, float],
                       self._message.decode(bytes(data), decode_choices=False))
        return Position(decoded[self.signal])
