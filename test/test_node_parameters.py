"""The parameter registry: one spec a name, so that one ``/**`` file serves every node."""

from conftest import REPO
from musculo_ros.core import node_parameters
from musculo_ros.core.config import (check_value, config_from_parameters, load_parameter_file,
                                     ParamSpec, RIG_PARAMETERS)
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import _register, SPECS, specs
import pytest
import yaml

# Every tuple of specs a node declares, by the name the module gives it.
TUPLES = {name: value for name, value in vars(node_parameters).items()
          if name.endswith('_PARAMETERS') and isinstance(value, tuple)}
TUPLES['RIG_PARAMETERS'] = RIG_PARAMETERS
SHIPPED = sorted(path.name for path in (REPO / 'config').glob('*.yaml'))


def test_every_name_has_one_spec():
    assert {'COMMANDER_PARAMETERS', 'SIM_RIG_PARAMETERS', 'MONITOR_PARAMETERS',
            'ENCODER_DRIVER_PARAMETERS', 'RECORDER_PARAMETERS'} <= set(TUPLES)
    for group, specs_of_group in TUPLES.items():
        names = [spec.name for spec in specs_of_group]
        assert len(names) == len(set(names)), f'{group} declares a name twice'
        for spec in specs_of_group:
            assert SPECS[spec.name] is spec, f'{group}: a second spec of {spec.name}'
    assert node_parameters.ALL_PARAMETERS == tuple(SPECS.values())


def test_a_second_spec_of_a_name_is_refused():
    rate = ParamSpec('diagnostic_rate', 2.0, 'Hz', 'statuses a second', 0.1, 10.0)
    assert _register((rate,), (rate,)) == {'diagnostic_rate': rate}  # one spec, two nodes
    other = ParamSpec('diagnostic_rate', 2.0, 'Hz', 'statuses a second', 1.0, 10.0)
    with pytest.raises(ValueError, match='diagnostic_rate: two specs'):
        _register((rate,), (other,))


def test_the_shared_names_are_one_spec_in_each_node():
    rate, = specs('diagnostic_rate')
    assert (rate.default, rate.minimum, rate.maximum) == (2.0, 0.1, 10.0)
    for group in ('MONITOR_PARAMETERS', 'ENCODER_DRIVER_PARAMETERS', 'RECORDER_PARAMETERS'):
        assert rate in TUPLES[group]
    for group in ('SIM_RIG_PARAMETERS', 'ENCODER_DRIVER_PARAMETERS'):
        assert SPECS['joint_name'] in TUPLES[group]
    # The monitor takes the encoder's resolution from the encoder's own spec.
    assert SPECS['encoder.counts_per_revolution'] in TUPLES['MONITOR_PARAMETERS']
    with pytest.raises(KeyError):
        specs('thetad')


@pytest.mark.parametrize('group', sorted(TUPLES))
@pytest.mark.parametrize('name', SHIPPED)
def test_every_shipped_parameter_file_is_taken_by_every_nodes_specs(name, group):
    values = load_parameter_file(str(REPO / 'config' / name))
    assert set(values) <= set(SPECS), f'{name}: names no node declares'
    for spec in TUPLES[group]:
        if spec.name in values:
            check_value(spec, values[spec.name])
    if group == 'RIG_PARAMETERS':
        config_from_parameters(values)


def _every_parameter(tmp_path, **changes):
    """Write a ``/**`` file of every parameter at its default but for ``changes``."""
    values = {name: list(spec.default) if isinstance(spec.default, (list, tuple))
              else spec.default for name, spec in SPECS.items()}
    values.update(changes)
    tree = {}
    for name, value in values.items():  # nested, as the shipped files are written
        *groups, leaf = name.split('.')
        branch = tree
        for group in groups:
            branch = branch.setdefault(group, {})
        branch[leaf] = value
    path = tmp_path / 'every.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': tree}}))
    assert load_parameter_file(str(path)) == values
    return path


def test_a_star_file_with_diagnostic_rate_0_5_is_taken_by_every_node(tmp_path):
    # Each node as `ros2 run ... --params-file` starts it: rcl reads the file,
    # and the node's own checks (descriptor ranges, check_value, unknown names) run.
    import rclpy
    from musculo_ros.nodes.commander import Commander
    from musculo_ros.nodes.encoder_driver import EncoderDriver
    from musculo_ros.nodes.recorder import Recorder
    from musculo_ros.nodes.sim_rig import SimRig
    from musculo_ros.nodes.stability_monitor import StabilityMonitor
    path = _every_parameter(tmp_path, diagnostic_rate=0.5, autostart=False,
                            output=str(tmp_path / 'bag'))
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=context)
    nodes = []
    try:
        for node_class in (Commander, SimRig, StabilityMonitor, EncoderDriver, Recorder):
            nodes.append(node_class(context=context))
        for node in nodes:
            if node.has_parameter('diagnostic_rate'):
                assert node.get_parameter('diagnostic_rate').value == 0.5, node.get_name()
        assert sum(node.has_parameter('diagnostic_rate') for node in nodes) == 3
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=context)


def test_a_star_file_with_a_rate_out_of_the_one_range_is_refused_by_name(tmp_path):
    import rclpy
    from musculo_ros.nodes.stability_monitor import StabilityMonitor
    path = _every_parameter(tmp_path, diagnostic_rate=0.05)
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=context)
    try:
        with pytest.raises(InvalidParameter, match=r'must lie in \[0.1, 10\] Hz') as refused:
            StabilityMonitor(context=context)
        assert refused.value.parameter == 'diagnostic_rate'
    finally:
        rclpy.shutdown(context=context)
