"""core.design_space: the design space, its sample, and what a design gives."""

from dataclasses import replace
import math

from musculo_ros.core.basin import basin_grid
from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.design_map import design_map, joint_range_angles, Region
from musculo_ros.core.design_space import (best_designs, check_some_valid, COLUMNS,
                                           DEFAULT_RANGES, design_columns, DesignSpace,
                                           evaluate_chunk, evaluate_design, parameters_of,
                                           pareto_front, Robustness, sample_designs, Sampling,
                                           scores, SweepSpec)
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import commanded_tensions, STANDARD_GRAVITY
from musculo_ros.core.stability import analyse
import numpy as np
import pytest

CONFIG = config_from_parameters({})  # the paper's stable arrangement
SPACE = DesignSpace.from_ranges(DEFAULT_RANGES)
PULLEYS = DesignSpace.from_ranges({'d1': (0.01, 0.3), 'd2': (0.01, 0.3)})


def test_the_default_space_holds_both_arrangements_of_the_experiment():
    assert SPACE.names == ('d1', 'd2', 'b1', 'b2')
    for d in (0.198, 0.280, 0.015):  # stable d1, d2; unstable d1 = d2
        for k in (0, 1):
            assert SPACE.low[k] <= d <= SPACE.high[k]
    for k, b in ((2, 0.087), (3, 0.005)):
        assert SPACE.low[k] <= b <= SPACE.high[k]


@pytest.mark.parametrize('ranges, message', [
    ({'x1': (0.0, 1.0)}, 'unknown geometry parameter'),
    ({'d1': (0.2, 0.1)}, 'LO must be below HI'),
    ({'d1': (0.2, 0.2)}, 'LO must be below HI'),
    ({'d1': (-0.1, 0.2)}, 'a length'),
    ({}, 'names no geometry field'),
])
def test_a_bad_range_is_refused_naming_range(ranges, message):
    with pytest.raises(InvalidParameter) as raised:
        DesignSpace.from_ranges(ranges)
    assert raised.value.parameter == 'range'
    assert message in str(raised.value)


@pytest.mark.parametrize('method', [Sampling.SOBOL, Sampling.LHS])
def test_a_seeded_sample_repeats_and_another_seed_differs(method):
    first = sample_designs(SPACE, 64, method, 7)
    assert np.array_equal(first, sample_designs(SPACE, 64, method, 7))
    assert not np.array_equal(first, sample_designs(SPACE, 64, method, 8))
    assert first.shape == (64, 4)
    assert np.all((first >= SPACE.low) & (first <= SPACE.high))


def test_a_latin_hypercube_has_one_design_in_each_stratum_of_each_axis():
    count = 32
    designs = sample_designs(SPACE, count, Sampling.LHS, 3)
    unit = (designs - np.array(SPACE.low)) / (np.array(SPACE.high) - np.array(SPACE.low))
    for axis in range(unit.shape[1]):
        strata = np.floor(unit[:, axis] * count).astype(int)
        assert sorted(strata.tolist()) == list(range(count))


def test_a_grid_has_n_points_per_axis_the_last_axis_fastest():
    designs = sample_designs(PULLEYS, 3, Sampling.GRID, 0)
    assert designs.shape == (9, 2)
    assert np.allclose(designs[:3, 0], 0.01) and np.allclose(designs[:3, 1], [0.01, 0.155, 0.3])


@pytest.mark.parametrize('seed', [-1, 2 ** 63, 1.5, True, 'one'])
def test_a_bad_seed_is_refused_naming_seed(seed):
    with pytest.raises(InvalidParameter) as raised:
        sample_designs(SPACE, 4, Sampling.SOBOL, seed)
    assert raised.value.parameter == 'seed'


@pytest.mark.parametrize('rigs', [0, -3])
def test_no_positive_number_of_rigs_is_refused_naming_robustness(rigs):
    with pytest.raises(InvalidParameter) as raised:
        Robustness(rigs, 0)
    assert raised.value.parameter == 'robustness'


def test_a_space_in_which_every_geometry_is_invalid_is_refused():
    # eq:assum2 needs L0 - b1 > 0, and L0 = 0.285 m.
    space = DesignSpace.from_ranges({'b1': (0.3, 0.4)})
    designs = sample_designs(space, 8, Sampling.SOBOL, 0)
    with pytest.raises(InvalidParameter) as raised:
        check_some_valid(CONFIG, space, designs)
    assert raised.value.parameter == 'range' and 'eq:assum2' in str(raised.value)
    assert check_some_valid(CONFIG, SPACE, sample_designs(SPACE, 8, Sampling.SOBOL, 0)) == 8


def row_of(d1, d2, **spec_options):
    """Return the row of the design (d1, d2) of PULLEYS on the paper's stable case."""
    spec = SweepSpec(CONFIG, PULLEYS, CONFIG.theta_d, **spec_options)
    return evaluate_design(spec, 0, [d1, d2])


def test_the_experiments_stable_arrangement_is_guaranteed_at_its_target():
    row = row_of(0.198, 0.280)
    assert row['valid'] and row['region'] == str(Region.STABLE_THEOREM)
    tensions = commanded_tensions(CONFIG.geometry, CONFIG.theta_d,
                                  CONFIG.control.muscle1_tension, CONFIG.control.max_tension)
    assert row['tension1_n'] == pytest.approx(tensions[0], rel=1e-12)
    assert row['tension2_n'] == pytest.approx(tensions[1], rel=1e-12)
    # table:exppara lists v_d2 = 7.05 N for this arrangement (its kappa is ~140/sqrt 2).
    assert row['tension2_n'] == pytest.approx(7.05, abs=0.05)
    assert row['mass1_g'] == pytest.approx(1000 * tensions[0] / STANDARD_GRAVITY, rel=1e-12)
    low, high = row['guaranteed_low_rad'], row['guaranteed_high_rad']
    assert low < CONFIG.theta_d < high and row['guaranteed_width_rad'] >= high - low


def test_the_experiments_unstable_arrangement_is_not_guaranteed_at_its_target():
    row = row_of(0.015, 0.015)
    assert row['region'] in (str(Region.UNSTABLE), str(Region.STABLE_EXACT))
    assert row['region'] != str(Region.STABLE_THEOREM)


def test_the_ranges_are_design_maps_of_the_designs_geometry():
    row = row_of(0.12, 0.25, angles=50)
    config = replace(CONFIG, geometry=replace(CONFIG.geometry, d1=0.12, d2=0.25))
    theta = joint_range_angles(CONFIG.dynamics, 50)
    reference = design_map(config, ('d1',), [0.12], theta)
    guaranteed = theta[reference.regions[0] == Region.STABLE_THEOREM]
    inside = [any(lo <= t <= hi for lo, hi in row['guaranteed_rad']) for t in theta]
    assert np.allclose(theta[inside], guaranteed)
    # Guaranteed implies the theorem and feasible tensions.
    for lo, hi in row['guaranteed_rad']:
        assert any(a <= lo and hi <= b for a, b in row['theorem_rad'])
        assert any(a <= lo and hi <= b for a, b in row['feasible_rad'])


def test_an_invalid_design_is_a_row_that_says_why():
    spec = SweepSpec(CONFIG, DesignSpace.from_ranges({'b1': (0.0, 0.4)}), CONFIG.theta_d)
    row = evaluate_design(spec, 0, [0.3])
    assert not row['valid'] and 'eq:assum2' in row['error']
    assert row['guaranteed_width_rad'] == 0.0 and row['rigs'] == 0


def test_a_chunk_has_every_column_one_entry_a_design():
    designs = sample_designs(SPACE, 3, Sampling.SOBOL, 1)
    columns = evaluate_chunk(SweepSpec(CONFIG, SPACE, CONFIG.theta_d, angles=40), [5, 6, 7],
                             designs)
    assert list(columns) == [c.name for c in design_columns(SPACE)]
    assert len(design_columns(SPACE)) == 1 + 4 + len(COLUMNS)
    assert columns['design'] == [5, 6, 7]
    assert columns['d1'] == designs[:, 0].tolist()
    assert all(len(values) == 3 for values in columns.values())


def _table(widths, probabilities, regions=None, stable=None, stiffness=None):
    count = len(widths)
    return {'design': np.arange(count), 'valid': np.ones(count, bool),
            'guaranteed_width_rad': np.array(widths, float),
            'stable_feasible_width_rad': np.array(stable or [1.0] * count, float),
            'stiffness_nm_per_rad': np.array(stiffness or [0.1] * count, float),
            'p_converge': np.array(probabilities, float),
            'region': np.array(regions or [str(Region.STABLE_THEOREM)] * count, object)}


def test_the_criterion_is_the_guaranteed_width_where_the_target_is_guaranteed_and_robust():
    table = _table([0.5, 0.9, 0.7, 0.8], [1.0, 0.5, 0.995, math.nan],
                   [str(Region.STABLE_THEOREM)] * 3 + [str(Region.STABLE_EXACT)])
    score = scores(table, 0.99)
    assert score[0] == 0.5 and math.isnan(score[1]) and score[2] == 0.7 and math.isnan(score[3])
    assert best_designs(table, 0.99, 5).tolist() == [2, 0]
    assert best_designs(table, 0.99, 1).tolist() == [2]


def test_ties_in_width_go_to_the_more_robust_the_wider_stable_set_the_stiffer_the_lower_index():
    table = _table([0.6] * 5, [0.99, 1.0, 1.0, 1.0, 1.0], stable=[2.0, 1.0, 1.0, 1.5, 1.0],
                   stiffness=[0.1, 0.1, 0.1, 0.1, 0.2])
    assert best_designs(table, 0.99, 5).tolist() == [3, 4, 1, 2, 0]


def test_the_pareto_front_holds_the_designs_no_other_beats_in_both():
    width = [0.1, 0.5, 0.4, 0.5, 0.2, math.nan]
    probability = [1.0, 0.8, 0.9, 0.7, 0.95, 1.0]
    assert pareto_front(width, probability).tolist() == [1, 2, 4, 0]


def test_a_designs_parameters_are_the_case_with_its_fields_and_theta_d():
    values = parameters_of(CONFIG, PULLEYS, [0.11, 0.22], 0.3)
    assert values['geometry.d1'] == 0.11 and values['geometry.d2'] == 0.22
    assert values['theta_d'] == 0.3 and values['geometry.b1'] == CONFIG.geometry.b1
    assert config_from_parameters(values).geometry.d2 == 0.22


def test_the_basin_fraction_is_basin_maps_measure_of_the_design():
    row = row_of(0.198, 0.280, angles=20, basin_grid=5, basin_t_end=4.0)
    config = replace(CONFIG, geometry=replace(CONFIG.geometry, d1=0.198, d2=0.280))
    reference = basin_grid(config, analyse(config, with_stable_set=False), (5, 5), t_end=4.0)
    assert row['basin_fraction'] == reference.fraction  # the same code on the same inputs
    assert 0.0 < row['basin_fraction'] <= 1.0
    assert math.isnan(row_of(0.198, 0.280, angles=20)['basin_fraction'])  # not asked
