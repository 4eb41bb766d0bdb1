"""
Where to place the pulleys: stability of theta_d across a swept geometry parameter.

:func:`design_map` sweeps one geometry field of :class:`RigGeometry`
(or several set together to the same value, such as ``('d1', 'd2')``,
the pulley placement the experimenters change) and, for every pair
(parameter value, theta_d), classifies the target under the commander's
tensions v(theta_d) into a :class:`Region`:

* thm:sc guarantees it (:func:`musculo_ros.core.stability.theorem_holds`),
* only the exact criterion P''(theta_d) > 0 holds
  (:func:`musculo_ros.core.stability.exact_criterion`),
* unstable (P''(theta_d) <= 0),
* infeasible: a tension <= 0, or above control.max_tension (what
  :func:`musculo_ros.core.model.commanded_tensions` refuses), or
* an invalid geometry (RigGeometry refuses it: eq:assum1, eq:assum2, a
  length <= 0).

The sufficient condition implies the exact one: where thm:sc holds,
check_theorem has checked f''(theta_d; i, j) > 0 for all four segments
and v(theta_d) > 0, so P'' = F1 (q11'' + q12'') + F2 (q21'' + q22'') > 0.
The nesting is therefore theorem set within exact set within positive
tensions; only max_tension can cut through it.

Vectorised over theta_d (one geometry per parameter value, each row one
call of the model's array functions). No ROS, no plotting.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
import enum
import math
from typing import Any, TYPE_CHECKING

from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import FloatArray, RigGeometry, SIGNED_FIELDS, tensions_within
from musculo_ros.core.stability import (exact_criterion, resolve_theta0, theorem_holds,
                                        theorem_interval)
import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from musculo_ros.core.config import Dynamics, RigConfig

# The geometry fields a sweep may set, in RigGeometry's order.
GEOMETRY_FIELDS = tuple(f.name for f in fields(RigGeometry))


class Region(enum.IntEnum):
    """What a (parameter value, theta_d) cell is; the value is its code in the map."""

    INVALID_GEOMETRY = 0  # RigGeometry refuses the parameter value
    TENSION_NOT_POSITIVE = 1  # v(theta_d) has a tension <= 0: the muscles cannot push
    TENSION_ABOVE_MAX = 2  # a tension of v(theta_d) exceeds control.max_tension
    UNSTABLE = 3  # commandable, P''(theta_d) <= 0
    STABLE_EXACT = 4  # commandable, P''(theta_d) > 0, not guaranteed by thm:sc
    STABLE_THEOREM = 5  # commandable and guaranteed by thm:sc (so P'' > 0 too)

    def __str__(self) -> str:
        return self.name.lower()


def check_sweep(parameters: Sequence[str], low: float, high: float) -> None:
    """
    Check a sweep of the geometry fields ``parameters`` over [low, high] metres.

    Raises :class:`InvalidParameter` naming ``sweep`` for an unknown or
    repeated field, low >= high, a non-finite bound, or a bound <= 0 for
    a length (every field but the signed offsets b1, b2).
    """
    if not parameters:
        raise InvalidParameter('sweep', 'names no geometry parameter')
    for name in parameters:
        if name not in GEOMETRY_FIELDS:
            raise InvalidParameter('sweep', f'unknown geometry parameter {name!r}; one of '
                                            f'{", ".join(GEOMETRY_FIELDS)}, or several '
                                            'joined by commas')
    if len(set(parameters)) != len(parameters):
        raise InvalidParameter('sweep', f'names a parameter twice: {",".join(parameters)}')
    if not (math.isfinite(low) and math.isfinite(high)):
        raise InvalidParameter('sweep', f'LO and HI must be finite, got {low}, {high}')
    if not low < high:
        raise InvalidParameter('sweep', f'LO must be below HI, got {low} >= {high} m')
    lengths = [name for name in parameters if name not in SIGNED_FIELDS]
    if lengths and low <= 0.0:
        raise InvalidParameter('sweep', f'{lengths[0]} is a length: LO must be positive, '
                                        f'got {low} m')


def joint_range_angles(dynamics: Dynamics, count: int) -> FloatArray:
    """``count`` theta_d (rad), the centres of equal cells spanning the joint range."""
    step = (dynamics.theta_max - dynamics.theta_min) / count
    return dynamics.theta_min + step * (np.arange(count) + 0.5)


@dataclass
class DesignMap:
    """A stability map: theta_d (columns) against a swept geometry value (rows)."""

    parameters: tuple[str, ...]  # the geometry fields set to each value
    values: np.ndarray  # (M,) swept values, m
    theta_d: np.ndarray  # (N,) target angles, rad
    regions: np.ndarray  # (M, N) Region codes
    theorem: np.ndarray  # (M, N) thm:sc holds (False on invalid rows)
    exact: np.ndarray  # (M, N) positive tensions and P'' > 0
    positive: np.ndarray  # (M, N) both tensions of v(theta_d) positive
    within_max: np.ndarray  # (M, N) no tension above max_tension
    stiffness: np.ndarray  # (M, N) P''(theta_d), N m/rad; NaN on invalid rows
    tensions: np.ndarray  # (M, N, 2) v(theta_d), N; NaN on invalid rows
    theta0: np.ndarray  # (M,) theta0 used (rad); NaN where invalid or theta01 fails
    errors: list[str | None]  # (M,) None, or why the row is invalid / why thm:sc does not apply
    max_tension: float

    @property
    def valid(self) -> npt.NDArray[np.bool_]:
        """(M,) True where the geometry is valid."""
        return self.regions[:, 0] != Region.INVALID_GEOMETRY

    def fractions(self) -> dict[str, float]:
        """Share of the grid in each region, keyed by the region's name."""
        return {str(r): float(np.count_nonzero(self.regions == r)) / self.regions.size
                for r in Region}

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary: fractions, ranges and, per value, the stable theta_d intervals."""
        spacing = float(self.theta_d[1] - self.theta_d[0]) if len(self.theta_d) > 1 else None
        rows: list[dict[str, Any]] = []
        for k, value in enumerate(self.values):
            commandable = self.exact[k] & self.within_max[k]
            rows.append({
                'value_m': float(value), 'valid': bool(self.valid[k]), 'error': self.errors[k],
                'theta0_rad': None if math.isnan(self.theta0[k]) else float(self.theta0[k]),
                'theorem_rad': runs(self.theta_d, self.theorem[k]),
                'exact_rad': runs(self.theta_d, self.exact[k]),
                'exact_commandable_rad': runs(self.theta_d, commandable),
            })
        return {
            'parameters': list(self.parameters),
            'values_m': {'low': float(self.values[0]), 'high': float(self.values[-1]),
                         'count': len(self.values)},
            'theta_d_rad': {'low': float(self.theta_d[0]), 'high': float(self.theta_d[-1]),
                            'count': len(self.theta_d), 'spacing': spacing},
            'max_tension_n': self.max_tension,
            'fractions': self.fractions(),
            'rows': rows,
        }


def runs(theta: FloatArray, mask: npt.ArrayLike) -> list[list[float]]:
    """Return the closed intervals [first, last] of theta over the runs of True in ``mask``."""
    mask = np.asarray(mask, dtype=bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [[float(theta[start]), float(theta[stop - 1])]
            for start, stop in zip(edges[0::2], edges[1::2])]


def design_map(config: RigConfig, parameters: Sequence[str], values: npt.ArrayLike,
               theta_d: npt.ArrayLike) -> DesignMap:
    """
    Classify every (value, theta_d) of a sweep of ``parameters`` for the case ``config``.

    ``config`` is a :class:`musculo_ros.core.config.RigConfig`: its
    geometry gives the other fields, its control the tensions
    (muscle1_tension fixes v(theta_d), max_tension bounds it) and its
    analysis_theta0 the theta0 of thm:sc (None: the default, per
    geometry). A row whose geometry RigGeometry refuses is
    INVALID_GEOMETRY throughout; one where the file's theta0 breaks
    theta01 for that geometry gets no guarantee from thm:sc.
    """
    parameters = tuple(parameters)
    values = np.asarray(values, dtype=float)
    theta_d = np.asarray(theta_d, dtype=float)
    rows, columns = len(values), len(theta_d)
    theorem = np.zeros((rows, columns), dtype=bool)
    exact = np.zeros((rows, columns), dtype=bool)
    positive = np.zeros((rows, columns), dtype=bool)
    within_max = np.zeros((rows, columns), dtype=bool)
    curvature = np.full((rows, columns), math.nan)
    tensions = np.full((rows, columns, 2), math.nan)
    theta0 = np.full(rows, math.nan)
    valid = np.zeros(rows, dtype=bool)
    errors: list[str | None] = [None] * rows
    muscle1_tension = config.control.muscle1_tension
    max_tension = config.control.max_tension
    for k, value in enumerate(values):
        try:
            geometry = replace(config.geometry, **{name: float(value) for name in parameters})
        except InvalidParameter as error:
            errors[k] = str(error)
            continue
        valid[k] = True
        tensions[k], positive[k], curvature[k] = exact_criterion(
            geometry, theta_d, muscle1_tension)
        exact[k] = positive[k] & (curvature[k] > 0.0)
        within_max[k] = tensions_within(tensions[k], max_tension)
        try:
            theta0[k] = resolve_theta0(geometry, config.analysis_theta0)
        except InvalidParameter as error:
            errors[k] = f'thm:sc does not apply: {error}'
            continue
        theorem[k] = theorem_holds(geometry, theta_d, theorem_interval(geometry, theta0[k]))
    regions = np.full((rows, columns), int(Region.INVALID_GEOMETRY), dtype=np.int8)
    commandable = valid[:, None] & positive & within_max
    regions[valid[:, None] & ~positive] = Region.TENSION_NOT_POSITIVE
    regions[valid[:, None] & positive & ~within_max] = Region.TENSION_ABOVE_MAX
    regions[commandable & ~exact] = Region.UNSTABLE
    regions[commandable & exact & ~theorem] = Region.STABLE_EXACT
    regions[commandable & theorem] = Region.STABLE_THEOREM
    return DesignMap(parameters, values, theta_d, regions, theorem, exact, positive, within_max,
                     curvature, tensions, theta0, errors, float(max_tension))
