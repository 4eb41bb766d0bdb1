"""
What ``analyze_bag`` finds in one recorded run: :class:`BagAnalysis`, and its JSON.

:func:`musculo_ros.core.run_analysis.analyse_recording` makes it; the
figures, the table and the fit read it. A run from a release also has a
:class:`Release`: where the model starts. No ROS.
"""

from dataclasses import dataclass, field
import math
from typing import Any, Optional

from musculo_ros.core.config import Dynamics, RigConfig
from musculo_ros.core.fit import FitResult
from musculo_ros.core.integration import TensionSchedule
from musculo_ros.core.model import RigGeometry
from musculo_ros.core.observation import LiveVerdict, MonitorSettings, Replay
from musculo_ros.core.recorded_run import Recording
from musculo_ros.core.stability import Equilibrium, Interval, StabilityAnalysis
from musculo_ros.core.vocabulary import RestingPlace, RunState, SettlingFrom
import numpy as np


@dataclass(frozen=True)
class Release:
    """
    Where a released run really starts: at rest at the held count, at the release instant.

    ``instant`` is s from the run's start (the departure, ``t_start``),
    found by :func:`~musculo_ros.core.onset.release_instant`; ``angle`` the
    middle of the held reading's count (rad); ``crossing_delay`` the time
    (s) from the release to the first sample beyond ``release_threshold``;
    ``resolution`` one count (rad).
    """

    instant: float
    angle: float
    crossing_delay: float
    resolution: float

    def as_dict(self) -> dict[str, float]:
        return {'release_instant_s': self.instant, 'held_angle_rad': self.angle,
                'crossing_delay_s': self.crossing_delay, 'resolution_rad': self.resolution}


@dataclass
class BagAnalysis:
    """
    Everything measured of one recorded run, and what figures need to draw it.

    Times ``t`` and ``model_t`` run from the run's start (s); the stamp of
    that start is ``t_start``. NaN where a measure does not exist (a run
    that never settled has no settling time).
    """

    source: str
    storage: str
    joint_name: str
    params_source: str
    config: RigConfig  # of the analysis
    geometry: RigGeometry
    dynamics: Dynamics
    tensions: tuple[float, ...]  # N, the command's (final) tensions
    schedule: TensionSchedule  # s on the joint states' clock, N
    theta_d: float
    theta_d_source: str
    theta_min: float
    theta_max: float
    stability: StabilityAnalysis  # of theta_d under the tensions
    timed_from: SettlingFrom
    t_start: float
    theta_start: float
    omega_start: float
    t: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    final_error: float
    settling_time: float  # s, the monitor's: into its band for its window, from the onset
    step_settling_time: float  # s, into 2 % of the step for good (step_measures)
    step_band: float  # rad, that band
    overshoot: float
    overshoot_percent: float
    verdict: RunState
    at_rest: bool
    ended_at: RestingPlace
    consistent: bool
    prediction: str
    monitor: MonitorSettings
    model_t: np.ndarray
    model_theta: np.ndarray
    model_rms: float
    model_max: float
    recording: Recording
    replay: Optional[Replay] = None  # the monitor's core run over the recording
    live: Optional[LiveVerdict] = None  # what the live monitor said (its statuses), or None
    # Between live and replay: those the live monitor's own losses do not explain,
    # and those they do (observation.compare_live); joint states missing in the bag's run.
    live_differences: list[str] = field(default_factory=list)
    live_explained: list[str] = field(default_factory=list)
    live_explanation: Optional[str] = None
    joint_states_missed: int = 0
    fit: Optional[FitResult] = None
    notes: list[str] = field(default_factory=list)
    # (t s from the run's start, theta, omega) where the model met a joint limit
    # and its integration restarted
    model_crossings: tuple[tuple[float, float, float], ...] = ()
    release: Optional[Release] = None  # a run from a release: the model starts there, at rest

    @property
    def equilibria(self) -> list[Equilibrium]:
        return self.stability.equilibria

    @property
    def theorem_interval(self) -> Interval:
        return self.stability.theorem.interval

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0

    def as_dict(self) -> dict[str, Any]:
        """Return the summary as JSON-ready values, SI units in the keys."""
        stability = self.stability
        document = {
            'bag': self.source,
            'storage': self.storage,
            'joint_name': self.joint_name,
            'params': self.params_source,
            'theta_d_rad': self.theta_d,
            'theta_d_source': self.theta_d_source,
            'tensions_n': list(self.tensions),
            'tension_changes': [{'t_s': _json(float(at)), 'tensions_n': [float(x) for x in f]}
                                for at, f in zip(self.schedule.times, self.schedule.tensions)],
            'joint_range_rad': [self.theta_min, self.theta_max],
            'timed_from': self.timed_from.value,
            'run_start_stamp_s': self.t_start,
            'theta_start_rad': self.theta_start,
            'omega_start_rad_s': self.omega_start,
            'duration_s': self.duration,
            'samples': int(len(self.t)),
            'final_theta_rad': float(self.theta[-1]),
            'final_omega_rad_s': float(self.omega[-1]),
            'final_error_rad': self.final_error,
            'settling_time_s': _json(self.settling_time),
            'step_settling_time_s': _json(self.step_settling_time),
            'step_band_rad': self.step_band,
            'monitor_tolerance_rad': self.monitor.tolerance,
            'monitor_settle_window_s': self.monitor.settle_window,
            'overshoot_rad': self.overshoot,
            'overshoot_percent': _json(self.overshoot_percent),
            'verdict': self.verdict.value,
            'at_rest': self.at_rest,
            'ended_at': self.ended_at.value,
            'consistent': self.consistent,
            'prediction': self.prediction,
            'exact_verdict': stability.exact_verdict,
            'stiffness_n_m_per_rad': stability.stiffness,
            'theorem_holds': stability.theorem.holds,
            'theorem_interval_rad': _interval(stability.theorem.interval),
            'equilibria': [e.as_dict() for e in stability.equilibria],
            'basin_rad': _interval(stability.basin),
            'model': {
                'inertia_kg_m2': self.dynamics.inertia,
                'viscosity_n_m_s_per_rad': self.dynamics.viscosity,
                'rms_deviation_rad': self.model_rms,
                'max_deviation_rad': self.model_max,
                'limit_crossings_s': [t for t, _, _ in self.model_crossings],
                'start': None if self.release is None else self.release.as_dict(),
            },
            'live': None if self.live is None else self.live.as_dict(),
            'live_differences': list(self.live_differences),
            'live_explained': list(self.live_explained),
            'live_explanation': self.live_explanation,
            'joint_states_missed': self.joint_states_missed,
            'fit': None if self.fit is None else self.fit.as_dict(),
            'notes': list(self.notes),
        }
        return document


def _json(value: Optional[float]) -> Optional[float]:
    return None if value is None or not math.isfinite(value) else float(value)


def _interval(interval: Interval) -> Optional[list[float]]:
    return None if interval is None else [float(interval[0]), float(interval[1])]
