"""The stability map against the one-case analysis, and the nesting of its regions."""

from dataclasses import replace
import math

from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.design_map import (check_sweep, design_map, GEOMETRY_FIELDS,
                                         joint_range_angles, Region, runs)
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import commanded_tensions
from musculo_ros.core.stability import analyse, check_theorem, exact_stable_set
import numpy as np
import pytest

# (case, swept fields, low, high): the pulley placement, an offset that runs
# into eq:assum2 (b1 >= L0), a virtual link, and the simulation's rig.
SWEEPS = [
    ('paper_rig_stable', ('d1', 'd2'), 0.005, 0.4),
    ('paper_rig_stable', ('b1',), -0.3, 0.4),
    ('paper_rig_unstable', ('l1', 'l2'), 0.01, 0.3),
    ('paper_sim_stable', ('r2',), 0.002, 0.06),
]


def _map(config, parameters, low, high, shape=(48, 36)):
    values = np.linspace(low, high, shape[1])
    return design_map(config, parameters, values, joint_range_angles(config.dynamics, shape[0]))


def _sample_cells(result, per_region, seed):
    """
    Cells to check, as (row, column) pairs: every cell next to a boundary in theta_d.

    Plus up to ``per_region`` random cells of every region present. The
    boundaries are where a shifted or mis-ordered region shows.
    """
    rng = np.random.default_rng(seed)
    regions = result.regions
    edge = np.zeros(regions.shape, dtype=bool)
    edge[:, :-1] |= regions[:, :-1] != regions[:, 1:]
    edge[:, 1:] |= regions[:, :-1] != regions[:, 1:]
    edge[:, :-1] |= result.theorem[:, :-1] != result.theorem[:, 1:]
    edge[:, 1:] |= result.theorem[:, :-1] != result.theorem[:, 1:]
    cells = {(int(r), int(c)) for r, c in zip(*np.nonzero(edge))}
    for region in Region:
        rows, columns = np.nonzero(regions == region)
        for k in rng.permutation(len(rows))[:per_region]:
            cells.add((int(rows[k]), int(columns[k])))
    return sorted(cells)


def _case_at(config, parameters, value, theta_d):
    """Return the case of one map cell as a RigConfig, through the one parser of parameters."""
    values = config.as_parameters()
    values.update({f'geometry.{name}': float(value) for name in parameters})
    values['theta_d'] = float(theta_d)
    return config_from_parameters(values)


@pytest.mark.parametrize('case, parameters, low, high', SWEEPS)
def test_every_region_agrees_with_the_one_case_analysis(paper_config, case, parameters, low,
                                                        high):
    config = paper_config(case)
    result = _map(config, parameters, low, high)
    for row, column in _sample_cells(result, 6, seed=0):
        value, theta_d = result.values[row], result.theta_d[column]
        region = Region(result.regions[row, column])
        try:
            cell = _case_at(config, parameters, value, theta_d)
        except InvalidParameter as error:
            assert region is Region.INVALID_GEOMETRY
            assert result.errors[row] == str(error)
            continue
        assert region is not Region.INVALID_GEOMETRY
        analysis = analyse(cell, with_stable_set=False)
        assert result.theorem[row, column] == analysis.theorem.holds
        assert result.theorem[row, column] == check_theorem(
            cell.geometry, theta_d, config.analysis_theta0).holds
        assert result.positive[row, column] == analysis.tensions_positive
        # The grid's P'' against the one case's: one closed form on an array and on a
        # scalar, equal to rounding relative to the size of its terms (they cancel
        # where the stiffness changes sign).
        terms = np.sum(np.abs(cell.geometry.segment_length_derivatives(theta_d)[2])
                       * np.repeat(np.abs(analysis.tensions), 2))
        assert abs(result.stiffness[row, column] - analysis.stiffness) <= 1e-12 * terms
        assert result.exact[row, column] == (analysis.tensions_positive
                                             and analysis.stiffness > 0.0)
        try:
            commanded_tensions(cell.geometry, theta_d, config.control.muscle1_tension,
                               config.control.max_tension)
            refused = None
        except InvalidParameter as error:
            refused = error.reason
        if region is Region.TENSION_NOT_POSITIVE:
            assert refused is not None and 'tension <= 0' in refused
        elif region is Region.TENSION_ABOVE_MAX:
            assert refused is not None and 'exceeds control.max_tension' in refused
        else:
            assert refused is None
            expected = (Region.STABLE_THEOREM if analysis.theorem.holds else
                        Region.STABLE_EXACT if analysis.stiffness > 0.0 else Region.UNSTABLE)
            assert region is expected


def test_the_sweeps_reach_every_region(paper_config):
    # So that the agreement test above samples each class somewhere.
    seen = set()
    for case, parameters, low, high in SWEEPS:
        result = _map(paper_config(case), parameters, low, high)
        seen |= {Region(code) for code in np.unique(result.regions)}
    assert seen == set(Region)


@pytest.mark.parametrize('case', ['paper_rig_stable', 'paper_sim_unstable'])
@pytest.mark.parametrize('field', GEOMETRY_FIELDS)
def test_theorem_within_exact_within_positive_tensions(paper_config, case, field):
    # The proof of thm:sc: with f''(theta_d; i, j) > 0 for all four segments
    # and v(theta_d) > 0 (both checked by check_theorem), P'' = F1 (q11'' +
    # q12'') + F2 (q21'' + q22'') > 0. Every field swept from a third to three
    # times its value in the file (offsets from -3 |b| to 3 |b|).
    config = paper_config(case)
    value = getattr(config.geometry, field)
    low, high = (value / 3.0, 3.0 * value) if value > 0.0 else (3.0 * value, -3.0 * value)
    result = _map(config, (field,), low, high, shape=(60, 60))
    assert not np.any(result.theorem & ~result.exact)
    assert not np.any(result.exact & ~result.positive)
    assert not np.any(result.theorem[~result.valid])


def test_the_nesting_is_strict_on_the_rig(paper_config):
    # Not vacuous: the exact criterion holds well beyond the theorem.
    result = _map(paper_config('paper_rig_stable'), ('d1', 'd2'), 0.005, 0.4)
    assert result.theorem.any()
    assert (result.exact & ~result.theorem).any()
    assert (result.positive & ~result.exact).any()


def test_stable_intervals_match_the_exact_stable_set(paper_config):
    config = paper_config('paper_rig_stable')
    result = _map(config, ('d1', 'd2'), 0.005, 0.4, shape=(200, 9))
    document = result.as_dict()
    spacing = document['theta_d_rad']['spacing']
    for row, summary in zip(range(len(result.values)), document['rows']):
        geometry = replace(config.geometry, d1=result.values[row], d2=result.values[row])
        exact = exact_stable_set(geometry, config.control.muscle1_tension,
                                 config.dynamics.theta_min, config.dynamics.theta_max)
        assert len(summary['exact_rad']) == len(exact)
        for (lo, hi), (true_lo, true_hi) in zip(summary['exact_rad'], exact):
            # The map's ends are the outermost cell centres inside the set.
            assert true_lo <= lo < true_lo + spacing
            assert true_hi - spacing < hi <= true_hi


def test_summary_counts_the_grid(paper_config):
    config = paper_config('paper_rig_stable')
    result = _map(config, ('b1',), -0.3, 0.4)
    document = result.as_dict()
    assert sum(document['fractions'].values()) == pytest.approx(1.0)
    assert document['fractions']['invalid_geometry'] == pytest.approx(
        np.count_nonzero(~result.valid) / len(result.values))
    for k, row in enumerate(document['rows']):
        assert row['valid'] == (config.geometry.L0 - result.values[k] > 0.0)  # eq:assum2
        assert (row['error'] is None) == row['valid']
        assert row['theorem_rad'] == runs(result.theta_d, result.theorem[k])


def test_a_theta0_that_breaks_theta01_for_some_values_voids_only_the_theorem(paper_config):
    # theta01 bounds theta0 by 2 min(alpha_21, alpha_22) - pi, which falls
    # towards 0 as d2 grows: a fixed theta0 = 0.7 rad holds only for small d2.
    values = paper_config('paper_rig_stable').as_parameters()
    values['analysis.theta0'] = 0.7
    config = config_from_parameters(values)
    result = _map(config, ('d2',), 0.1, 1.5)
    voided = [k for k, error in enumerate(result.errors) if error]
    assert 0 < len(voided) < len(result.values)
    for k in voided:
        assert result.errors[k].startswith('thm:sc does not apply: analysis.theta0')
        assert result.valid[k] and not result.theorem[k].any() and result.exact[k].any()
        geometry = replace(config.geometry, d2=result.values[k])
        with pytest.raises(InvalidParameter, match='analysis.theta0'):
            check_theorem(geometry, config.theta_d, 0.7)
    assert math.isnan(result.theta0[voided[0]])
    assert result.theorem[[k for k in range(len(result.values)) if k not in voided]].any()


@pytest.mark.parametrize('parameters, low, high, message', [
    (('d3',), 0.1, 0.2, "unknown geometry parameter 'd3'"),
    (('d1', 'd1'), 0.1, 0.2, 'names a parameter twice'),
    (('d1',), 0.2, 0.2, 'LO must be below HI'),
    (('d1',), 0.3, 0.2, 'LO must be below HI'),
    (('b1', 'd1'), -0.1, 0.2, 'd1 is a length: LO must be positive'),
    (('L0',), 0.0, 0.2, 'L0 is a length: LO must be positive'),
    (('d1',), 0.1, math.inf, 'must be finite'),
])
def test_bad_sweeps_are_named(parameters, low, high, message):
    with pytest.raises(InvalidParameter, match='sweep') as error:
        check_sweep(parameters, low, high)
    assert message in str(error.value)


def test_offsets_may_be_swept_through_zero():
    check_sweep(('b1', 'b2'), -0.1, 0.1)
