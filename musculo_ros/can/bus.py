"""
The python-can side: a bus from parameters, and a reader thread that notices its loss.

:func:`open_bus` builds any python-can interface (socketcan, pcan,
kvaser, slcan, virtual, udp_multicast, ...) from ``can.interface``,
``can.channel``, ``can.bitrate`` and ``can.options``, with receive
filters for the ids a protocol needs where the kernel applies them
(SocketCAN; see :func:`receive_filters`), after :func:`check_bus_settings`
has refused what can never work. :class:`BusReader` receives on
its own thread and hands each frame to a callback; when the bus raises
(an adapter unplugged, an interface taken down) it reports the error
once and stops, so that its owner can close the bus and reopen it.
python-can's ``Notifier`` would keep calling a dead bus instead.
:class:`Backoff` spaces the attempts to open it again.
"""

from collections.abc import Callable, Iterable, Mapping, Sequence
import importlib
import inspect
import socket
import threading
from typing import Any, Protocol

import can
from can.interfaces.socketcand import SocketCanDaemonBus
from musculo_ros.core.errors import InvalidParameter

# How long one receive blocks (s): the reader checks for a stop this often.
RECEIVE_TIMEOUT = 0.1
# Most frames taken off the bus at once, before they are handed on.
MAX_BATCH = 256
# The first wait before reopening a bus that went away, and the longest (s):
# quick after a glitch, and no busier than this while an adapter stays unplugged.
REOPEN_FIRST = 0.1
REOPEN_CEILING = 5.0


class BusLike(Protocol):
    """What is asked of a bus: python-can's ``BusABC``, or a test's stand-in for one."""

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Return the next frame, or None once ``timeout`` s passed without one."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send one frame; raise ``can.CanError`` when it cannot be sent."""

    def shutdown(self) -> None:
        """Close the bus."""


# Options of a bus, as bus_options parses them: name -> int, float, bool or text.
BusOptions = Mapping[str, Any]


def bus_options(text: str) -> dict[str, Any]:
    """
    Parse ``can.options``: ``"name=value"`` pairs separated by commas.

    Integers, floats and true/false become numbers and booleans; the rest
    stays text. ``"port=43113,hop_limit=0"`` gives ``{'port': 43113, 'hop_limit': 0}``.
    """
    options: dict[str, Any] = {}
    for item in filter(None, (part.strip() for part in text.split(','))):
        name, equals, value = item.partition('=')
        name, value = name.strip(), value.strip()
        if not equals or not name.isidentifier():
            raise InvalidParameter('can.options', f'expected name=value, got {item!r}')
        options[name] = _option_value(value)
    return options


def _option_value(text: str) -> bool | int | float | str:
    if text.lower() in ('true', 'false'):
        return text.lower() == 'true'
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


# Interfaces that filter in the kernel and still deliver error frames.
_KERNEL_FILTERS = ('socketcan',)


def receive_filters(interface: str,
                    can_ids: Iterable[int]) -> list[dict[str, Any]] | None:
    """
    Return the python-can receive filters for ``can_ids`` on ``interface``, or None.

    Only SocketCAN gets them: it filters in the kernel and delivers error
    frames past the filters. Elsewhere python-can filters in Python, which
    costs as much as the driver's own check of the id and drops error
    frames, so the driver takes every frame and sorts them itself.
    """
    can_ids = tuple(can_ids)
    if interface not in _KERNEL_FILTERS or not can_ids:
        return None
    return [{'can_id': can_id, 'can_mask': 0x7FF, 'extended': False} for can_id in can_ids]


def _arguments(channel: str, bitrate: int, options: BusOptions | None) -> dict[str, Any]:
    arguments = dict(options or {}, channel=channel)
    if bitrate:
        arguments['bitrate'] = bitrate
    return arguments


def _options_text(options: BusOptions | None) -> str:
    return ','.join(f'{name}={value}' for name, value in (options or {}).items()) or 'none'


def check_bus_settings(interface: str, channel: str, bitrate: int = 0,
                       options: BusOptions | None = None) -> None:
    """
    Raise :class:`InvalidParameter` for bus settings that no retry can make work.

    An interface python-can does not know, or cannot load here, names
    ``can.interface``; options python-can refuses (a port out of range) or
    an interface's required argument missing from them name ``can.options``.
    Nothing is opened: what is left to fail is a bus that is not there (yet).
    """
    known = sorted(can.interfaces.VALID_INTERFACES)
    if interface not in known:
        raise InvalidParameter('can.interface', f'python-can has no interface {interface!r} '
                                                f'(it has {", ".join(known)})')
    arguments = _arguments(channel, bitrate, options)
    try:
        can.util.load_config(config=dict(arguments, interface=interface))
    except ValueError as error:  # python-can's own checks of the arguments
        raise InvalidParameter('can.options', f'python-can refuses the options '
                                              f'{_options_text(options)}: {error}') from None
    module_name, class_name = can.interfaces.BACKENDS[interface]
    try:
        bus_class = getattr(importlib.import_module(module_name), class_name)
    except Exception as error:  # a missing vendor library, another platform's module
        raise InvalidParameter('can.interface', f'python-can cannot load its {interface} '
                                                f'interface here: {error}') from None
    parameters = list(inspect.signature(bus_class.__init__).parameters.values())[1:]
    missing = [p.name for p in parameters if p.default is p.empty and p.name not in arguments
               and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    if missing:
        raise InvalidParameter('can.options', f'the {interface} interface needs '
                                              f'{" and ".join(missing)} (name=value)')


def open_bus(interface: str, channel: str, bitrate: int = 0, options: BusOptions | None = None,
             can_ids: Sequence[int] = ()) -> can.BusABC:
    """
    Open a python-can bus for ``can_ids`` (11-bit), filtered where the kernel does it.

    ``bitrate`` 0 leaves the bit rate as the interface has it (SocketCAN
    sets it with ``ip link``). Raises :class:`InvalidParameter` for
    settings python-can refuses (see :func:`check_bus_settings`; its
    ``TypeError`` or ``ValueError`` when opening too), and ``can.CanError``
    or ``OSError`` when the bus cannot be opened now.
    """
    check_bus_settings(interface, channel, bitrate, options)
    arguments = _arguments(channel, bitrate, options)
    filters = receive_filters(interface, can_ids)
    try:
        if interface == 'socketcand':
            return SocketcandBus(can_filters=filters, **arguments)
        return can.Bus(interface=interface, can_filters=filters, **arguments)
    except (TypeError, ValueError) as error:  # the interface's own refusal of an argument
        raise InvalidParameter('can.options', f'the {interface} interface refuses the options '
                                              f'{_options_text(options)}: {error}') from None


class SocketcandBus(SocketCanDaemonBus):
    """
    python-can's socketcand bus, on which a server that went away is an error.

    python-can's own (4.6) takes the end of the TCP stream for a quiet bus:
    ``recv`` returns None at once, forever, and a reader calling it spins
    on a core. Here the end of the stream raises, as an unplugged adapter
    does elsewhere, so that the driver closes the bus and reopens it with
    back-off. And a server that is not there is one quick refusal:
    python-can retries a refused connection for 10 s, in a busy loop, with a
    warning each time.
    """

    def __init__(self, channel: str, host: str, port: int, connect_timeout: float = 2.0,
                 **kwargs: Any) -> None:
        try:
            socket.create_connection((host, port), timeout=connect_timeout).close()
        except OSError as error:
            raise can.CanInitializationError(f'no socketcand server at {host}:{port} '
                                             f'({error})') from None
        self._address = f'{host}:{port}'
        super().__init__(channel, host, port, **kwargs)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        message, filtered = super()._recv_internal(timeout)
        if message is None and self._stream_ended():
            raise can.CanOperationError(f'the socketcand server {self._address} closed '
                                        'the connection')
        return message, filtered

    def _stream_ended(self) -> bool:
        # python-can keeps its socket private: the name it mangles to.
        connection = self._SocketCanDaemonBus__socket  # type: ignore[attr-defined]
        try:
            return bool(connection.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b'')
        except BlockingIOError:
            return False  # open, nothing waiting: a quiet bus
        except OSError:
            return True  # reset, or closed under us


class BusReader:
    """
    Receives frames on a thread of its own until stopped or the bus fails.

    ``on_frames(messages)`` is called with every frame, error frames
    included, in order: one at a time while the callback keeps up, and
    all that queued up meanwhile (up to :data:`MAX_BATCH`) when it falls
    behind, so that a slow callback can catch up instead of letting the
    receive queue overflow. ``on_failure(error)`` is called once, from
    the reader thread, when the bus raises. An exception in
    ``on_frames`` is the callback's bug, not the bus's: it is passed to
    ``on_failure`` too, and ends reading.
    """

    def __init__(self, bus: BusLike, on_frames: Callable[[list[can.Message]], None],
                 on_failure: Callable[[Exception], None], name: str = 'can-reader') -> None:
        self.bus = bus
        self._on_frames = on_frames
        self._on_failure = on_failure
        self._stopped = threading.Event()
        self.failed: Exception | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stopped.is_set():
            try:
                message = self.bus.recv(RECEIVE_TIMEOUT)
                if message is None:
                    continue
                batch = [message]
                while len(batch) < MAX_BATCH:
                    message = self.bus.recv(0.0)
                    if message is None:
                        break
                    batch.append(message)
            except Exception as error:  # any interface's failure: can.CanError, OSError, ...
                self._fail(error)
                return
            try:
                self._on_frames(batch)
            except Exception as error:
                self._fail(error)
                return

    def _fail(self, error: Exception) -> None:
        if self._stopped.is_set():
            return  # the bus was shut down under us on purpose
        self.failed = error
        self._on_failure(error)

    def stop(self, timeout: float = 2.0) -> None:
        """Stop reading and wait for the thread (not from the thread itself)."""
        self._stopped.set()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        """Return whether the reader thread still runs."""
        return self._thread.is_alive()


class Backoff:
    """Delays between attempts to open a bus: doubling from ``initial`` up to ``maximum``."""

    def __init__(self, initial: float = REOPEN_FIRST, maximum: float = REOPEN_CEILING):
        self.initial = initial
        self.maximum = maximum
        self.reset()

    def reset(self) -> None:
        """Start again from ``initial`` (the bus opened)."""
        self._next = self.initial

    def next_delay(self) -> float:
        """Return the delay (s) before the next attempt, and lengthen the one after."""
        delay = self._next
        self._next = min(self._next * 2.0, self.maximum)
        return delay
