"""
The python-can side: a bus from parameters, and a reader thread that notices its loss.

:func:`open_bus` builds any python-can interface (socketcan, pcan,
kvaser, slcan, virtual, udp_multicast, ...) from ``can.interface``,
``can.channel``, ``can.bitrate`` and ``can.options``, with receive
filters for the ids a protocol needs where the kernel applies them
(SocketCAN; see :func:`receive_filters`). :class:`BusReader` receives on
its own thread and hands each frame to a callback; when the bus raises
(an adapter unplugged, an interface taken down) it reports the error
once and stops, so that its owner can close the bus and reopen it.
python-can's ``Notifier`` would keep calling a dead bus instead.
:class:`Backoff` spaces the attempts to open it again.
"""

import threading

import can
from musculo_ros.core.errors import InvalidParameter

# How long one receive blocks (s): the reader checks for a stop this often.
RECEIVE_TIMEOUT = 0.1
# Most frames taken off the bus at once, before they are handed on.
MAX_BATCH = 256
# The first wait before reopening a bus that went away, and the longest (s):
# quick after a glitch, and no busier than this while an adapter stays unplugged.
REOPEN_FIRST = 0.1
REOPEN_CEILING = 5.0


def bus_options(text):
    """
    Parse ``can.options``: ``"name=value"`` pairs separated by commas.

    Integers, floats and true/false become numbers and booleans; the rest
    stays text. ``"port=43113,hop_limit=0"`` gives ``{'port': 43113, 'hop_limit': 0}``.
    """
    options = {}
    for item in filter(None, (part.strip() for part in text.split(','))):
        name, equals, value = item.partition('=')
        name, value = name.strip(), value.strip()
        if not equals or not name.isidentifier():
            raise InvalidParameter('can.options', f'expected name=value, got {item!r}')
        options[name] = _option_value(value)
    return options


def _option_value(text):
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


def receive_filters(interface, can_ids):
    """
    Return the python-can receive filters for ``can_ids`` on ``interface``, or None.

    Only SocketCAN gets them: it filters in the kernel and delivers error
    frames past the filters. Elsewhere python-can filters in Python, which
    costs as much as the driver's own check of the id and drops error
    frames, so the driver takes every frame and sorts them itself.
    """
    if interface not in _KERNEL_FILTERS or not can_ids:
        return None
    return [{'can_id': can_id, 'can_mask': 0x7FF, 'extended': False} for can_id in can_ids]


def open_bus(interface, channel, bitrate=0, options=None, can_ids=()):
    """
    Open a python-can bus for ``can_ids`` (11-bit), filtered where the kernel does it.

    ``bitrate`` 0 leaves the bit rate as the interface has it (SocketCAN
    sets it with ``ip link``). Raises ``can.CanError`` (or ``OSError``)
    when the bus cannot be opened.
    """
    arguments = dict(options or {})
    if bitrate:
        arguments['bitrate'] = bitrate
    return can.Bus(interface=interface, channel=channel,
                   can_filters=receive_filters(interface, can_ids), **arguments)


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

    def __init__(self, bus, on_frames, on_failure, name='can-reader'):
        self.bus = bus
        self._on_frames = on_frames
        self._on_failure = on_failure
        self._stopped = threading.Event()
        self.failed = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self):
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

    def _fail(self, error):
        if self._stopped.is_set():
            return  # the bus was shut down under us on purpose
        self.failed = error
        self._on_failure(error)

    def stop(self, timeout=2.0):
        """Stop reading and wait for the thread (not from the thread itself)."""
        self._stopped.set()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    @property
    def alive(self):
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
