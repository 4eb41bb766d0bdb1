"""The install tree that ``ros2 run`` and ``ros2 launch`` rely on."""

import ast
import json
import os
import pathlib

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from conftest import executable, REPO
import musculo_ros
from musculo_ros.core.config import command_line_theta_d
import pytest
import yaml

EXECUTABLES = ('sim_rig', 'commander', 'stability_monitor', 'stability_report',
               'closed_loop_demo', 'encoder_driver', 'basin_map', 'recorder', 'stability_map',
               'analyze_bag', 'rig_view', 'rig_description', 'design_sweep')


def test_tests_run_against_the_install_tree():
    prefix = pathlib.Path(get_package_prefix('musculo_ros')).resolve()
    assert pathlib.Path(musculo_ros.__file__).resolve().is_relative_to(prefix)


@pytest.mark.parametrize('name', EXECUTABLES)
def test_executables_are_where_ros2_run_looks(name):
    assert executable(name).endswith(os.path.join('lib', 'musculo_ros', name))


def test_share_holds_manifest_config_and_launch():
    share = pathlib.Path(get_package_share_directory('musculo_ros'))
    assert (share / 'package.xml').is_file()
    for source in [*(REPO / 'config').glob('*.yaml'), *(REPO / 'config').glob('*.dbc')]:
        assert (share / 'config' / source.name).read_text() == source.read_text()
    for source in (REPO / 'launch').glob('*.launch.py'):
        assert (share / 'launch' / source.name).read_text() == source.read_text()


def _launch_nodes(path):
    """Return the keyword arguments of every launch_ros Node(...) in a launch file."""
    nodes = []
    for call in ast.walk(ast.parse(path.read_text())):
        name = getattr(getattr(call, 'func', None), 'id', None)
        if isinstance(call, ast.Call) and name in ('Node', 'LifecycleNode'):
            nodes.append({kw.arg: kw.value for kw in call.keywords})
    return nodes


def _launch_arguments(path):
    return {call.args[0].value for call in ast.walk(ast.parse(path.read_text()))
            if isinstance(call, ast.Call) and getattr(call.func, 'id', None) ==
            'DeclareLaunchArgument'}


def test_sim_launch_file_starts_installed_executables_with_installed_config():
    # `launch` cannot be installed here: check what it would resolve instead.
    path = pathlib.Path(get_package_share_directory('musculo_ros')) / 'launch' / 'sim.launch.py'
    _check_launch_file(path, ['commander', 'recorder', 'sim_rig', 'stability_monitor'],
                       {'params_file', 'theta_d', 'use_sim_time', 'record', 'bag'})
    # The default parameter file: evaluate the expression the launch file gives
    # for it (with the real ament index) and check the path it resolves to.
    default = _default_of(path, 'params_file')
    resolved = pathlib.Path(eval(compile(ast.Expression(default), str(path), 'eval'),
                                 {'os': os, 'get_package_share_directory':
                                  get_package_share_directory}))
    assert resolved == (pathlib.Path(get_package_share_directory('musculo_ros')) / 'config'
                        / 'paper_rig_stable.yaml')
    assert resolved.is_file()


def _check_launch_file(path, executables, arguments):
    """Check that ``path`` compiles, starts ``executables`` of ours, and declares ``arguments``."""
    compile(path.read_text(), str(path), 'exec')
    nodes = _launch_nodes(path)
    assert sorted(n['executable'].value for n in nodes) == executables
    for node in nodes:
        assert node['package'].value == 'musculo_ros'
        executable(node['executable'].value)
    assert _launch_arguments(path) == arguments
    _check_recorder(nodes)


def _check_recorder(nodes):
    """Check that the recorder starts only on ``record:=true`` and writes the bag ``bag``."""
    (recorder,) = [n for n in nodes if n['executable'].value == 'recorder']
    condition = recorder['condition']
    assert condition.func.id == 'IfCondition'
    assert ast.unparse(condition.args[0]) == "LaunchConfiguration('record')"
    # As a string: launch_ros would read bag:=1 as an integer and '' as nothing.
    assert ("'output': ParameterValue(LaunchConfiguration('bag'), value_type=str)"
            in ast.unparse(recorder['parameters']))
    for other in nodes:
        assert other is recorder or 'condition' not in other


def _default_of(path, argument):
    """Return the expression of ``argument``'s default_value, through one assignment."""
    tree = ast.parse(path.read_text())
    assignments = {target.id: node.value for node in ast.walk(tree)
                   if isinstance(node, ast.Assign) for target in node.targets
                   if isinstance(target, ast.Name)}
    for call in ast.walk(tree):
        if (isinstance(call, ast.Call) and getattr(call.func, 'id', None) ==
                'DeclareLaunchArgument' and call.args[0].value == argument):
            value = next(kw.value for kw in call.keywords if kw.arg == 'default_value')
            return assignments[value.id] if isinstance(value, ast.Name) else value
    raise AssertionError(f'no DeclareLaunchArgument {argument!r} in {path}')


def _evaluate_default(path, argument):
    """Evaluate ``argument``'s default as the launch file would, with the real ament index."""
    namespace = {'os': os, 'get_package_share_directory': get_package_share_directory}
    namespace['config'] = os.path.join(get_package_share_directory('musculo_ros'), 'config')
    return pathlib.Path(eval(compile(ast.Expression(_default_of(path, argument)), str(path),
                                     'eval'), namespace))


def test_rig_launch_file_starts_the_hardware_path():
    share = pathlib.Path(get_package_share_directory('musculo_ros'))
    path = share / 'launch' / 'rig.launch.py'
    _check_launch_file(path, ['commander', 'encoder_driver', 'recorder', 'stability_monitor'],
                       {'params_file', 'encoder_params', 'theta_d', 'dbc_file', 'record', 'bag'})
    assert _evaluate_default(path, 'dbc_file') == share / 'config' / 'joint_encoder.dbc'
    assert _evaluate_default(path, 'params_file') == share / 'config' / 'paper_rig_stable.yaml'
    assert _evaluate_default(path, 'encoder_params') == share / 'config' / 'encoder_cia406.yaml'
    assert (share / 'config' / 'joint_encoder.dbc').is_file()


def _commander_parameters(path, params_file, theta_d):
    """
    Evaluate the commander's ``parameters`` in launch file ``path`` as launch would.

    ``theta_d`` is the text of ``theta_d:=`` ('' when not given: the
    argument's default), which is what ``LaunchConfiguration('theta_d')``
    performs to; ``params_file`` the path its LaunchConfiguration gives,
    ``sim_time`` False (use_sim_time's default).
    """
    tree = ast.parse(path.read_text())
    assignments = {target.id: ast.unparse(node.value) for node in ast.walk(tree)
                   if isinstance(node, ast.Assign) for target in node.targets
                   if isinstance(target, ast.Name)}
    assert assignments['theta_d'] == "LaunchConfiguration('theta_d')"
    assert assignments['params_file'] == "LaunchConfiguration('params_file')"
    assert _default_of(path, 'theta_d').value == ''
    (commander,) = [n for n in _launch_nodes(path) if n['executable'].value == 'commander']
    performed = [node for node in ast.walk(commander['parameters'])
                 if isinstance(node, ast.Call) and ast.unparse(node) == 'theta_d.perform(context)']
    assert len(performed) == 1, 'the commander reads theta_d:= once, when launched'

    class Perform(ast.NodeTransformer):
        def visit_Call(self, node):
            return ast.Constant(theta_d) if node is performed[0] else self.generic_visit(node)

    expression = ast.Expression(Perform().visit(commander['parameters']))
    expression = ast.fix_missing_locations(expression)
    return eval(compile(expression, str(path), 'eval'),
                {'params_file': str(params_file), 'sim_time': False,
                 'command_line_theta_d': command_line_theta_d})


def _theta_d_of_the_commander_given(parameters, tmp_path):
    """Start the commander with ``parameters`` as launch_ros passes them; return its theta_d."""
    import rclpy
    from musculo_ros.nodes.commander import Commander
    arguments = ['--ros-args']
    for index, entry in enumerate(parameters):
        if isinstance(entry, dict):
            # launch_ros writes a dict to a file under the wildcard node name
            # (the commander is given no namespace) and passes files in order.
            written = tmp_path / f'launch_params_{index}.yaml'
            written.write_text(yaml.safe_dump({'/**': {'ros__parameters': entry}}))
            entry = str(written)
        arguments += ['--params-file', entry]
    context = rclpy.Context()
    rclpy.init(args=arguments, context=context)
    try:
        commander = Commander(context=context)
        try:
            return commander.get_parameter('theta_d').value
        finally:
            commander.destroy_node()
    finally:
        rclpy.shutdown(context=context)


@pytest.mark.parametrize('launch_file', ('sim.launch.py', 'rig.launch.py'))
@pytest.mark.parametrize('given, expected', [('', 0.5), ('0.3', 0.3)])
def test_the_parameter_files_theta_d_holds_unless_theta_d_is_given(launch_file, given, expected,
                                                                   config_dir, tmp_path):
    source = (config_dir / 'paper_rig_stable.yaml').read_text()
    line = '    theta_d: 0.2617993877991494   # pi/12 rad\n'
    assert source.count(line) == 1
    params_file = tmp_path / 'theta_d_0.5.yaml'
    params_file.write_text(source.replace(line, '    theta_d: 0.5\n'))
    path = pathlib.Path(get_package_share_directory('musculo_ros')) / 'launch' / launch_file
    parameters = _commander_parameters(path, params_file, given)
    assert parameters[0] == str(params_file)
    assert _theta_d_of_the_commander_given(parameters, tmp_path) == expected


def test_view_launch_file_starts_the_view_beside_robot_state_publisher_and_rviz():
    share = pathlib.Path(get_package_share_directory('musculo_ros'))
    path = share / 'launch' / 'view.launch.py'
    compile(path.read_text(), str(path), 'exec')
    nodes = {n['executable'].value: n for n in _launch_nodes(path)}
    assert sorted(nodes) == ['rig_view', 'robot_state_publisher', 'rqt_plot', 'rviz2']
    assert {n['package'].value for n in nodes.values()} == {
        'musculo_ros', 'robot_state_publisher', 'rviz2', 'rqt_plot'}
    executable('rig_view')
    executable('rig_description')  # what robot_state_publisher's URDF comes from
    assert _launch_arguments(path) == {'params_file', 'rviz', 'plot', 'foxglove'}
    # robot_state_publisher publishes /robot_description there, so rig_view does not.
    assert "'publish_description': False" in ast.unparse(nodes['rig_view']['parameters'])
    assert "'rig_description'" in path.read_text()
    assert (share / 'rviz' / 'rig.rviz').is_file()


def test_the_rviz_and_foxglove_files_are_installed_and_show_what_the_package_publishes():
    share = pathlib.Path(get_package_share_directory('musculo_ros'))
    for name in ('rviz/rig.rviz', 'foxglove/rig_layout.json'):
        assert (share / name).read_text() == (REPO / name).read_text()
    rviz = yaml.safe_load((share / 'rviz' / 'rig.rviz').read_text())
    manager = rviz['Visualization Manager']
    assert manager['Global Options']['Fixed Frame'] == 'rig_base'
    displays = {d['Class']: d for d in manager['Displays']}
    model = displays['rviz_default_plugins/RobotModel']
    assert model['Description Topic']['Value'] == '/robot_description'
    assert model['Description Topic']['Durability Policy'] == 'Transient Local'
    assert displays['rviz_default_plugins/MarkerArray']['Topic']['Value'] == '/rig_markers'
    layout = json.loads((share / 'foxglove' / 'rig_layout.json').read_text())
    panels = layout['configById']
    # Every topic a panel names is one that rig_view, its Foxglove server or the
    # other nodes publish.
    from musculo_ros.nodes import foxglove_view
    published = {'/joint_states', '/theta_d', '/tension_setpoints', '/diagnostics',
                 '/rig_markers', '/robot_description', foxglove_view.SCENE_TOPIC,
                 *foxglove_view.SCHEMAS}
    named = set(panels['3D!rig']['topics'])
    named |= {path['value'].split('.')[0] for panel in panels.values()
              for path in panel.get('paths', [])}
    named.add(panels['DiagnosticSummary!diagnostics']['topicToRender'])
    assert named <= published, named - published
    assert {'/rig_scene', '/rig_markers'} <= set(panels['3D!rig']['topics'])
    assert panels['3D!rig']['followTf'] == 'rig_base'
