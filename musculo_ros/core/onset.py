"""
Where a run starts in a stream of joint states, free of ROS.

- :func:`shows_tensions`: whether a joint state's effort is the torque of
  given tensions, the one rule for "the rig took this command";
- :class:`OnsetDetector`: the first joint state that shows a command
  applied (a replay of recent samples covers a command heard after the
  rig took it), or, on a rig without effort, the departure of a release;
  and whether the step itself was witnessed;
- :func:`release_instant`: when a link held at rest was let go, from the
  samples of its departure and a model of the motion from rest;
- :func:`missing_samples`: how many joint states a gap in the stamps lost;
- :func:`resolution_warning`: a band too narrow for the encoder's counts.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass
import math
from typing import Callable, Sequence

from musculo_ros.core.model import joint_torque, RigGeometry
from musculo_ros.core.node_parameters import MONITOR_DEFAULTS
from musculo_ros.core.vocabulary import SettlingFrom
import numpy as np
import numpy.typing as npt
from scipy.optimize import minimize_scalar

# Joint states kept to replay when a command is heard after the rig took it
# (5 s of a 1 kHz rig: DDS may deliver the setpoint to the monitor that late
# on a loaded machine).
RECENT_SAMPLES = 5000
# The sample period is the median interval of this many recent samples; a step
# is witnessed when no more than _GAP periods separate its two sides.
_PERIOD_SAMPLES = 21
_GAP = 2.0
# Between two consecutive stamps, a gap of more than this many sample periods is
# samples missing from the stream: a late stamp is no loss, a gap of two periods is one.
MISSING_GAP = 1.5
# Two readings one count apart differ by the resolution up to rounding of
# their scaling (a few ULP of the angle): "within one count" allows that.
_COUNT_SLACK = 1e-6
# Samples after the crossing that release_instant fits too: the motion there
# tells the release instant best (the displacement is largest).
FIT_TAIL = 10
# Grid of release_bracket: the bracket is wider than needed by at most a
# 1/(BRACKET_POINTS - 1) share of the crossing's delay.
BRACKET_POINTS = 2001
# A band narrower than this many counts holds too few count levels to settle in.
COUNTS_IN_BAND = 3
# The resolution (rad) of readings that are exact: the departure is the very same reading.
EXACT = 0.0


@dataclass(frozen=True)
class JointSample:
    """One joint state: stamp (s), angle (rad), velocity (rad/s), effort (N m or None)."""

    t: float
    theta: float
    omega: float
    effort: float | None = None


@dataclass(frozen=True)
class Onset:
    """
    The joint state a run starts at, and how it was seen.

    ``replay`` holds the samples after it up to the one that revealed it:
    for a release, from the departure to the threshold crossing; empty
    for a command, which its own first sample shows.
    """

    sample: JointSample
    settling_from: SettlingFrom
    replay: tuple[JointSample, ...] = ()
    held: JointSample | None = None  # a release: the sample the link was held at

    @property
    def witnessed(self) -> bool:
        """Whether the step was seen: the sample before showed the old tensions, or the hold."""
        return self.settling_from in (SettlingFrom.COMMAND, SettlingFrom.RELEASE)


def shows_tensions(geometry: RigGeometry, theta: npt.ArrayLike, effort: npt.ArrayLike,
                   tensions: Sequence[npt.ArrayLike] | npt.NDArray[np.float64],
                   tolerance: float) -> npt.NDArray[np.bool_]:
    """
    Return where ``effort`` (N m) is the torque of any of ``tensions`` at ``theta``.

    True where |effort + <J(theta), F>| <= ``tolerance`` for some F of
    ``tensions`` (a sequence of (F1, F2) in N). An effort of NaN (none
    reported) shows no tensions. Vectorised over ``theta`` and ``effort``.
    """
    theta = np.asarray(theta, dtype=float)
    effort = np.asarray(effort, dtype=float)
    shows = np.zeros(np.broadcast(theta, effort).shape, dtype=bool)
    for forces in tensions:
        # NaN compares False: an effort-less sample never shows tensions.
        shows |= np.abs(effort - joint_torque(geometry, theta, forces)) <= tolerance
    return shows


def missing_samples(gap: float, period: float) -> int:
    """
    Return how many samples are missing in a ``gap`` (s) between two consecutive stamps.

    None when the gap is at most MISSING_GAP sample periods (``period`` s;
    inf or NaN, unknown: none); else the whole periods in the gap less
    one, and at least one.
    """
    if not gap > MISSING_GAP * period:  # NaN and inf compare False: nothing known lost
        return 0
    return max(1, round(gap / period) - 1)


def within_counts(theta: npt.ArrayLike, reference: float,
                  resolution: float) -> npt.NDArray[np.bool_]:
    """Return where ``theta`` reads within one count (``resolution`` rad) of ``reference``."""
    return np.abs(np.asarray(theta, dtype=float) - reference) <= resolution * (1.0 + _COUNT_SLACK)


class OnsetDetector:
    """
    Finds where a command took effect in a stream of joint states.

    A joint state shows the command applied when its effort equals
    -<J(theta), F> of the commanded F within ``effort_tolerance``
    (:func:`shows_tensions`). The onset is witnessed (timed from the
    command) when the sample before it showed other tensions and no more
    than two sample periods lie between them; otherwise samples were
    lost at the step, or the stream began loaded.

    A rig that reports no effort (an encoder: the tensions are hanging
    weights) cannot show the command. Its link is held while the weights
    are hung and then released. The angle it is held at is that of the
    first sample the detector sees armed (the first after the command, or
    the last before it when recent samples are replayed); the release shows when a sample is
    more than ``release_threshold`` rad from it (the crossing). The
    onset is the departure: the last sample before the crossing within
    ``resolution`` rad (one encoder count; 0: the very same reading) of
    the held angle. Without one among the recent samples, the onset is
    the crossing, after lost samples.
    """

    def __init__(self, effort_tolerance: float,
                 release_threshold: float = MONITOR_DEFAULTS['release_threshold'],
                 resolution: float = EXACT, capacity: int = RECENT_SAMPLES) -> None:
        self.effort_tolerance = effort_tolerance
        self.release_threshold = release_threshold
        self.resolution = resolution
        self._recent: collections.deque[JointSample] = collections.deque(maxlen=capacity)
        self._geometry: RigGeometry | None = None
        self._armed: list[npt.NDArray[np.float64]] = []  # one F, or the setpoints of a ramp
        self._last_before: float | None = None  # stamp of the last sample showing other F
        self._held: JointSample | None = None  # the first sample of an encoder after arming
        self.onset: Onset | None = None
        self.rearm()

    def clear(self) -> None:
        """Forget the recent samples (the stream restarted)."""
        self._recent.clear()

    def record(self, sample: JointSample) -> None:
        """Keep ``sample`` among the recent ones, to replay for a later command."""
        self._recent.append(sample)

    def arm(self, geometry: RigGeometry, tensions: npt.ArrayLike) -> list[JointSample]:
        """
        Look for the onset of ``tensions`` from now on; return the samples to replay.

        The rig may have taken the command a few samples before the monitor
        heard it (both hear the same setpoint): the replay starts at the
        last recent sample that still showed other tensions.
        """
        self._geometry = geometry
        self._armed = [np.array(tensions, dtype=float)]
        self.rearm()
        return self._replay()

    def widen(self, tensions: npt.ArrayLike) -> list[JointSample]:
        """
        Count ``tensions`` too as the command (the next setpoint of a ramp).

        Before the onset, return the samples to replay: the rig may have
        taken this setpoint, and never shown the earlier ones, before the
        monitor heard it. After the onset there is nothing to replay.
        """
        if self.onset is not None:
            return []
        self._armed.append(np.array(tensions, dtype=float))
        self._last_before = None
        return self._replay()

    def _replay(self) -> list[JointSample]:
        recent = list(self._recent)
        if not recent or self._geometry is None:
            return []
        theta = np.array([sample.theta for sample in recent])
        effort = np.array([np.nan if sample.effort is None else sample.effort
                           for sample in recent])
        shows = shows_tensions(self._geometry, theta, effort, self._armed,
                               self.effort_tolerance)
        # Samples without effort are never "before": they show nothing at all.
        before = np.flatnonzero(~shows & np.isfinite(effort))
        return recent[before[-1]:] if len(before) else recent[-1:]

    def rearm(self) -> None:
        """Look for the onset of the same tensions again (a new run of one command)."""
        self._last_before = None
        self._held = None
        self.onset = None

    def observe(self, sample: JointSample) -> Onset | None:
        """Take one sample; return the :class:`Onset` if this is it, else None."""
        if self.onset is not None or not self._armed:
            return None
        if sample.effort is None:
            return self._observe_release(sample)
        if math.isfinite(sample.effort) and not self.applied(sample):
            self._last_before = sample.t
            return None
        if self._last_before is None:
            origin = SettlingFrom.FIRST_SAMPLE
        elif sample.t - self._last_before <= _GAP * self.sample_period():
            origin = SettlingFrom.COMMAND
        else:
            origin = SettlingFrom.AFTER_LOSS
        self.onset = Onset(sample, origin)
        return self.onset

    def _observe_release(self, crossing: JointSample) -> Onset | None:
        if self._held is None:
            self._held = crossing
        held = self._held.theta
        if abs(crossing.theta - held) <= self.release_threshold:
            return None
        # Back from the crossing, no further than the held sample, to the departure.
        recent = list(self._recent)
        end = next((k for k in range(len(recent) - 1, -1, -1) if recent[k] is crossing),
                   len(recent))
        start = next((k for k in range(end - 1, -1, -1) if recent[k] is self._held), 0)
        near = within_counts([s.theta for s in recent[start:end]], held, self.resolution)
        departures = np.flatnonzero(near)
        if not len(departures):
            self.onset = Onset(crossing, SettlingFrom.AFTER_LOSS)
            return self.onset
        departure = start + int(departures[-1])
        self.onset = Onset(recent[departure], SettlingFrom.RELEASE,
                           tuple(recent[departure + 1:end]) + (crossing,), self._held)
        return self.onset

    def applied(self, sample: JointSample) -> bool:
        """Return whether ``sample``'s effort shows the armed tensions (any of them)."""
        if self._geometry is None:
            return False  # not armed yet
        return bool(shows_tensions(self._geometry, sample.theta,
                                   np.nan if sample.effort is None else sample.effort,
                                   self._armed, self.effort_tolerance))

    def sample_period(self) -> float:
        """Return the median interval of the recent samples' stamps (s), inf if unknown."""
        times = [sample.t for sample in list(self._recent)[-_PERIOD_SAMPLES:]]
        intervals = np.diff(times)
        intervals = intervals[intervals > 0.0]
        return float(np.median(intervals)) if len(intervals) else math.inf


# --------------------------------------------------------------------------
# The release instant, and what the resolution does to the band
# --------------------------------------------------------------------------

def mid_count(reading: npt.ArrayLike, resolution: float,
              direction: int = 1) -> npt.NDArray[np.float64]:
    """
    Return the middle of the count an encoder reading stands for (rad).

    The encoder quantises down (``sim_encoder.counts_of``: q floor of
    direction x theta / q), so a reading stands for angles from it up to
    one count on in its ``direction``: the middle is q/2 that way.
    """
    return np.asarray(reading, dtype=float) + 0.5 * direction * resolution


def release_bracket(t: npt.ArrayLike, departure: int, crossing: int, resolution: float,
                    theta_from_rest: Callable[[float, npt.NDArray[np.float64]],
                                              npt.ArrayLike]) -> tuple[float, float]:
    """
    Return the interval (s) the release lies in, from the departure and the model.

    The departure reads within one count of the held reading, so the
    link had moved less than two counts (``resolution`` rad each) there,
    which takes the model (``theta_from_rest``, see
    :func:`release_instant`) a time D2 from rest: the release came no
    earlier than D2 before the departure. The next sample reads more
    than a count away: the link was moving by then. D2 is found on a
    grid of BRACKET_POINTS over the departure to the crossing, rounded
    up.
    """
    t = np.asarray(t, dtype=float)
    start = float(t[departure])
    times = np.linspace(start, float(t[crossing]), BRACKET_POINTS)
    moved = np.abs(np.asarray(theta_from_rest(start, times), dtype=float)
                   - float(np.asarray(theta_from_rest(start, times[:1]))[0]))
    beyond = np.flatnonzero(moved >= 2.0 * resolution)
    two_counts = times[beyond[0]] - start if len(beyond) else times[-1] - start
    return start - float(two_counts), float(t[min(departure + 1, len(t) - 1)])


def release_instant(t: npt.ArrayLike, theta: npt.ArrayLike, departure: int, crossing: int,
                    resolution: float,
                    theta_from_rest: Callable[[float, npt.NDArray[np.float64]],
                                              npt.ArrayLike],
                    direction: int = 1) -> float:
    """
    Return the release instant (s) that best fits the departure's samples.

    ``t`` and ``theta`` are the stamps (s) and readings (rad) of the
    joint states, ``departure`` and ``crossing`` the indices of the
    departure and the threshold crossing (:class:`OnsetDetector`);
    ``resolution`` is one count (rad) and ``direction`` the encoder's.
    ``theta_from_rest(t_release, times)`` is the model's angle at
    ``times`` for a link let go at rest at ``t_release`` from the middle
    of the held reading's count (:func:`mid_count`), at rest there
    before. The instant minimises the squared difference between the
    model and the readings' mid-counts over the samples from the
    departure to FIT_TAIL after the crossing, inside
    :func:`release_bracket`. Only this one time is fitted: the model's
    inertia and viscosity stay as given.
    """
    t = np.asarray(t, dtype=float)
    theta = np.asarray(theta, dtype=float)
    window = slice(departure, min(crossing + FIT_TAIL + 1, len(t)))
    times, observed = t[window], mid_count(theta[window], resolution, direction)

    def cost(t_release: float) -> float:
        residual = observed - np.asarray(theta_from_rest(t_release, times), dtype=float)
        return float(residual @ residual)

    lo, hi = release_bracket(t, departure, crossing, resolution, theta_from_rest)
    return float(minimize_scalar(cost, bounds=(lo, hi), method='bounded',
                                 options={'xatol': 1e-7}).x)


def resolution_warning(tolerance: float, resolution: float) -> str | None:
    """
    Return a warning when ``tolerance`` (rad) is under COUNTS_IN_BAND counts, else None.

    The readings are whole counts of ``resolution`` rad, quantised down:
    at rest the reading is up to one count below the angle, and a link
    coming from below enters the band up to one count late. With few
    counts in the band, that is a large share of the settling time.
    """
    if resolution <= 0.0 or tolerance >= COUNTS_IN_BAND * resolution:
        return None
    return (f'tolerance = {tolerance:.3g} rad is {tolerance / resolution:.2f} encoder counts '
            f'of {resolution:.3g} rad (under {COUNTS_IN_BAND}): the reading rests up to a '
            'count below the angle and enters the band up to a count late, so the settling '
            'time depends on where the counts fall')
