"""
Stability of the target angle theta_d: the paper's theorem and the exact criterion.

Two layers:

* The paper's sufficient condition (section 3): prop:ifp (positive
  tensions on Theta_0, ifpcond), lem:1 and lem:2 (f'' > 0 on Theta_ij,
  eq:lem41 and eq:lem42) and thm:sc. The paper writes the guaranteed set as
  ``union(Theta_ij) & Theta_0``, but the proof of thm:sc (section 4) needs
  f''(theta_d; i, j) > 0 for all four segments, so this module uses the
  intersection ``Theta_0 & Theta_11 & Theta_12 & Theta_21 & Theta_22`` and,
  to stay sound whatever the lemmas say, also checks f'' > 0 and the
  tensions directly at theta_d.
* The exact local criterion, which the paper does not state: with constant
  tensions F, theta_d is asymptotically stable iff P''(theta_d) > 0 (the
  linearisation ``I x'' + mu x' + P''(theta_d) x = 0`` with mu > 0), and
  unstable if P''(theta_d) < 0. Around it: every equilibrium of F in the
  joint range, the basin of theta_d bounded by the nearest potential
  barriers, and the set of theta_d where the exact criterion holds.

No ROS here: everything is plain numpy/scipy on a :class:`RigGeometry`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
import math
from typing import Any, Optional, TYPE_CHECKING

from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import (FloatArray, internal_force, potential, potential_slope,
                                    RigGeometry, SEGMENTS, stiffness, tensions_positive)
from musculo_ros.core.vocabulary import EquilibriumKind, ExactVerdict
import numpy as np
import numpy.typing as npt
from scipy.optimize import brentq

if TYPE_CHECKING:  # config imports this module (resolve_theta0): a name for the hints only
    from musculo_ros.core.config import RigConfig

# An open interval (lo, hi) of angles (rad); None where it is empty.
Interval = Optional[tuple[float, float]]

# Default theta0 sits this fraction inside the bound of theta01.
_THETA0_DEFAULT_FRACTION = 0.999
# Grid used to bracket roots and interval ends over the joint range.
_GRID_POINTS = 4001


# --------------------------------------------------------------------------
# The paper's sufficient condition
# --------------------------------------------------------------------------

def theta0_bound(geometry: RigGeometry) -> float:
    """Upper bound of theta0 in theta01: ``min(2 min(alpha_21, alpha_22) - pi, pi/4)``."""
    alpha = geometry.alphas()
    return float(min(2.0 * min(alpha[2], alpha[3]) - math.pi, math.pi / 4.0))


def resolve_theta0(geometry: RigGeometry, theta0: Optional[float] = None) -> float:
    """
    Return the theta0 to use: ``theta0`` checked against theta01, or the default.

    The default lies just inside the bound (0.999 of it); it is a free
    constant of the paper that only has to satisfy theta01.
    """
    bound = theta0_bound(geometry)
    if theta0 is None:
        return _THETA0_DEFAULT_FRACTION * bound
    if not (0.0 < theta0 < bound):
        raise InvalidParameter(
            'analysis.theta0',
            f'theta01 needs 0 < theta0 < min(2 min(alpha_21, alpha_22) - pi, pi/4) '
            f'= {bound:.6g} rad, got {theta0}')
    return float(theta0)


def positive_tension_interval(geometry: RigGeometry, theta0: float) -> tuple[float, float]:
    """Theta_0 of ifpcond (prop:ifp): ``(-theta0, pi - 2 max(alpha_11, alpha_12))``."""
    alpha = geometry.alphas()
    return (-theta0, float(math.pi - 2.0 * max(alpha[0], alpha[1])))


def lemma_interval(geometry: RigGeometry, segment: int, theta0: float) -> Interval:
    """
    Theta_ij of lem:1 (eq:lem41, i = 1) or lem:2 (eq:lem42, i = 2), or None.

    ``segment`` indexes SEGMENTS. Returns the open interval (lo, hi) on
    which the lemma guarantees f''(theta; i, j) > 0, or None where the
    lemma's case split gives nothing (lem:2 outside both of its cases) or
    the interval is empty.
    """
    i, _ = SEGMENTS[segment]
    a, b, c = (x[segment] for x in geometry.coefficients())
    alpha = geometry.alphas()[segment]
    radius = math.hypot(a, c)
    abs_b = abs(b)
    if i == 1:
        gamma = math.asin(abs_b / radius) if radius > abs_b else math.asin(radius / abs_b)
        lo = max(-theta0, 2.0 * (gamma - alpha))
        hi = min(math.pi, 2.0 * (math.pi - gamma - alpha))
    else:
        c_theta0 = radius * math.sin(-theta0 / 2.0 + alpha)
        if abs_b < min(radius, c_theta0):
            gamma = math.asin(abs_b / radius)
        elif abs_b > radius * max(radius / c_theta0, 1.0):
            gamma = math.asin(radius / abs_b)
        else:
            return None
        lo = -theta0
        hi = 2.0 * (math.pi - gamma - alpha)
    return (float(lo), float(hi)) if lo < hi else None


def intersect(intervals: Iterable[Interval]) -> Interval:
    """Intersection of open intervals (lo, hi); None if any is None or it is empty."""
    lo, hi = -math.inf, math.inf
    for interval in intervals:
        if interval is None:
            return None
        lo, hi = max(lo, interval[0]), min(hi, interval[1])
    return (lo, hi) if lo < hi else None


def theorem_interval(geometry: RigGeometry, theta0: float) -> Interval:
    """Return the set thm:sc guarantees, ``Theta_0 & Theta_11 & ... & Theta_22``."""
    pieces: list[Interval] = [positive_tension_interval(geometry, theta0)]
    pieces += [lemma_interval(geometry, k, theta0) for k in range(len(SEGMENTS))]
    return intersect(pieces)


def theorem_holds(geometry: RigGeometry, theta_d: npt.ArrayLike,
                  interval: Interval) -> npt.NDArray[np.bool_]:
    """
    Return the verdict of thm:sc, vectorised over ``theta_d``: booleans of its shape.

    True where theta_d lies in ``interval`` (:func:`theorem_interval`,
    None for empty) and, checked directly there, every f''(theta_d; i, j)
    > 0, dq2/dtheta > 0 and dq1/dtheta < 0 (prop:ifp's positive tensions).
    """
    theta_d = np.asarray(theta_d, dtype=float)
    if interval is None:
        return np.zeros(theta_d.shape, dtype=bool)
    _, slopes, curvatures = geometry.segment_length_derivatives(theta_d)
    dq1 = slopes[..., 0] + slopes[..., 1]
    dq2 = slopes[..., 2] + slopes[..., 3]
    return np.asarray((interval[0] < theta_d) & (theta_d < interval[1])
                      & np.all(curvatures > 0.0, axis=-1) & (dq2 > 0.0) & (dq1 < 0.0))


@dataclass
class TheoremCheck:
    """Every condition of thm:sc at one theta_d, with pass/fail."""

    theta_d: float
    theta0: float
    theta0_bound: float
    positive_tension_interval: tuple[float, float]
    positive_tension: bool
    lemma_intervals: list[Interval]
    lemma_holds: list[bool]
    interval: Interval
    curvature_at_target: list[float]
    lemma_counterexamples: list[str]
    holds: bool

    def as_dict(self) -> dict[str, Any]:
        return {
            'holds': self.holds,
            'interval': _interval_json(self.interval),
            'theta0': self.theta0,
            'theta0_bound': self.theta0_bound,
            'conditions': {
                'ifpcond': {'interval': _interval_json(self.positive_tension_interval),
                            'holds': self.positive_tension},
                **{f'lem{i}{j}': {'interval': _interval_json(interval), 'holds': ok,
                                  'f_second_derivative': curvature}
                   for (i, j), interval, ok, curvature in zip(
                       SEGMENTS, self.lemma_intervals, self.lemma_holds,
                       self.curvature_at_target)},
            },
            'lemma_counterexamples': self.lemma_counterexamples,
        }


def check_theorem(geometry: RigGeometry, theta_d: float,
                  theta0: Optional[float] = None) -> TheoremCheck:
    """
    Check thm:sc at ``theta_d``, soundly.

    ``holds`` is true only if theta_d lies in the intersection of the
    five intervals and, checked directly at theta_d, every
    f''(theta_d; i, j) > 0 and both tensions of v(theta_d) are positive.
    A segment whose lemma promised f'' > 0 where it is not is listed in
    ``lemma_counterexamples``.
    """
    theta0 = resolve_theta0(geometry, theta0)
    theta_0_interval = positive_tension_interval(geometry, theta0)
    lemma_intervals = [lemma_interval(geometry, k, theta0) for k in range(len(SEGMENTS))]
    in_interval = [_inside(theta_d, iv) for iv in lemma_intervals]
    curvatures = geometry.segment_length_derivatives(theta_d)[2]
    counterexamples = [f'{i}{j}' for (i, j), inside, curvature
                       in zip(SEGMENTS, in_interval, curvatures) if inside and curvature <= 0.0]
    interval = intersect([theta_0_interval] + lemma_intervals)
    return TheoremCheck(
        theta_d=float(theta_d), theta0=theta0, theta0_bound=theta0_bound(geometry),
        positive_tension_interval=theta_0_interval,
        positive_tension=_inside(theta_d, theta_0_interval),
        lemma_intervals=lemma_intervals, lemma_holds=in_interval, interval=interval,
        curvature_at_target=[float(x) for x in curvatures],
        lemma_counterexamples=counterexamples,
        holds=bool(theorem_holds(geometry, theta_d, interval)))


# --------------------------------------------------------------------------
# The exact criterion
# --------------------------------------------------------------------------

@dataclass
class Linearisation:
    """``I x'' + mu x' + K x = 0`` about an equilibrium with stiffness K = P''."""

    stiffness: float
    eigenvalues: tuple[complex, ...]
    damping_ratio: float
    natural_frequency: float
    time_constant: float

    def as_dict(self) -> dict[str, Any]:
        return {
            'stiffness': self.stiffness,
            'eigenvalues': [[z.real, z.imag] for z in self.eigenvalues],
            'damping_ratio': _finite_or_none(self.damping_ratio),
            'natural_frequency': _finite_or_none(self.natural_frequency),
            'time_constant': _finite_or_none(self.time_constant),
        }


def linearise(inertia: float, viscosity: float, stiffness_value: float) -> Linearisation:
    """
    Eigenvalues, damping ratio, natural frequency and time constant of the linearisation.

    ``time_constant`` is 1 / (slowest decay rate), NaN unless both
    eigenvalues lie in the open left half plane; ``damping_ratio`` and
    ``natural_frequency`` are NaN unless the stiffness is positive.
    """
    roots = tuple(sorted((complex(z) for z in np.roots([inertia, viscosity, stiffness_value])),
                         key=lambda z: (z.real, z.imag)))
    if stiffness_value > 0.0:
        natural = math.sqrt(stiffness_value / inertia)
        zeta = viscosity / (2.0 * math.sqrt(inertia * stiffness_value))
    else:
        natural = zeta = math.nan
    slowest = max(z.real for z in roots)
    tau = -1.0 / slowest if slowest < 0.0 else math.nan
    return Linearisation(float(stiffness_value), roots, zeta, natural, tau)


def verdict(stiffness_value: float, tensions: npt.ArrayLike,
            geometry: RigGeometry) -> ExactVerdict:
    """
    Return the :class:`ExactVerdict`: asymptotically stable if P'' > 0, unstable if < 0.

    Degenerate otherwise: "zero" is relative to the scale |F| L0 of the
    stiffness.
    """
    scale = 1e-12 * float(np.sum(np.abs(tensions))) * geometry.L0
    if stiffness_value > scale:
        return ExactVerdict.ASYMPTOTICALLY_STABLE
    if stiffness_value < -scale:
        return ExactVerdict.UNSTABLE
    return ExactVerdict.DEGENERATE


@dataclass
class Equilibrium:
    """A rest point of the penalised dynamics eq:peq for constant tensions."""

    theta: float
    stable: bool
    kind: EquilibriumKind  # interior (<J, F> = 0) or joint_limit (resting on the penalty)
    stiffness: float

    def as_dict(self) -> dict[str, Any]:
        return {'theta': self.theta, 'stable': self.stable, 'kind': self.kind.value,
                'stiffness': self.stiffness}


def equilibria(geometry: RigGeometry, tensions: npt.ArrayLike, theta_min: float, theta_max: float,
               penalty_epsilon: Optional[float] = None) -> list[Equilibrium]:
    """
    Every equilibrium of the tensions F in the joint range, with its stability.

    Interior ones are the roots of ``<J(theta), F> = 0`` in
    [theta_min, theta_max], stable where P'' > 0. Where F pushes the
    link into a joint limit and ``penalty_epsilon`` is given, the
    penalised equation eq:peq also rests against that limit, just beyond
    it; that rest point is returned with kind JOINT_LIMIT (always
    stable: the penalty stiffness 1/epsilon dominates).
    """
    tensions = np.asarray(tensions, dtype=float)
    if not np.any(tensions):
        return []  # a limp rig: every angle is at rest, none is an equilibrium of note

    def slope(theta: float) -> float:
        return float(potential_slope(geometry, theta, tensions))

    grid = np.linspace(theta_min, theta_max, _GRID_POINTS)
    values = potential_slope(geometry, grid, tensions)
    roots: list[float] = []
    for k in range(len(grid) - 1):
        if values[k] == 0.0:
            roots.append(float(grid[k]))
        elif values[k] * values[k + 1] < 0.0:
            roots.append(brentq(slope, grid[k], grid[k + 1], xtol=1e-14, rtol=1e-14))
    if values[-1] == 0.0:
        roots.append(float(grid[-1]))
    found: list[Equilibrium] = []
    for root in roots:
        k_value = float(stiffness(geometry, root, tensions))
        found.append(Equilibrium(root, k_value > 0.0, EquilibriumKind.INTERIOR, k_value))
    if penalty_epsilon is not None:
        if values[-1] < 0.0:
            rest = brentq(lambda t: slope(t) + (t - theta_max) / penalty_epsilon,
                          theta_max, theta_max + penalty_epsilon * abs(values[-1]) * 2 + 1e-9)
            found.append(Equilibrium(rest, True, EquilibriumKind.JOINT_LIMIT,
                                     float(stiffness(geometry, rest, tensions))
                                     + 1.0 / penalty_epsilon))
        if values[0] > 0.0:
            rest = brentq(lambda t: slope(t) - (theta_min - t) / penalty_epsilon,
                          theta_min - penalty_epsilon * abs(values[0]) * 2 - 1e-9, theta_min)
            found.append(Equilibrium(rest, True, EquilibriumKind.JOINT_LIMIT,
                                     float(stiffness(geometry, rest, tensions))
                                     + 1.0 / penalty_epsilon))
    found.sort(key=lambda e: e.theta)
    return found


def basin(geometry: RigGeometry, theta_d: float, tensions: npt.ArrayLike, theta_min: float,
          theta_max: float, found_equilibria: Iterable[Equilibrium]) -> tuple[Interval, float]:
    """
    Basin of theta_d estimated from the energy V = I omega^2 / 2 + P(theta).

    Returns ``(interval, energy_margin)``: the interval around theta_d
    bounded on each side by the nearest maximum of P (an unstable
    interior equilibrium) or else the joint limit, and the height of the
    lowest of those maxima above P(theta_d) (inf where both sides end at a
    joint limit). A state inside the interval with V - P(theta_d) below the
    margin cannot leave it, since mu > 0 only dissipates V. Returns
    ``(None, nan)`` where theta_d is not a stable interior equilibrium.
    """
    lo, hi = theta_min, theta_max
    heights = []
    for eq in found_equilibria:
        if eq.kind is not EquilibriumKind.INTERIOR or eq.stable:
            continue
        if eq.theta < theta_d and eq.theta > lo:
            lo = eq.theta
        if eq.theta > theta_d and eq.theta < hi:
            hi = eq.theta
    if not (lo < theta_d < hi):
        return None, math.nan
    p_d = float(potential(geometry, theta_d, theta_d, tensions))
    for barrier in (lo, hi):
        if barrier not in (theta_min, theta_max):
            heights.append(float(potential(geometry, barrier, theta_d, tensions)) - p_d)
    return (lo, hi), (min(heights) if heights else math.inf)


def exact_criterion(geometry: RigGeometry, theta_d: npt.ArrayLike, muscle1_tension: float
                    ) -> tuple[FloatArray, npt.NDArray[np.bool_], FloatArray]:
    """
    Evaluate the exact criterion at ``theta_d`` under its own v(theta_d), vectorised.

    Returns ``(tensions, positive, curvature)``: v(theta_d) (..., 2) in N,
    whether both tensions are positive, and P''(theta_d) in N m/rad. The
    criterion holds where ``positive & (curvature > 0)``.
    """
    with np.errstate(divide='ignore', invalid='ignore'):
        forces = internal_force(geometry, theta_d, muscle1_tension)
        curvature = stiffness(geometry, theta_d, forces)
    return forces, tensions_positive(forces), curvature


def exact_stable_set(geometry: RigGeometry, muscle1_tension: float, theta_min: float,
                     theta_max: float) -> list[tuple[float, float]]:
    """
    Return the theta_d in the joint range where v(theta_d) > 0 and P''(theta_d) > 0.

    Returned as a list of closed intervals [lo, hi]; the ends are found by
    bisection on the predicate to 1e-12 rad.
    """
    def predicate(theta: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        _, positive, curvature = exact_criterion(geometry, theta, muscle1_tension)
        return np.asarray(positive & (curvature > 0.0))

    grid = np.linspace(theta_min, theta_max, _GRID_POINTS)
    mask = predicate(grid)
    intervals: list[tuple[float, float]] = []
    k = 0
    while k < len(grid):
        if not mask[k]:
            k += 1
            continue
        start = k
        while k + 1 < len(grid) and mask[k + 1]:
            k += 1
        lo = grid[start] if start == 0 else _bisect_edge(predicate, grid[start - 1], grid[start])
        hi = grid[k] if k == len(grid) - 1 else _bisect_edge(predicate, grid[k + 1], grid[k])
        intervals.append((float(lo), float(hi)))
        k += 1
    return intervals


def _bisect_edge(predicate: Callable[[float], Any], outside: float, inside: float) -> float:
    for _ in range(200):
        if abs(inside - outside) < 1e-12:
            break
        middle = 0.5 * (inside + outside)
        if predicate(middle):
            inside = middle
        else:
            outside = middle
    return inside


# --------------------------------------------------------------------------
# Everything at once, for reports and the monitor
# --------------------------------------------------------------------------

@dataclass
class StabilityAnalysis:
    """The whole analysis of theta_d under constant tensions."""

    theta_d: float
    tensions: tuple[float, ...]
    tensions_positive: bool
    theorem: TheoremCheck
    stiffness: float
    slope_at_target: float
    exact_verdict: ExactVerdict
    linearisation: Linearisation
    equilibria: list[Equilibrium]
    basin: Interval
    energy_margin: float
    stable_intervals: list[tuple[float, float]] = field(default_factory=list)
    theorem_coverage: float = math.nan

    def as_dict(self) -> dict[str, Any]:
        return {
            'theta_d': self.theta_d,
            'tensions': list(self.tensions),
            'tensions_positive': self.tensions_positive,
            'assumptions': {'holds': True, 'violations': []},
            'theorem': self.theorem.as_dict(),
            'exact': {
                'stiffness': self.stiffness,
                'slope_at_target': self.slope_at_target,
                'verdict': self.exact_verdict.value,
                **{k: v for k, v in self.linearisation.as_dict().items() if k != 'stiffness'},
                'stable_intervals': [list(iv) for iv in self.stable_intervals],
                'theorem_coverage': _finite_or_none(self.theorem_coverage),
            },
            'equilibria': [e.as_dict() for e in self.equilibria],
            'basin': _interval_json(self.basin),
            'energy_margin': _finite_or_none(self.energy_margin),
        }


def analyse(config: RigConfig, theta_d: Optional[float] = None,
            tensions: Optional[npt.ArrayLike] = None,
            with_stable_set: bool = True) -> StabilityAnalysis:
    """
    Analyse ``theta_d`` of a :class:`musculo_ros.core.config.RigConfig`.

    ``tensions`` defaults to the commanded v(theta_d); pass the tensions
    actually applied to analyse those instead (the monitor does).
    ``with_stable_set`` adds the exact stable theta_d set over the joint
    range and the share of it that the theorem covers (more work: a pass
    over the whole range).
    """
    geometry, dynamics = config.geometry, config.dynamics
    theta_d = config.theta_d if theta_d is None else float(theta_d)
    tensions = np.asarray(internal_force(geometry, theta_d, config.control.muscle1_tension)
                          if tensions is None else tensions, dtype=float)
    theorem = check_theorem(geometry, theta_d, config.analysis_theta0)
    k_value = float(stiffness(geometry, theta_d, tensions))
    found = equilibria(geometry, tensions, dynamics.theta_min, dynamics.theta_max,
                       dynamics.penalty_epsilon)
    exact = verdict(k_value, tensions, geometry)
    if exact is ExactVerdict.ASYMPTOTICALLY_STABLE:
        basin_interval, margin = basin(geometry, theta_d, tensions, dynamics.theta_min,
                                       dynamics.theta_max, found)
    else:
        basin_interval, margin = None, math.nan
    result = StabilityAnalysis(
        theta_d=theta_d, tensions=tuple(float(x) for x in tensions),
        tensions_positive=bool(np.all(tensions > 0.0)), theorem=theorem,
        stiffness=k_value,
        slope_at_target=float(potential_slope(geometry, theta_d, tensions)),
        exact_verdict=exact,
        linearisation=linearise(dynamics.inertia, dynamics.viscosity, k_value),
        equilibria=found, basin=basin_interval, energy_margin=margin)
    if with_stable_set:
        result.stable_intervals = exact_stable_set(
            geometry, config.control.muscle1_tension, dynamics.theta_min, dynamics.theta_max)
        result.theorem_coverage = _coverage(theorem.interval, result.stable_intervals)
    return result


def _coverage(theorem_iv: Interval, stable_intervals: Sequence[tuple[float, float]]) -> float:
    total = sum(hi - lo for lo, hi in stable_intervals)
    if total <= 0.0:
        return math.nan
    if theorem_iv is None:
        return 0.0
    covered = sum(max(0.0, min(hi, theorem_iv[1]) - max(lo, theorem_iv[0]))
                  for lo, hi in stable_intervals)
    return covered / total


def _inside(value: float, interval: Interval) -> bool:
    return bool(interval is not None and interval[0] < value < interval[1])


def _interval_json(interval: Interval) -> Optional[list[float]]:
    return None if interval is None else [float(interval[0]), float(interval[1])]


def _finite_or_none(value: float) -> Optional[float]:
    return float(value) if math.isfinite(value) else None
