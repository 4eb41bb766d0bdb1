"""Shared fixtures: paper cases, the install tree, DDS isolation for node tests."""

import os
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent
PAPER_CASES = ('paper_sim_stable', 'paper_sim_unstable', 'paper_rig_stable', 'paper_rig_unstable')


def pytest_configure(config):
    # Every run talks DDS on loopback only, in a domain of its own, so that
    # parallel runs (and other developers' runs) never see each other.
    # The domain is claimed, not drawn: a soak, a benchmark or a second test
    # run on the same machine never shares it (musculo_ros/tools/domains.py).
    # Each pytest-xdist worker runs this hook in its own process, so each
    # claims a domain of its own: two workers never hear each other's nodes.
    # A domain given in MUSCULO_ROS_TEST_DOMAIN goes to one process only (the
    # serial run, or the first worker gw0); the other workers claim theirs.
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    worker = os.environ.get('PYTEST_XDIST_WORKER', 'gw0')
    if 'MUSCULO_ROS_TEST_DOMAIN' in os.environ and worker == 'gw0':
        os.environ['ROS_DOMAIN_ID'] = os.environ['MUSCULO_ROS_TEST_DOMAIN']
    else:
        from musculo_ros.tools.domains import claim_domain
        os.environ['ROS_DOMAIN_ID'] = str(claim_domain())


# The marker of tests that start the package's node processes (registered in
# pytest.ini): `make test` runs them in a phase of their own, in one process,
# after the rest ran on two pytest-xdist workers. Several node processes talking
# DDS are what a second worker beside them made fail under load.
NODE_PROCESSES = 'node_processes'


def unmarked_node_process(nodeid):
    """Return the failure of a test that starts a NodeProcess without the marker."""
    return (f'{nodeid} starts a NodeProcess but is not marked {NODE_PROCESSES}: '
            f'mark it (pytest.mark.{NODE_PROCESSES}, or pytestmark for its module) '
            'so that make test runs it in the node-process phase, in one process')


@pytest.fixture(autouse=True)
def no_node_left_running(request, monkeypatch):
    """
    Fail a test that starts a node process unmarked; stop every node it left running.

    A node left behind goes on talking in the run's domain and would be heard by
    the tests after it. Processes a module's fixture starts are that fixture's
    (set up before this fixture, so neither tracked nor checked here: none does).
    Only NodeProcess is checked: a test that starts a node executable itself
    (subprocess.Popen) must carry the marker without this check's help.
    """
    from musculo_ros.tools import closed_loop
    started = []
    start = closed_loop.NodeProcess.__init__
    marked = request.node.get_closest_marker(NODE_PROCESSES) is not None

    def tracked(node, *args, **kwargs):
        if not marked:  # before the process starts: an unmarked test starts none
            pytest.fail(unmarked_node_process(request.node.nodeid), pytrace=False)
        start(node, *args, **kwargs)
        started.append(node)
    monkeypatch.setattr(closed_loop.NodeProcess, '__init__', tracked)
    yield
    for node in started:
        if node.process.poll() is None:
            node.stop()


@pytest.fixture(scope='session')
def config_dir():
    return REPO / 'config'


@pytest.fixture(scope='session')
def paper_config(config_dir):
    from musculo_ros.core.config import config_from_file

    def load(case):
        return config_from_file(str(config_dir / f'{case}.yaml'))
    return load


def executable(name):
    """Resolve an executable of the package exactly as ``ros2 run musculo_ros NAME`` does."""
    from ament_index_python.packages import get_package_prefix
    path = pathlib.Path(get_package_prefix('musculo_ros')) / 'lib' / 'musculo_ros' / name
    assert path.is_file(), f'{path} is not installed'
    assert os.access(path, os.X_OK), f'{path} is not executable'
    return str(path)


# --- in-process node tests ------------------------------------------------------
# Where DDS between processes is not what is tested, a node runs in the test's
# own process, in a context of its own, spun with a probe node that publishes
# to it and listens to it. Waits have deadlines; nothing sleeps.

DEADLINE = 20.0  # wall seconds: generous, a loaded CI machine is slow


def wait_until(predicate, timeout=DEADLINE, interval=0.05):
    """
    Wait for ``predicate()`` (a file appearing, a line in a log) up to ``timeout`` s.

    For what no DDS spin can tell: the one place tests poll the file system.
    """
    import time
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() >= deadline:
            return False
        time.sleep(interval)
    return True


class InProcess:
    """A context, an executor, and helpers to spin nodes in the test process."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes = []

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, node_class, **parameters):
        """Create ``node_class`` here with ``parameters`` (``a__b`` for ``a.b``) overridden."""
        from rclpy.parameter import Parameter
        overrides = [Parameter(name.replace('__', '.'), value=value)
                     for name, value in parameters.items()]
        return self.add(node_class(context=self.context, parameter_overrides=overrides))

    def probe(self, name='probe'):
        """Return a bare node to publish and subscribe with."""
        from rclpy.node import Node
        return self.add(Node(name, context=self.context))

    def spin_until(self, predicate, timeout=DEADLINE):
        """Spin until ``predicate()`` holds or ``timeout`` wall seconds pass; return it."""
        import time
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
            if predicate():
                return True
        return bool(predicate())

    def close(self):
        import gc
        import rclpy
        self.executor.shutdown()
        gc.collect()
        for node in self.nodes:
            node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def in_process():
    harness = InProcess()
    yield harness
    harness.close()


class Inbox:
    """Keeps the messages a subscription to one of the package's topics receives."""

    def __init__(self, node, topic):
        from musculo_ros.nodes import topics
        self.messages = []
        topics.subscription(node, topic, self.messages.append)

    @property
    def last(self):
        return self.messages[-1] if self.messages else None

    def __len__(self):
        return len(self.messages)


@pytest.fixture
def observer():
    """Yield the demo's observer node, in a context of its own, for tests over DDS."""
    import rclpy
    from musculo_ros.tools.closed_loop import Observer
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Observer(context=context)
    yield node
    node.destroy_node()
    rclpy.shutdown(context=context)
