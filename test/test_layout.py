"""The architecture, checked: a core free of ROS, importable nodes, light entry points."""

import ast
import importlib
import json
import pathlib
import pkgutil
import re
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
# Every subpackage: each module of them is checked below, found in the package
# itself, so that a new module cannot be left out of any check.
PACKAGES = (musculo_ros.core, musculo_ros.can, musculo_ros.bag, musculo_ros.peers,
            musculo_ros.nodes, musculo_ros.tools)
# The modules without a test file of their own, and why.
UNTESTED = {
    'musculo_ros.core.errors': 'one exception class, tested where each module raises it',
}
# The module table: a line per module, its path first, its test file last.
LAYOUT = REPO / 'docs' / 'layout.md'
LAYOUT_LINE = re.compile(r'^musculo_ros/(\w+)/(\w+)\.py\s.*?(?:\s(test/test_\w+\.py))?\s*$')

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


def every_module():
    """Return the full names of every module of PACKAGES."""
    return [f'{package.__name__}.{m}' for package in PACKAGES for m in modules_of(package)]


def layout_table():
    """Return ``{module: its test file or None}`` of the module table of docs/layout.md."""
    table = {}
    for line in LAYOUT.read_text().splitlines():
        match = LAYOUT_LINE.match(line)
        if match:
            package, module, test = match.groups()
            table[f'musculo_ros.{package}.{module}'] = test
    return table


def test_the_core_the_can_codecs_and_the_peers_import_without_ros_or_the_bag_library():
    packages = (musculo_ros.core, musculo_ros.can, musculo_ros.peers)
    result = run_python(WITHOUT_ROS.format(blocked=ROS_MODULES + BAG_LIBRARIES,
                                           packages=[p.__name__ for p in packages]))
    assert result['already'] == []  # nothing of ROS loaded before the block
    imported = set(result['imported'])
    assert imported == {f'{package.__name__}.{m}' for package in packages
                        for m in modules_of(package)}
    assert result['nodes_blocked'], 'the block let musculo_ros.nodes.topics import ROS'


def test_the_bag_layer_imports_without_ros():
    result = run_python(WITHOUT_ROS.format(blocked=ROS_MODULES, packages=['musculo_ros.bag']))
    assert result['already'] == []
    assert set(result['imported']) == {f'musculo_ros.bag.{m}'
                                       for m in modules_of(musculo_ros.bag)}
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


def test_the_layout_names_every_module_of_the_packages_and_no_other():
    # docs/layout.md's table is the map of the package: a module added or
    # removed must be added to it or taken out of it.
    table, modules = set(layout_table()), set(every_module())
    assert modules - table == set(), f'modules missing from {LAYOUT.name}'
    assert table - modules == set(), f'{LAYOUT.name} names modules that do not exist'


@pytest.mark.parametrize('name', [f'musculo_ros.nodes.{m}' for m in modules_of(musculo_ros.nodes)]
                         + [f'musculo_ros.tools.{m}' for m in modules_of(musculo_ros.tools)])
def test_every_node_and_tool_module_imports(name):
    module = importlib.import_module(name)
    assert module.__doc__


def test_the_entry_points_stay_light():
    # The stop handlers go in before rclpy, numpy and scipy load.
    assert run_python(LIGHT)['heavy'] == []


@pytest.mark.parametrize('module', [m for m in every_module() if m not in UNTESTED])
def test_every_module_has_its_test_file(module):
    test = f'test/test_{module.rpartition(".")[2]}.py'
    assert (REPO / test).is_file()
    # And the layout's table names it.
    assert layout_table().get(module) == test


@pytest.mark.parametrize('module', sorted(UNTESTED))
def test_the_modules_without_a_test_file_exist_and_have_none(module):
    assert module in every_module()
    assert not (REPO / 'test' / f'test_{module.rpartition(".")[2]}.py').is_file()
