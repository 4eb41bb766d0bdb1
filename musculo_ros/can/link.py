"""
The encoder's link, without ROS: the bus, its supervision, the frames and their clock.

:class:`EncoderLink` is what ``encoder_driver`` does between the bus and
a joint state. It opens the bus that :class:`BusArguments` names (through
a bus factory: :func:`musculo_ros.can.bus.open_bus` by default) and reads
it on a :class:`~musculo_ros.can.bus.BusReader` thread. Each frame goes to
the :class:`~musculo_ros.can.protocols.EncoderProtocol`, and each position
is unwrapped, scaled and differentiated into a :class:`Reading`, which is
handed to ``on_reading`` on the reader thread: the newest of the frames
that queued up, all of which were decoded in order, so that the owner
never falls behind the bus even when publishing costs more than decoding.
Error, malformed and unexpected frames are counted and dropped
(:class:`~musculo_ros.core.encoder.FrameWatch`); no position frame for
``encoder.timeout`` s is :attr:`LinkState.TIMEOUT`, and no reading comes
until frames return, so that a stale angle is never handed on again.

:meth:`EncoderLink.supervise`, called periodically by its owner, closes a
bus that failed (an adapter unplugged, a socketcand server gone) and
reopens it with back-off (:class:`~musculo_ros.can.bus.Backoff`), starts
again an encoder that rebooted, and returns the
:class:`~musculo_ros.core.encoder.LinkState` when it changed.
:meth:`EncoderLink.status` gives the counters for ``/diagnostics``, and
:class:`ClockMapping` puts an adapter's own receive stamps on the wall clock.

Lines go to a :class:`LinkLog`, a shape that rclpy's node logger has. rclpy
keeps one throttle per call site and refuses another severity there, so
each line here is its own call, throttled where it can repeat without end.
"""

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
import math
import os
import socket
import threading
import time
from typing import Any, NamedTuple, Protocol

import can
from musculo_ros.can.bus import (Backoff, bus_options, BusLike, BusOptions, BusReader,
                                 check_bus_settings, open_bus)
from musculo_ros.can.cia406 import MalformedFrame
from musculo_ros.can.protocols import (BusFailed, Emergency, EncoderProtocol, make_protocol,
                                       Position, Rebooted, StartFailed)
from musculo_ros.core.encoder import (EncoderScaling, FrameWatch, LinkState, Unwrapper,
                                      VelocityEstimator)

# A frame stamp further than this from the wall clock is an adapter's own
# clock (time since power-on, say): stamps are then mapped onto the wall clock.
PLAUSIBLE_STAMP = 3600.0
# At most one line per this many seconds about an attempt that keeps failing
# (a bus that stays away, an encoder that does not answer).
RETRY_LOG_PERIOD = 5.0

# Bytes of receive buffer asked for the bus's socket (the kernel grants at most
# net.core.rmem_max, and doubles it for its bookkeeping). Its default, about
# 200 KiB, holds some 200 udp_multicast frames: 20 ms at 9,000 frames a second,
# shorter than a loaded machine may stall the reader thread. This holds about
# half a second of them (4 MiB granted at 4 MiB rmem_max).
RECEIVE_BUFFER = 4 * 1024 * 1024

# Opens a bus: (interface, channel, bitrate, options, can_ids), as open_bus.
BusFactory = Callable[[str, str, int, BusOptions, Sequence[int]], BusLike]


class LinkLog(Protocol):
    """Where the link's lines go: rclpy's logger, or a test's recorder."""

    def info(self, message: str, **filters: Any) -> object:
        """Log ``message`` at INFO; ``throttle_duration_sec`` limits its repeats."""

    def warning(self, message: str, **filters: Any) -> object:
        """Log ``message`` at WARN; ``throttle_duration_sec`` limits its repeats."""

    def error(self, message: str, **filters: Any) -> object:
        """Log ``message`` at ERROR; ``throttle_duration_sec`` limits its repeats."""


def scaling_of(values: Mapping[str, Any]) -> EncoderScaling:
    """Return the :class:`EncoderScaling` of parameter values (``encoder.*``)."""
    return EncoderScaling(values['encoder.counts_per_revolution'], values['encoder.direction'],
                          values['encoder.zero_offset'], values['encoder.range_counts'])


@dataclass(frozen=True)
class BusArguments:
    """The bus to open: ``can.interface``, ``can.channel``, ``can.bitrate``, ``can.options``."""

    interface: str
    channel: str
    bitrate: int = 0  # 0: as the interface has it
    options: BusOptions = field(default_factory=dict)

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> 'BusArguments':
        """Return the bus of parameter values; raise InvalidParameter for bad ``can.options``."""
        return cls(values['can.interface'], values['can.channel'], values['can.bitrate'],
                   bus_options(values['can.options']))

    def check(self) -> None:
        """Raise InvalidParameter for settings that no retry can make work."""
        check_bus_settings(self.interface, self.channel, self.bitrate, self.options)

    def describe(self) -> str:
        """Return the bus for the log: ``socketcan can0 at 1000000 bit/s``."""
        return f'{self.interface} {self.channel}' + (
            f' at {self.bitrate} bit/s' if self.bitrate else '')


class ClockMapping:
    """
    Receive stamps as wall-clock seconds.

    Most interfaces stamp frames with the wall clock; some adapters with
    their own (seconds since power-on). A first stamp further than
    :data:`PLAUSIBLE_STAMP` from the wall clock is taken for such a clock,
    and every stamp is then moved by the difference seen at that frame.
    """

    def __init__(self, wall: Callable[[], float] = time.time) -> None:
        self._wall = wall
        self._offset: float | None = None

    def stamp(self, received: float) -> float:
        """Return the wall-clock time (s) of a frame stamped ``received``."""
        if self._offset is None:
            wall = self._wall()
            self._offset = 0.0 if abs(received - wall) < PLAUSIBLE_STAMP else wall - received
        return received + self._offset

    def reset(self) -> None:
        """Look at the clock again at the next frame (the adapter's may restart with it)."""
        self._offset = None


def enlarge_receive_buffer(bus: BusLike, size: int = RECEIVE_BUFFER) -> int | None:
    """
    Ask for a receive buffer of ``size`` bytes on the bus's socket; return what was granted.

    None when the bus has no socket of its own (python-can's virtual bus,
    an adapter's driver): its queue is the interface's.
    """
    try:
        descriptor = bus.fileno()  # type: ignore[attr-defined]
    except (AttributeError, NotImplementedError):
        return None
    if not isinstance(descriptor, int) or descriptor < 0:
        return None
    try:
        # A duplicate of the descriptor: closing it leaves the bus's socket open.
        with socket.socket(fileno=os.dup(descriptor)) as duplicate:
            duplicate.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
            return int(duplicate.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError:  # not a socket
        return None


class Reading(NamedTuple):
    """One decoded position: the receive time (wall-clock s), the angle (rad), the velocity."""

    t: float
    theta: float
    omega: float


class EncoderLink:
    """The bus, its reader thread and its supervision, from frames to readings."""

    def __init__(self, protocol: EncoderProtocol, bus: BusArguments, scaling: EncoderScaling,
                 velocity_cutoff: float, timeout: float, log: LinkLog,
                 on_reading: Callable[[Reading], None], *, frame_warning_period: float,
                 bus_factory: BusFactory = open_bus) -> None:
        # frame_warning_period: at most one line per this many seconds about a
        # dropped frame or an emergency (they can come thousands a second).
        self.protocol = protocol
        self.bus_arguments = bus
        self._bus_factory = bus_factory
        self._log = log
        self._on_reading = on_reading
        self._frame_warning_period = frame_warning_period
        self._can_ids = frozenset(protocol.can_ids())
        self._scaling = scaling
        self._unwrap = Unwrapper(scaling.range_counts or protocol.field_range,
                                 centred=not scaling.range_counts)
        self._velocity = VelocityEstimator(velocity_cutoff)
        self._watch = FrameWatch(timeout)
        self._clock = ClockMapping()
        self._backoff = Backoff()
        self._lock = threading.Lock()  # the reader thread against the owner's
        self._bus: BusLike | None = None
        self._reader: BusReader | None = None
        self._bus_failure: Exception | None = None
        self._reopen_at: float | None = None  # steady-clock time of the next attempt
        self._last_counts: float | None = None
        self._link_state: LinkState | None = None
        # Bytes of the bus socket's receive buffer, once open (None: no socket).
        self.receive_buffer: int | None = None

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any], log: LinkLog,
                        on_reading: Callable[[Reading], None], *, frame_warning_period: float,
                        bus_factory: BusFactory = open_bus) -> 'EncoderLink':
        """
        Build the link of parameter values (``encoder.*``, ``can.*``).

        Raises :class:`~musculo_ros.core.errors.InvalidParameter` for a bad
        value, and for bus settings that can never work: no retry would mend
        them. Nothing is opened.
        """
        protocol = make_protocol(values)
        scaling = scaling_of(values)
        bus = BusArguments.from_parameters(values)
        bus.check()
        return cls(protocol, bus, scaling, values['encoder.velocity_cutoff'],
                   values['encoder.timeout'], log, on_reading,
                   frame_warning_period=frame_warning_period, bus_factory=bus_factory)

    # --- the bus -----------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        """Return whether the bus is open (and read)."""
        return self._bus is not None

    def connect(self) -> None:
        """
        Open the bus and start reading it.

        Raises what the bus factory raises: InvalidParameter for settings
        python-can refuses, ``can.CanError`` or ``OSError`` for a bus that
        is not there now.
        """
        arguments = self.bus_arguments
        bus = self._bus_factory(arguments.interface, arguments.channel, arguments.bitrate,
                                dict(arguments.options), self.protocol.can_ids())
        self.receive_buffer = enlarge_receive_buffer(bus)
        with self._lock:
            self._bus, self._bus_failure = bus, None
            self.protocol.attach(bus)
            self._unwrap.reset()
            self._velocity.reset()
            self._clock.reset()
            self._watch.bus_up = True
        self._reader = BusReader(bus, self._on_frames, self._on_bus_failure)

    def disconnect(self) -> None:
        """Stop the reader (its thread joined) and close the bus; no reopening follows."""
        self._reopen_at = None
        self._close()

    def _close(self) -> None:
        # test_entry_points sees the bus shut down from here, by this name.
        reader, bus = self._reader, self._bus
        self._reader = self._bus = None
        if reader is not None:
            reader.stop()
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as error:  # a bus that went away may fail to close too
                self._log.warning(f'closing the bus: {error}')
        with self._lock:
            self.protocol.detach()
            self._watch.bus_up = False

    def _on_bus_failure(self, error: Exception) -> None:
        # Reader thread: supervise() closes and reopens the bus.
        with self._lock:
            self._bus_failure = error
            self._watch.bus_errors += 1

    def start_encoder(self) -> None:
        """Check the encoder and run its start sequence; a failure is logged, not raised."""
        try:
            line = self.protocol.check()
            if line is not None:
                self._log.info(line)
        except BusFailed as error:
            return self._sending_failed(error)
        except StartFailed as error:
            self._log.warning(f'{error}; it is started once it is heard',
                              throttle_duration_sec=RETRY_LOG_PERIOD)
            self.protocol.defer_start()
            return None
        try:
            for ok, line in self.protocol.start():
                if ok:
                    self._log.info(line)
                else:
                    self._log.error(line)
        except BusFailed as error:
            self._sending_failed(error)
        return None

    def _sending_failed(self, error: BusFailed) -> None:
        # Nothing could be sent: the bus is failing; supervise() reopens it.
        self._log.error(f'the start sequence failed: {error}')
        with self._lock:
            if self._bus_failure is None:
                self._bus_failure = error
                self._watch.bus_errors += 1

    def supervise(self, now: float) -> LinkState | None:
        """
        Look after the bus and the encoder at ``now`` (steady-clock s).

        A bus that failed is closed, and reopened once its back-off has
        passed (the start sequence then runs again); an encoder that wants
        its start sequence (it rebooted) gets it. Returns the link's state
        when it changed since the last call, else None.
        """
        bus = self.bus_arguments.describe()
        if self._bus_failure is not None and self._bus is not None:
            self._log.error(f'bus {bus} failed: {self._bus_failure}; closing it and reopening')
            self._close()
            self._reopen_at = now + self._backoff.next_delay()
        if self._reopen_at is not None and now >= self._reopen_at and self._bus is None:
            try:
                self.connect()
            except Exception as error:  # any interface's failure to open
                delay = self._backoff.next_delay()
                self._reopen_at = now + delay
                self._log.warning(f'bus {bus} still away ({error}); next attempt in '
                                  f'{delay:.1f} s', throttle_duration_sec=RETRY_LOG_PERIOD)
            else:
                self._reopen_at = None
                self._backoff.reset()
                with self._lock:
                    self._watch.reconnects += 1
                self._log.info(f'bus {bus} is back')
                self.start_encoder()
        if self._bus is not None and self.protocol.wants_start():
            self._log.warning('the encoder is there and not started: starting it',
                              throttle_duration_sec=RETRY_LOG_PERIOD)
            self.start_encoder()
        return self._state_change(now)

    def _state_change(self, now: float) -> LinkState | None:
        with self._lock:
            state, age = self._watch.state(now), self._watch.age(now)
        if state is self._link_state:
            return None
        if state is LinkState.TIMEOUT:
            self._log.error(f'no position frame for {age:.3f} s (encoder.timeout '
                            f'{self._watch.timeout:g} s): no joint states until frames return')
        elif state is LinkState.OK and self._link_state is not None:
            self._log.info('position frames are arriving')
        self._link_state = state
        return state

    # --- frames: the reader thread -----------------------------------------------

    def _on_frames(self, messages: list[can.Message]) -> None:
        newest = None
        for message in messages:
            reading = self._on_frame(message)
            if reading is not None:
                newest = reading
        if newest is not None:
            self._on_reading(newest)

    def _on_frame(self, message: can.Message) -> Reading | None:
        """Take one frame; return its reading, if a position."""
        if message.is_error_frame:
            with self._lock:
                self._watch.bus_errors += 1
            return None
        if message.is_extended_id or message.is_remote_frame \
                or message.arbitration_id not in self._can_ids:
            with self._lock:
                self._watch.unexpected_frames += 1
            return None
        try:
            event = self.protocol.handle(message.arbitration_id, message.data, message.timestamp)
        except MalformedFrame as error:
            with self._lock:
                self._watch.malformed_frames += 1
            self._log.warning(f'dropped a frame 0x{message.arbitration_id:03X}: {error}',
                              throttle_duration_sec=self._frame_warning_period)
            return None
        if isinstance(event, Position):
            return self._on_position(event.counts, message.timestamp)
        if isinstance(event, Rebooted):
            with self._lock:
                self._watch.reboots += 1
                self._unwrap.reset()
                self._velocity.reset()
            self._log.warning(f'the encoder reports {event.state}: it rebooted')
        elif isinstance(event, Emergency):
            self._log.warning(
                f'the encoder reports an emergency: error code 0x{event.code:04X}, register '
                f'0x{event.register:02X}, vendor data {event.vendor.hex()}',
                throttle_duration_sec=self._frame_warning_period)
        return None

    def _on_position(self, raw: float, received: float) -> Reading:
        with self._lock:
            counts = self._unwrap(raw)
            self._last_counts = counts
            theta = self._scaling.angle(counts)
            t = self._clock.stamp(received)
            omega = self._velocity(t, theta)
            self._watch.decoded(time.monotonic())
        return Reading(t, theta, omega)

    # --- zeroing and live parameters -----------------------------------------------

    def zero(self, reference: float) -> tuple[float, float] | None:
        """
        Return ``(counts, zero_offset)``: the offset making the last position read ``reference``.

        None before the first position. The offset is not applied: the owner
        sets ``encoder.zero_offset``, which comes back through :meth:`rescale`.
        """
        with self._lock:
            counts, scaling = self._last_counts, self._scaling
        if counts is None:
            return None
        return counts, scaling.offset_for(counts, reference)

    def rescale(self, scaling: EncoderScaling, velocity_cutoff: float, timeout: float) -> None:
        """Take new ``encoder.*`` values; on a bad one raise InvalidParameter, change nothing."""
        velocity = VelocityEstimator(velocity_cutoff)
        with self._lock:
            if self._last_counts is not None:
                # The same count reads differently now: move the filter's last angle too.
                self._velocity.shift(scaling.angle(self._last_counts)
                                     - self._scaling.angle(self._last_counts))
            self._scaling = scaling
            if velocity.cutoff != self._velocity.cutoff:
                self._velocity = velocity
            self._watch.timeout = timeout

    # --- diagnostics -------------------------------------------------------------

    def status(self, now: float) -> dict[str, str]:
        """Return the link's key/values of the ``musculo_ros/encoder`` status at ``now``."""
        with self._lock:
            watch = self._watch
            age = watch.age(now)
            return {
                'state': str(watch.state(now)),
                'protocol': self.protocol.name,
                'bus': self.bus_arguments.describe(),
                'frame_rate': f'{watch.rate(now):.1f}',
                'frames_decoded': str(watch.frames_decoded),
                'malformed_frames': str(watch.malformed_frames),
                'unexpected_frames': str(watch.unexpected_frames),
                'bus_errors': str(watch.bus_errors),
                'reconnects': str(watch.reconnects),
                'reboots': str(watch.reboots),
                'emergencies': str(self.protocol.emergencies),
                'last_frame_age': 'inf' if math.isinf(age) else f'{age:.3f}',
                # BOOT_UP is 0: a state of None is the one that is unknown.
                'encoder_state': 'unknown' if self.protocol.state is None
                else str(self.protocol.state),
            }


def status_text(values: Mapping[str, str]) -> str:
    """Return the message of the ``musculo_ros/encoder`` status of :meth:`EncoderLink.status`."""
    state = LinkState(values['state'])
    return {LinkState.OK: f'{values["frame_rate"]} frames/s',
            LinkState.WAITING: 'waiting for the first position frame',
            LinkState.TIMEOUT: f'no position frame for {values["last_frame_age"]} s',
            LinkState.BUS_DOWN: f'bus {values["bus"]} is down'}[state]
