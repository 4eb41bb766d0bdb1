"""
Where the pulleys go, as a search: a design space of geometries and what each design gives.

A *design* sets some fields of :class:`RigGeometry` (by default the
swing pulleys ``d1, d2, b1, b2``, which the experimenters move; ``s, r,
l`` are fixed by the device) on top of a fixed case, a
:class:`musculo_ros.core.config.RigConfig` read from a parameter file.
:func:`sample_designs` draws N designs (Sobol or Latin hypercube from
``scipy.stats.qmc``, or a grid) with a seed; :func:`evaluate_design`
says for one design

* its theta_d ranges over the joint range, classified by
  :func:`musculo_ros.core.design_map.design_map` (one row, the design's
  own geometry): guaranteed by thm:sc, stable by the exact criterion,
  feasible (both tensions positive and within control.max_tension), and
  the widest interval that thm:sc guarantees with feasible tensions;
* its tensions v(theta_d) and their weights in grams at the chosen theta_d;
* with a :class:`Robustness`, the share of M perturbed rigs that converge
  from the case's theta(0), omega(0): the Monte Carlo of
  :mod:`musculo_ros.core.design_robustness`;
* optionally the basin fraction of the phase-plane box, basin_map's
  measure (:func:`musculo_ros.core.basin.basin_grid`).

Rows are plain dictionaries keyed by :data:`COLUMNS`; :func:`scores` and
:func:`best_designs` rank a finished sweep. No ROS, no Dask, no files.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
import enum
import math
from typing import Any

from musculo_ros.core.basin import basin_grid
from musculo_ros.core.config import RigConfig
from musculo_ros.core.design_map import check_sweep, design_map, joint_range_angles, Region, runs
from musculo_ros.core.design_robustness import robustness_columns
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import FloatArray, hanging_mass, RigGeometry
from musculo_ros.core.node_parameters import MONITOR_DEFAULTS
from musculo_ros.core.stability import analyse
import numpy as np
import numpy.typing as npt

# The default design space, in metres. d1, d2 from 15 mm (the paper's unstable
# arrangement) to 300 mm (just past its stable arrangement's 280 mm, about the
# base length L0 = 285 mm); b1, b2 from 0 to L0 / 2 = 142.5 mm, each guide pulley
# on its own half of the base (the experiment has b1 = 87 mm, b2 = 5 mm;
# eq:assum2 needs b < L0). Both arrangements of table:exppara lie inside.
DEFAULT_RANGES: Mapping[str, tuple[float, float]] = {
    'd1': (0.015, 0.300), 'd2': (0.015, 0.300), 'b1': (0.0, 0.1425), 'b2': (0.0, 0.1425)}
# theta_d angles over the joint range for the ranges (stability_map's default).
DEFAULT_ANGLES = 400


class Sampling(enum.Enum):
    """How the N designs are drawn from the box of ranges."""

    SOBOL = 'sobol'  # scrambled Sobol' sequence (scipy.stats.qmc.Sobol)
    LHS = 'lhs'  # Latin hypercube (scipy.stats.qmc.LatinHypercube)
    GRID = 'grid'  # N points per axis, N^d designs; no randomness

    def __str__(self) -> str:
        return self.value


class ColumnKind(enum.Enum):
    """What a result column holds (the tool gives each its Parquet type)."""

    INT = 'int'
    FLOAT = 'float'
    BOOL = 'bool'
    TEXT = 'text'  # may be None
    INTERVALS = 'intervals'  # a list of closed [low, high] intervals


@dataclass(frozen=True)
class Column:
    """One result column: name, kind, unit and meaning."""

    name: str
    kind: ColumnKind
    unit: str
    description: str


@dataclass(frozen=True)
class DesignSpace:
    """Ranges [low, high] (m) of the geometry fields a design sets, in that order."""

    names: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]

    @classmethod
    def from_ranges(cls, ranges: Mapping[str, tuple[float, float]]) -> DesignSpace:
        """Build the space of ``ranges`` {field: (low, high)}; InvalidParameter 'range' if bad."""
        if not ranges:
            raise InvalidParameter('range', 'names no geometry field')
        for name, (low, high) in ranges.items():
            try:
                check_sweep((name,), float(low), float(high))
            except InvalidParameter as error:
                raise InvalidParameter('range', f'{name}: {error.reason}') from None
        return cls(tuple(ranges), tuple(float(lo) for lo, _ in ranges.values()),
                   tuple(float(hi) for _, hi in ranges.values()))


@dataclass(frozen=True)
class Robustness:
    """The Monte Carlo of perturbed rigs: M rigs a design, the tolerances, the seed."""

    rigs: int
    seed: int
    mass_tolerance: float = 1e-3  # kg: each weight off by up to a gram
    length_tolerance: float = 5e-4  # m: every geometry field off by up to half a millimetre
    relative_tolerance: float = 0.2  # I and mu off by up to 20 % of theirs
    t_end: float = 10.0  # s of simulation from theta(0)

    def __post_init__(self) -> None:
        if isinstance(self.rigs, bool) or not isinstance(self.rigs, int) or self.rigs <= 0:
            raise InvalidParameter('robustness', f'M must be a positive integer, got {self.rigs}')
        check_seed(self.seed)
        for name in ('mass_tolerance', 'length_tolerance', 'relative_tolerance'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise InvalidParameter(name, f'must be finite and >= 0, got {value}')
        if not self.relative_tolerance < 1.0:
            raise InvalidParameter('relative_tolerance',
                                   f'must be below 1 (I and mu stay positive), '
                                   f'got {self.relative_tolerance}')
        if not (math.isfinite(self.t_end) and self.t_end > 0.0):
            raise InvalidParameter('t_end', f'must be a positive time in s, got {self.t_end}')


@dataclass(frozen=True)
class SweepSpec:
    """Everything a design's evaluation depends on, besides the design itself."""

    config: RigConfig  # the fixed part of every design, and theta(0), omega(0)
    space: DesignSpace
    theta_d: float  # rad: the target of the tensions, the grams and the robustness
    angles: int = DEFAULT_ANGLES  # theta_d over the joint range, for the ranges
    robustness: Robustness | None = None
    basin_grid: int | None = None  # N for an N x N basin grid, or None
    basin_t_end: float = 10.0  # s
    tolerance: float = MONITOR_DEFAULTS['tolerance']  # rad
    rest_velocity: float = MONITOR_DEFAULTS['rest_velocity']  # rad/s

    def __post_init__(self) -> None:
        dynamics = self.config.dynamics
        if not (math.isfinite(self.theta_d)
                and dynamics.theta_min < self.theta_d < dynamics.theta_max):
            raise InvalidParameter('theta_d', f'must lie inside the joint range '
                                              f'({dynamics.theta_min:.6g}, '
                                              f'{dynamics.theta_max:.6g}) rad, got {self.theta_d}')
        if self.angles < 2:
            raise InvalidParameter('angles', f'must be at least 2, got {self.angles}')
        if self.basin_grid is not None and self.basin_grid < 2:
            raise InvalidParameter('basin', f'N must be at least 2, got {self.basin_grid}')


def check_seed(seed: Any) -> int:
    """Return ``seed`` if it is an integer in [0, 2^63); InvalidParameter('seed') otherwise."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 63:
        raise InvalidParameter('seed', f'must be an integer in [0, 2^63), got {seed!r}')
    return seed


def sample_designs(space: DesignSpace, count: int, method: Sampling, seed: int) -> FloatArray:
    """
    Return the designs, shape (N, d): ``count`` of them, or ``count``^d on a grid.

    Sobol' is scrambled with ``seed`` (a count that is no power of two
    loses its balance properties; scipy's warning is kept quiet and the
    README advises powers of two); the Latin hypercube takes ``seed`` too;
    the grid ignores it (``count`` points per axis, the last axis fastest).
    """
    from scipy.stats import qmc
    import warnings
    check_seed(seed)
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise InvalidParameter('designs', f'must be a positive integer, got {count!r}')
    dimension = len(space.names)
    if method is Sampling.GRID:
        if count < 2:
            raise InvalidParameter('designs', f'a grid needs at least 2 points per axis, '
                                              f'got {count}')
        axes = [np.linspace(lo, hi, count) for lo, hi in zip(space.low, space.high)]
        return np.stack([grid.ravel() for grid in np.meshgrid(*axes, indexing='ij')], axis=-1)
    if method is Sampling.SOBOL:
        engine: qmc.QMCEngine = qmc.Sobol(dimension, scramble=True, seed=seed)
    else:
        engine = qmc.LatinHypercube(dimension, seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', UserWarning)
        unit = engine.random(count)
    return np.asarray(qmc.scale(unit, space.low, space.high), dtype=float)


def design_geometry(config: RigConfig, space: DesignSpace,
                    values: npt.ArrayLike) -> RigGeometry:
    """Return the geometry of one design; InvalidParameter naming the field RigGeometry refuses."""
    return replace(config.geometry, **{name: float(value)
                                       for name, value in zip(space.names,
                                                              np.asarray(values).tolist())})


def check_some_valid(config: RigConfig, space: DesignSpace, designs: FloatArray) -> int:
    """Return how many designs are valid geometries; InvalidParameter('range') if none is."""
    first_error = ''
    valid = 0
    for values in designs:
        try:
            design_geometry(config, space, values)
        except InvalidParameter as error:
            first_error = first_error or str(error)
            continue
        valid += 1
    if not valid:
        raise InvalidParameter('range', f'every one of the {len(designs)} designs is an '
                                        f'invalid geometry, the first because {first_error}')
    return valid


def design_columns(space: DesignSpace) -> tuple[Column, ...]:
    """Return the columns of a result row of ``space`` (the design's fields after ``design``)."""
    return (Column('design', ColumnKind.INT, '-', 'index of the design in the sample'),
            *(Column(name, ColumnKind.FLOAT, 'm', f'geometry.{name} of the design')
              for name in space.names),
            *COLUMNS)


COLUMNS = (
    Column('valid', ColumnKind.BOOL, '-', 'RigGeometry accepts the design'),
    Column('error', ColumnKind.TEXT, '-', 'why the design is invalid, or why thm:sc does '
                                          'not apply to it; None otherwise'),
    Column('theorem_rad', ColumnKind.INTERVALS, 'rad', 'theta_d where thm:sc holds'),
    Column('exact_rad', ColumnKind.INTERVALS, 'rad',
           "theta_d with positive tensions and P''(theta_d) > 0"),
    Column('feasible_rad', ColumnKind.INTERVALS, 'rad',
           'theta_d whose tensions are positive and within control.max_tension'),
    Column('guaranteed_rad', ColumnKind.INTERVALS, 'rad',
           'theta_d guaranteed by thm:sc with feasible tensions (Region.STABLE_THEOREM)'),
    Column('guaranteed_low_rad', ColumnKind.FLOAT, 'rad',
           'lowest theta_d of the widest guaranteed interval (NaN: none)'),
    Column('guaranteed_high_rad', ColumnKind.FLOAT, 'rad',
           'highest theta_d of the widest guaranteed interval (NaN: none)'),
    Column('guaranteed_width_rad', ColumnKind.FLOAT, 'rad',
           'width of the widest guaranteed interval: its angles times their spacing (0: none)'),
    Column('stable_feasible_width_rad', ColumnKind.FLOAT, 'rad',
           "measure of the theta_d with P'' > 0 and feasible tensions (0: none)"),
    Column('region', ColumnKind.TEXT, '-', 'the Region of the chosen theta_d'),
    Column('tension1_n', ColumnKind.FLOAT, 'N', 'F1 of v(theta_d) at the chosen theta_d'),
    Column('tension2_n', ColumnKind.FLOAT, 'N', 'F2 of v(theta_d) at the chosen theta_d'),
    Column('mass1_g', ColumnKind.FLOAT, 'g', 'the weight on muscle 1 for F1'),
    Column('mass2_g', ColumnKind.FLOAT, 'g', 'the weight on muscle 2 for F2'),
    Column('stiffness_nm_per_rad', ColumnKind.FLOAT, 'N m/rad', "P''(theta_d)"),
    Column('rigs', ColumnKind.INT, '-', 'perturbed rigs simulated (0: no robustness run, '
                                        'or theta_d not commandable)'),
    Column('invalid_rigs', ColumnKind.INT, '-', 'perturbed rigs RigGeometry refuses'),
    Column('converged', ColumnKind.INT, '-', 'perturbed rigs that rest at their target'),
    Column('p_converge', ColumnKind.FLOAT, '-', 'converged / rigs (NaN: none simulated)'),
    Column('max_target_offset_rad', ColumnKind.FLOAT, 'rad',
           "largest distance of a converged rig's target from theta_d (NaN: none)"),
    Column('basin_fraction', ColumnKind.FLOAT, '-',
           'share of the basin grid that reaches theta_d (NaN: not asked or not commandable)'),
)


def _widest(theta: FloatArray, mask: npt.NDArray[np.bool_],
            spacing: float) -> tuple[float, float, float]:
    intervals = runs(theta, mask)
    if not intervals:
        return math.nan, math.nan, 0.0
    low, high = max(intervals, key=lambda iv: (iv[1] - iv[0], -iv[0]))
    # Cells, not centres: a run of n angles covers n spacings of the range.
    return low, high, (round((high - low) / spacing) + 1) * spacing


def _invalid_row(reason: str) -> dict[str, Any]:
    row: dict[str, Any] = {column.name: math.nan for column in COLUMNS
                           if column.kind is ColumnKind.FLOAT}
    row.update({c.name: [] for c in COLUMNS if c.kind is ColumnKind.INTERVALS})
    row.update(valid=False, error=reason, region=str(Region.INVALID_GEOMETRY),
               guaranteed_width_rad=0.0, stable_feasible_width_rad=0.0, rigs=0,
               invalid_rigs=0, converged=0)
    return row


def evaluate_design(spec: SweepSpec, index: int, values: Sequence[float]) -> dict[str, Any]:
    """Return the result row of design ``index`` of the sample (without its own columns)."""
    try:
        geometry = design_geometry(spec.config, spec.space, values)
    except InvalidParameter as error:
        return _invalid_row(str(error))
    config = replace(spec.config, geometry=geometry, theta_d=spec.theta_d)
    theta = joint_range_angles(config.dynamics, spec.angles)
    # No field swept: one row, the design's own geometry.
    ranges = design_map(config, (), (0.0,), theta)
    at_target = design_map(config, (), (0.0,), [spec.theta_d])
    guaranteed = ranges.regions[0] == Region.STABLE_THEOREM
    spacing = float(theta[1] - theta[0])
    low, high, width = _widest(theta, guaranteed, spacing)
    stable_feasible = ranges.exact[0] & ranges.within_max[0]
    tensions = at_target.tensions[0, 0]
    region = Region(int(at_target.regions[0, 0]))
    grams = 1000.0 * hanging_mass(tensions)
    row: dict[str, Any] = {
        'valid': True, 'error': ranges.errors[0],
        'theorem_rad': runs(theta, ranges.theorem[0]),
        'exact_rad': runs(theta, ranges.exact[0]),
        'feasible_rad': runs(theta, ranges.positive[0] & ranges.within_max[0]),
        'guaranteed_rad': runs(theta, guaranteed),
        'guaranteed_low_rad': low, 'guaranteed_high_rad': high, 'guaranteed_width_rad': width,
        'stable_feasible_width_rad': float(np.count_nonzero(stable_feasible)) * spacing,
        'region': str(region),
        'tension1_n': float(tensions[0]), 'tension2_n': float(tensions[1]),
        'mass1_g': float(grams[0]), 'mass2_g': float(grams[1]),
        'stiffness_nm_per_rad': float(at_target.stiffness[0, 0]),
        'rigs': 0, 'invalid_rigs': 0, 'converged': 0, 'p_converge': math.nan,
        'max_target_offset_rad': math.nan, 'basin_fraction': math.nan,
    }
    commandable = region not in (Region.TENSION_NOT_POSITIVE, Region.TENSION_ABOVE_MAX)
    if spec.robustness is not None and commandable:
        row.update(robustness_columns(spec, config, tensions, spec.robustness, index))
    if spec.basin_grid is not None and commandable:
        analysis = analyse(config, with_stable_set=False)
        row['basin_fraction'] = basin_grid(config, analysis, (spec.basin_grid, spec.basin_grid),
                                           t_end=spec.basin_t_end).fraction
    return row


def evaluate_chunk(spec: SweepSpec, indices: Sequence[int],
                   designs: FloatArray) -> dict[str, list[Any]]:
    """
    Evaluate the designs ``designs[k]`` of sample indices ``indices[k]``; return columns.

    The result maps every column of :func:`design_columns` to a list, one
    entry a design, in the order given. Pure: the same spec and designs
    give the same columns wherever and whenever it runs.
    """
    names = [column.name for column in design_columns(spec.space)]
    columns: dict[str, list[Any]] = {name: [] for name in names}
    for index, values in zip(indices, np.asarray(designs, dtype=float)):
        row = evaluate_design(spec, int(index), values.tolist())
        row['design'] = int(index)
        row.update(zip(spec.space.names, values.tolist()))
        for name in names:
            columns[name].append(row[name])
    return columns


def scores(columns: Mapping[str, npt.ArrayLike], min_probability: float) -> FloatArray:
    """
    Return the criterion of every design: the widest guaranteed width (rad), or NaN.

    A design counts (a finite score) when it is valid, the chosen theta_d
    is guaranteed by thm:sc with feasible tensions (Region.STABLE_THEOREM)
    and, where a robustness run gave a P(converge), that P is at least
    ``min_probability``; its score is then guaranteed_width_rad.
    """
    width = np.asarray(columns['guaranteed_width_rad'], dtype=float)
    region = np.asarray(columns['region'], dtype=object)
    probability = np.asarray(columns['p_converge'], dtype=float)
    eligible = (np.asarray(columns['valid'], dtype=bool)
                & (region == str(Region.STABLE_THEOREM))
                & (np.isnan(probability) | (probability >= min_probability)))
    return np.where(eligible, width, math.nan)


def best_designs(columns: Mapping[str, npt.ArrayLike], min_probability: float,
                 count: int) -> npt.NDArray[np.int64]:
    """
    Return the row positions of the best ``count`` designs by :func:`scores`, best first.

    Ties go to the higher P(converge), then to the wider measure of stable
    theta_d with feasible tensions (``stable_feasible_width_rad``: thm:sc
    bounds the guaranteed interval, and many designs reach that bound),
    then to the stiffer target (a larger P''(theta_d), N m/rad: a perturbed
    rig's target moves less), then to the lower design index.
    """
    score = scores(columns, min_probability)
    probability = np.nan_to_num(np.asarray(columns['p_converge'], dtype=float), nan=-1.0)
    stable = np.asarray(columns['stable_feasible_width_rad'], dtype=float)
    stiffness = np.nan_to_num(np.asarray(columns['stiffness_nm_per_rad'], dtype=float),
                              nan=-math.inf)
    design = np.asarray(columns['design'], dtype=np.int64)
    order = np.lexsort((design, -stiffness, -stable, -probability,
                        -np.nan_to_num(score, nan=-math.inf)))
    order = order[np.isfinite(score[order])]
    return np.asarray(order[:count], dtype=np.int64)


def pareto_front(width: npt.ArrayLike, probability: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """
    Return the positions of the designs no other beats in both width and P(converge).

    Sorted by width, widest first; NaN entries are left out.
    """
    width = np.asarray(width, dtype=float)
    probability = np.asarray(probability, dtype=float)
    candidates = np.flatnonzero(np.isfinite(width) & np.isfinite(probability))
    order = candidates[np.lexsort((-probability[candidates], -width[candidates]))]
    front: list[int] = []
    best = -math.inf
    for k in order.tolist():
        if probability[k] > best:
            front.append(k)
            best = float(probability[k])
    return np.asarray(front, dtype=np.int64)


def parameters_of(config: RigConfig, space: DesignSpace, values: Sequence[float],
                  theta_d: float) -> dict[str, Any]:
    """Return the flat parameters (``geometry.d1``, ...) of a design, with theta_d, for a file."""
    geometry = design_geometry(config, space, values)
    parameters: dict[str, Any] = replace(config, geometry=geometry,
                                         theta_d=float(theta_d)).as_parameters()
    return {name: float(value) for name, value in parameters.items()}
