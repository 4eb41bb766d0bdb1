"""
sim_rig's scheduler: which joint states each wake-up publishes, and when to wake.

The simulator publishes on a grid of ``rate`` samples per simulated second;
waking once per sample costs rclpy far more than the sample itself, so the
node wakes at most ``wake_rate`` times a wall second and publishes a burst
(:func:`wake_plan`). A change (a setpoint, the release) wakes it too: the
first sample that shows the change goes out when it is due, not at the
next wake-up of the bursts (:class:`SampleGrid`), so that bursts cost no
latency.
"""

import math
from typing import cast

from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import SPECS

# Most joint states one wake-up of sim_rig may publish at once: half of what the
# /joint_states queue keeps (nodes.topics.JOINT_STATE_DEPTH), so that a burst
# leaves a subscriber the other half for the time it is busy elsewhere.
MAX_BURST = 500
# The fastest wake_rate its spec allows (Hz).
_MOST_WAKE_RATE = cast(float, SPECS['wake_rate'].maximum)


def wake_plan(rate: float, real_time_factor: float, wake_rate: float) -> tuple[int, float]:
    """
    Return ``(samples per wake-up, wake period in wall s)`` of sim_rig's timer.

    ``rate`` (Hz of simulated time) times ``real_time_factor`` is the
    number of samples due a wall second; the node wakes at most
    ``wake_rate`` times a wall second and then publishes whole bursts of
    the same number of samples, the fewest that keep to that bound (a
    sample rate below ``wake_rate``: one wake-up per sample). Raises
    :class:`InvalidParameter` naming ``wake_rate`` when a burst would
    exceed :data:`MAX_BURST`.
    """
    per_wall_second = rate * real_time_factor
    # The fewest whole samples per wake-up (1e-9: 1000 / 100 is 10, not 11).
    burst = max(1, math.ceil(per_wall_second / wake_rate - 1e-9))
    if burst > MAX_BURST:
        least = per_wall_second / MAX_BURST
        remedy = (f'use at least {least:g} Hz' if least <= _MOST_WAKE_RATE
                  else 'lower rate or real_time_factor')
        raise InvalidParameter('wake_rate', f'{wake_rate:g} Hz would publish {burst} joint states '
                                            f'a wake-up (rate x real_time_factor = '
                                            f'{per_wall_second:g} a wall second), more than '
                                            f'the {MAX_BURST} a burst may hold: {remedy}')
    return burst, burst / per_wall_second


class SampleGrid:
    """
    The samples of the grid k / ``rate`` of simulated time, each published once, in order.

    The owner publishes the samples of :meth:`due` in order and marks each
    with :meth:`sent`; it may stop early (out of time) and go on at its
    next wake-up. A change acting from simulated time t shows first in the
    sample at or after t (:meth:`first_showing`), due up to one sample
    period after the change arrived; :meth:`answer_wait` says when to wake
    to publish it. The stamps stay on the grid, never at a change's time.
    """

    def __init__(self, rate: float, real_time_factor: float) -> None:
        self.rate = rate
        self.real_time_factor = real_time_factor
        self.next_sample = 0  # the index of the next sample to publish

    def time_of(self, sample: int) -> float:
        """Return the simulated time (s) of sample number ``sample``."""
        return sample / self.rate

    def due(self, now: float) -> range:
        """
        Return the samples to publish at simulated time ``now``: those due and not yet sent.

        At most :data:`MAX_BURST` of them, so that a burst fits a subscriber's queue.
        """
        # 1e-9: a wake-up at the sample's time, rounded down, still publishes it.
        last = min(math.floor(now * self.rate + 1e-9), self.next_sample + MAX_BURST - 1)
        return range(self.next_sample, max(last + 1, self.next_sample))

    def sent(self, sample: int) -> None:
        """Mark ``sample`` published: the next due is the one after it."""
        if sample != self.next_sample:
            raise ValueError(f'sample {sample} published out of order: '
                             f'{self.next_sample} is next')
        self.next_sample += 1

    def lag(self, now: float) -> float:
        """Return the simulated s between ``now`` and the next sample to publish."""
        return now - self.time_of(self.next_sample)

    def first_showing(self, change_time: float) -> int:
        """
        Return the first sample that shows a change acting from ``change_time`` (s).

        The first at or after it (compared as the owner compares it:
        ``change_time <= time_of(sample)``), and never one already sent.
        """
        sample = max(self.next_sample, math.ceil(change_time * self.rate))
        while sample > self.next_sample and change_time <= self.time_of(sample - 1):
            sample -= 1
        while change_time > self.time_of(sample):
            sample += 1
        return sample

    def answer_wait(self, sample: int, now: float) -> float | None:
        """
        Return the wall s from simulated time ``now`` until ``sample`` is due.

        The owner wakes then to publish it (the first sample showing a
        change: :meth:`first_showing`). 0.0 when it is due already (the
        owner has not caught up), None once it has been sent: nothing to
        wake for.
        """
        if sample < self.next_sample:
            return None
        return max(0.0, (self.time_of(sample) - now) / self.real_time_factor)
