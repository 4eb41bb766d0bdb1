"""Parameter files, defaults and the one parser of parameters."""

import math

from conftest import PAPER_CASES
from musculo_ros.core.config import (command_line_theta_d, config_from_file,
                                     config_from_parameters, default_parameters,
                                     load_parameter_file, RIG_PARAMETERS)
from musculo_ros.core.errors import InvalidParameter
import pytest


def test_defaults_are_the_experiments_stable_arrangement(config_dir):
    from_file = load_parameter_file(str(config_dir / 'paper_rig_stable.yaml'))
    defaults = default_parameters()
    for name, value in defaults.items():
        if name == 'analysis.theta0':
            continue
        assert from_file[name] == pytest.approx(value, rel=1e-15, abs=0), name


@pytest.mark.parametrize('case', PAPER_CASES)
def test_every_case_file_is_complete_and_typed_for_ros(config_dir, case):
    values = load_parameter_file(str(config_dir / f'{case}.yaml'))
    for spec in RIG_PARAMETERS:
        assert spec.name in values, spec.name
        # rclpy refuses an integer override of a double parameter.
        assert type(values[spec.name]) is spec.kind, spec.name


def test_paper_values_in_si_units(paper_config):
    sim = paper_config('paper_sim_stable')
    assert sim.geometry.L0 == 0.070
    assert sim.geometry.L0 - sim.geometry.b2 == pytest.approx(2 * math.sqrt(2) * 0.030)
    assert sim.dynamics.theta_min == pytest.approx(-math.pi / 180)
    assert sim.dynamics.theta_max == pytest.approx(41 * math.pi / 180)
    assert sim.theta0 == pytest.approx(math.pi / 18)
    rig = paper_config('paper_rig_unstable')
    assert (rig.geometry.d1, rig.geometry.d2) == (0.015, 0.015)
    assert rig.theta0 == pytest.approx(-5 * math.pi / 18)
    assert rig.dynamics.theta_min < rig.theta0 < rig.dynamics.theta_max


def test_missing_parameters_take_defaults_for_nodes():
    config = config_from_parameters({'theta_d': 0.3})
    assert config.theta_d == 0.3
    assert config.geometry.d1 == 0.198


@pytest.mark.parametrize('name,value,message', [
    ('control.muscle1_tension', 0.0, 'must be a positive tension'),
    ('control.max_tension', 5.0, 'must be at least control.muscle1_tension'),
    ('dynamics.theta_max', -1.5, 'must exceed dynamics.theta_min'),
    ('theta0', 3.0, 'must lie in the joint range'),
    ('omega0', 'fast', 'must be a floating-point number'),
    ('dynamics.inertia', True, 'must be a floating-point number'),
])
def test_parameter_errors_name_the_parameter(name, value, message):
    with pytest.raises(InvalidParameter) as error:
        config_from_parameters({name: value})
    assert error.value.parameter == name
    assert message in str(error.value)


def test_with_theta_d_rechecks(paper_config):
    config = paper_config('paper_sim_stable')
    assert config.with_theta_d(0.3).theta_d == 0.3
    with pytest.raises(InvalidParameter, match='theta_d'):
        config.with_theta_d(1.0)


def test_strict_file_reading_for_reports(config_dir, tmp_path):
    path = tmp_path / 'partial.yaml'
    path.write_text('/**:\n  ros__parameters:\n    theta_d: 0.2\n')
    with pytest.raises(InvalidParameter, match='geometry.L0: is missing'):
        config_from_file(str(path))


def test_a_launch_files_theta_d_goes_in_only_when_given():
    assert command_line_theta_d('') == []
    assert command_line_theta_d('0.3') == [{'theta_d': 0.3}]
    assert command_line_theta_d('1') == [{'theta_d': 1.0}]


@pytest.mark.parametrize('text, message', [('abc', "must be a number in rad, got 'abc'"),
                                           ('4', 'must lie in'), ('nan', 'must be finite')])
def test_a_launch_files_bad_theta_d_is_refused_by_name(text, message):
    with pytest.raises(InvalidParameter, match=message) as refused:
        command_line_theta_d(text)
    assert refused.value.parameter == 'theta_d'
