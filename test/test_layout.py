"""The architecture, checked: a core free of ROS, importable nodes, light entry points."""

import ast
import importlib
import json
import pathlib
import pkgutil
import subprocess
import sys

from conftest import REPO
import musculo_ros
import musculo_ros.bag
import musculo_ros.can
import musculo_ros.core
import musculo_ros.nodes
import musculo_ros.peers
import musculo_ros.tools
import pytest

# Top-level names of the ROS Python stack that the core must do without.
ROS_MODULES = ('rcl_interfaces', 'sensor_msgs', 'std_msgs', 'diagnostic_msgs',
               'builtin_interfaces', 'rosgraph_msgs', 'lifecycle_msgs', 'std_srvs')
# And the bag library: bags are read and written in musculo_ros.bag only.
BAG_LIBRARIES = ('rosbags', 'mcap')
CORE_MODULES = ('bag_analysis', 'basin', 'basin_rules', 'batch', 'config', 'convergence',
                'design_map', 'design_space', 'dynamics', 'encoder', 'errors', 'fit',
                'integration', 'joint_state_bytes', 'model',
                'monitor_rules', 'node_parameters', 'observation', 'onset', 'penalty_limit',
                'ramp', 'recorded_run', 'recording', 'rig_description', 'rig_layout', 'rig_scene',
                'run_analysis', 'sim_schedule', 'stability', 'step_measures', 'vocabulary', 'wire')
BAG_MODULES = ('format', 'reader', 'synthetic', 'writer')
CAN_MODULES = ('bus', 'cia406', 'link', 'protocols', 'sim_encoder')
PEER_MODULES = ('mujoco_rig',)
NODE_MODULES = ('commander', 'encoder_driver', 'entry_points', 'foxglove_view', 'node_support',
                'recorder', 'rig_view', 'shutdown', 'sim_rig', 'stability_monitor', 'topics')
TOOL_MODULES = ('analyze_bag', 'arguments', 'basin_map', 'closed_loop', 'closed_loop_demo',
                'domains', 'figures', 'output_files', 'progress', 'rig_description',
                'stability_map', 'stability_report', 'view_snapshot')
TESTED_CORE_MODULES = ('model', 'stability', 'dynamics', 'convergence', 'config',
                       'monitor_rules', 'ramp', 'encoder', 'batch', 'basin', 'penalty_limit',
                       'recording', 'rig_layout', 'design_map', 'run_analysis',
                       'node_parameters', 'sim_schedule', 'integration', 'fit', 'vocabulary',
                       'basin_rules', 'onset', 'wire', 'recorded_run', 'bag_analysis',
                       'observation', 'step_measures', 'rig_description', 'rig_scene',
                       'design_space', 'joint_state_bytes')

# Run in a fresh interpreter: make the ROS stack (and what else is BLOCKED)
# unimportable, import every module of PACKAGES, then show that the block
# works on the nodes.
WITHOUT_ROS = """
import importlib, json, pkgutil, sys

BLOCKED = {blocked!r}


class NoRos:
    def find_spec(self, name, path=None, target=None):
        top = name.partition('.')[0]
        if top.startswith('rclpy') or top in BLOCKED:
            raise ImportError(f'{{name}} is blocked')
        return None


already = sorted(m for m in sys.modules
                 if m.partition('.')[0].startswith('rclpy') or m.partition('.')[0] in BLOCKED)
sys.meta_path.insert(0, NoRos())
import musculo_ros
PACKAGES = [importlib.import_module(name) for name in {packages!r}]
imported = []
for package in PACKAGES:
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + '.'):
        importlib.import_module(info.name)
        imported.append(info.name)
try:
    import musculo_ros.nodes.topics  # noqa: F401
    nodes_blocked = False
except ImportError:
    nodes_blocked = True
print(json.dumps({{'already': already, 'imported': imported, 'nodes_blocked': nodes_blocked,
                  'file': musculo_ros.__file__}}))
"""

LIGHT = """
import json, sys
import musculo_ros.nodes.shutdown, musculo_ros.nodes.entry_points
heavy = sorted(m for m in sys.modules if m.partition('.')[0] in ('rclpy', 'numpy', 'scipy'))
print(json.dumps({'heavy': heavy, 'file': musculo_ros.__file__}))
"""


def run_python(code):
    """Run ``code`` in a fresh interpreter of this environment; return its JSON output."""
    # Run from / so that the source tree (the current directory of `make test`)
    # cannot shadow the installed package.
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60, cwd='/')
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    # The same musculo_ros as these tests, whichever tree that is.
    assert pathlib.Path(result['file']).resolve() == pathlib.Path(musculo_ros.__file__).resolve()
    return result


def modules_of(package):
    return sorted(info.name for info in pkgutil.iter_modules(package.__path__))


def test_the_core_the_can_codecs_and_the_peers_import_without_ros_or_the_bag_library():
    packages = (musculo_ros.core, musculo_ros.can, musculo_ros.peers)
    result = run_python(WITHOUT_ROS.format(blocked=ROS_MODULES + BAG_LIBRARIES,
                                           packages=[p.__name__ for p in packages]))
    assert result['already'] == []  # nothing of ROS loaded before the block
    imported = set(result['imported'])
    assert imported == {f'{package.__name__}.{m}' for package in packages
                        for m in modules_of(package)}
    assert {f'musculo_ros.core.{m}' for m in CORE_MODULES} <= imported
    assert {f'musculo_ros.can.{m}' for m in CAN_MODULES} <= imported
    assert {f'musculo_ros.peers.{m}' for m in PEER_MODULES} <= imported
    assert result['nodes_blocked'], 'the block let musculo_ros.nodes.topics import ROS'


def test_the_bag_layer_imports_without_ros():
    result = run_python(WITHOUT_ROS.format(blocked=ROS_MODULES, packages=['musculo_ros.bag']))
    assert result['already'] == []
    assert set(result['imported']) == {f'musculo_ros.bag.{m}'
                                       for m in modules_of(musculo_ros.bag)}
    assert {f'musculo_ros.bag.{m}' for m in BAG_MODULES} <= set(result['imported'])
    assert result['nodes_blocked']


def test_the_wire_contracts_parsers_import_no_message_package():
    # Not merely importable without ROS: wire.py names no message type at all.
    source = pathlib.Path(importlib.import_module('musculo_ros.core.wire').__file__)
    imported = set()
    for node in ast.walk(ast.parse(source.read_text())):
        if isinstance(node, ast.Import):
            imported.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module)
    outside = {name for name in imported if name.partition('.')[0] not in sys.stdlib_module_names}
    assert outside and all(name.startswith('musculo_ros.core.') for name in outside), outside


def test_the_packages_hold_the_modules_of_the_layout():
    assert set(CORE_MODULES) <= set(modules_of(musculo_ros.core))
    assert set(CAN_MODULES) <= set(modules_of(musculo_ros.can))
    assert set(BAG_MODULES) <= set(modules_of(musculo_ros.bag))
    assert set(PEER_MODULES) <= set(modules_of(musculo_ros.peers))
    assert set(NODE_MODULES) <= set(modules_of(musculo_ros.nodes))
    assert set(TOOL_MODULES) <= set(modules_of(musculo_ros.tools))


@pytest.mark.parametrize('name', [f'musculo_ros.nodes.{m}' for m in modules_of(musculo_ros.nodes)]
                         + [f'musculo_ros.tools.{m}' for m in modules_of(musculo_ros.tools)])
def test_every_node_and_tool_module_imports(name):
    module = importlib.import_module(name)
    assert module.__doc__


def test_the_entry_points_stay_light():
    # The stop handlers go in before rclpy, numpy and scipy load.
    assert run_python(LIGHT)['heavy'] == []


@pytest.mark.parametrize('module', TESTED_CORE_MODULES)
def test_core_modules_have_their_test_files(module):
    assert module in modules_of(musculo_ros.core)
    assert (REPO / 'test' / f'test_{module}.py').is_file()


@pytest.mark.parametrize('module', ('cia406', 'protocols', 'bus', 'link', 'sim_encoder'))
def test_can_modules_have_their_test_files(module):
    assert module in modules_of(musculo_ros.can)
    assert (REPO / 'test' / f'test_{module}.py').is_file()


@pytest.mark.parametrize('module', BAG_MODULES)
def test_bag_modules_have_their_test_files(module):
    assert module in modules_of(musculo_ros.bag)
    assert (REPO / 'test' / f'test_{module}.py').is_file()


@pytest.mark.parametrize('module', PEER_MODULES)
def test_peer_modules_have_their_test_files(module):
    assert module in modules_of(musculo_ros.peers)
    assert (REPO / 'test' / f'test_{module}.py').is_file()
