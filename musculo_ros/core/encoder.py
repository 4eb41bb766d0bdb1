"""
From encoder counts to a joint state, and what the driver watches: no ROS, no CAN.

:class:`EncoderScaling` turns a raw counter value into a joint angle
(direction, counts per revolution, zero offset, unwrapping across the
counter's wrap value); :class:`VelocityEstimator` differentiates the angle
over the frames' receive times through a first-order low-pass filter;
:class:`FrameWatch` keeps the counts, rates and ages that
``/diagnostics`` reports and decides the driver's :class:`LinkState`.
"""

from dataclasses import dataclass
import enum
import math

from musculo_ros.core.errors import InvalidParameter


@dataclass(frozen=True)
class EncoderScaling:
    """
    The map from counts to radians: theta = direction * 2 pi * counts / cpr + zero_offset.

    ``range_counts`` is the counter's wrap value (0: it never wraps); a
    raw value is unwrapped by :class:`Unwrapper` before it is scaled.
    """

    counts_per_revolution: int
    direction: int = 1
    zero_offset: float = 0.0
    range_counts: int = 0

    def __post_init__(self) -> None:
        if self.counts_per_revolution <= 0:
            raise InvalidParameter('encoder.counts_per_revolution', 'must be positive, got '
                                   f'{self.counts_per_revolution}')
        if self.direction not in (1, -1):
            raise InvalidParameter('encoder.direction', f'must be +1 or -1, got {self.direction}')
        if self.range_counts < 0 or self.range_counts == 1:
            raise InvalidParameter('encoder.range_counts', 'must be 0 (no wrap) or at least 2, '
                                   f'got {self.range_counts}')

    def angle(self, counts: float) -> float:
        """Return the joint angle, in rad, of an unwrapped count."""
        return self.direction * 2.0 * math.pi * counts / self.counts_per_revolution \
            + self.zero_offset

    def offset_for(self, counts: float, reference: float) -> float:
        """Return the zero offset (rad) that makes ``counts`` read ``reference`` rad."""
        return reference - self.direction * 2.0 * math.pi * counts / self.counts_per_revolution


class Unwrapper:
    """
    Follows a counter across its wrap value.

    Between two frames the counter is taken to have moved by less than
    half its range, the shorter way round: at 16 bits and 16384 counts
    per revolution that is two revolutions between frames.
    """

    def __init__(self, range_counts: int, centred: bool = False) -> None:
        # centred: the first value is taken in [-range/2, range/2), as for a
        # U32 position field whose wrap is that of the field, not the encoder's.
        self.range_counts = range_counts
        self.centred = centred
        # Counter values are numbers, not only ints: a DBC signal may be scaled.
        self._last_raw: float | None = None
        self._unwrapped: float = 0

    def reset(self) -> None:
        """Start again from the next value (the encoder rebooted)."""
        self._last_raw = None

    def __call__(self, raw: float) -> float:
        """Take one raw counter value; return the unwrapped count."""
        if self.range_counts == 0:
            return raw
        if self._last_raw is None:
            half = self.range_counts // 2
            self._unwrapped = raw - self.range_counts if self.centred and raw >= half else raw
        else:
            half = self.range_counts // 2
            step = (raw - self._last_raw + half) % self.range_counts - half
            self._unwrapped += step
        self._last_raw = raw
        return self._unwrapped


class VelocityEstimator:
    """
    Velocity from position differences over receive times, low-pass filtered.

    Each difference quotient (rad/s) passes a first-order filter of
    cut-off ``cutoff`` Hz, discretised exactly for the interval between
    the two frames (alpha = 1 - exp(-2 pi f dt)), so that jitter in the
    receive times does not change its bandwidth. ``cutoff`` 0 gives the
    raw differences. Two frames with the same receive time change
    nothing.
    """

    def __init__(self, cutoff: float) -> None:
        if cutoff < 0.0:
            raise InvalidParameter('encoder.velocity_cutoff', f'must be >= 0, got {cutoff}')
        self.cutoff = cutoff
        self.reset()

    def reset(self) -> None:
        self._last: tuple[float, float] | None = None  # (time s, angle rad)
        self.velocity = 0.0

    def shift(self, offset: float) -> None:
        """Move the last angle by ``offset`` rad (the zero moved): no jump in the velocity."""
        if self._last is not None:
            self._last = (self._last[0], self._last[1] + offset)

    def __call__(self, t: float, theta: float) -> float:
        """Take the angle ``theta`` (rad) received at ``t`` (s); return the velocity."""
        if self._last is not None:
            dt = t - self._last[0]
            if dt <= 0.0:
                return self.velocity
            quotient = (theta - self._last[1]) / dt
            if self.cutoff == 0.0:
                self.velocity = quotient
            else:
                alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff * dt)
                self.velocity += alpha * (quotient - self.velocity)
        self._last = (t, theta)
        return self.velocity


class LinkState(str, enum.Enum):
    """What the driver knows of its encoder; the value is what ``/diagnostics`` says."""

    WAITING = 'waiting for frames'
    OK = 'ok'
    TIMEOUT = 'timeout'
    BUS_DOWN = 'bus down'

    def __str__(self) -> str:
        return self.value


# Frame rates are measured over this window (s).
RATE_WINDOW = 1.0


class FrameWatch:
    """
    The driver's counters and its verdict on the link.

    Times are the caller's steady clock (s). A link is ``TIMEOUT`` once no
    frame has been decoded for ``timeout`` s, and ``BUS_DOWN`` while the bus
    is away. A joint state goes out only for a frame just decoded, so a
    stale angle is never republished.
    """

    def __init__(self, timeout: float) -> None:
        self.timeout = timeout
        self.frames_decoded = 0
        self.malformed_frames = 0
        self.unexpected_frames = 0
        self.bus_errors = 0
        self.reconnects = 0
        self.reboots = 0
        self.bus_up = False
        self._last_frame: float | None = None
        self._window_start: float | None = None
        self._window_count = 0
        self.frame_rate = 0.0

    def decoded(self, now: float) -> None:
        """Count one decoded position frame received at ``now``."""
        self.frames_decoded += 1
        self._last_frame = now
        if self._window_start is None:
            self._window_start = now
        self._window_count += 1
        if now - self._window_start >= RATE_WINDOW:
            self.frame_rate = self._window_count / (now - self._window_start)
            self._window_start, self._window_count = now, 0

    def age(self, now: float) -> float:
        """Return the seconds since the last decoded frame (inf before the first)."""
        return math.inf if self._last_frame is None else now - self._last_frame

    def state(self, now: float) -> LinkState:
        """Return the :class:`LinkState` at ``now``."""
        if not self.bus_up:
            return LinkState.BUS_DOWN
        if self._last_frame is None:
            return LinkState.WAITING
        if self.age(now) > self.timeout:
            return LinkState.TIMEOUT
        return LinkState.OK

    def rate(self, now: float) -> float:
        """Return the frame rate of the last window in Hz, 0 once the frames stopped."""
        return 0.0 if self.age(now) > max(self.timeout, RATE_WINDOW) else self.frame_rate
