"""
``musculo_ros.nodes.shutdown``: the forced exit, the second signal, and SIGUSR1.

A node stuck in a callback is the case the forced exit exists for, so the
tests start one: a node run by the package's own ``node_support.run``,
whose one timer callback blocks, either in C code that lets the other
threads run (``time.sleep``) or in a Python loop. A thread of the helper
prints ``stop requested`` once the package's stop event is set, so that
the tests can tell when the first signal was taken. Nothing here sleeps:
every wait is for a line in the process's output or for its exit, with a
deadline that only guards against a hang.
"""

import signal
import subprocess
import sys

from conftest import wait_until
from musculo_ros.nodes import shutdown
from musculo_ros.tools.closed_loop import NodeProcess, ros_arguments
import pytest

# Wall seconds a test waits for an exit or a line before it calls the node hung:
# a guard only, far above the 1.5 s grace on a loaded machine.
HANG_GUARD = 60.0
STUCK_NODE = """
import sys
import threading
import time

from musculo_ros.nodes import shutdown
shutdown.install()
how = sys.argv[1]
if sys.argv[2] == 'no-grace':
    shutdown.GRACE = 3600.0  # only a second signal can end it within the test's guard
from musculo_ros.nodes.node_support import run
from rclpy.node import Node


class Stuck(Node):
    executable = 'stuck'

    def __init__(self):
        super().__init__('stuck')
        self.create_timer(0.01, self.block)

    def block(self):
        print('blocking in a callback', flush=True)
        if how == 'sleep':
            time.sleep(3600.0)  # C code, the interpreter lock released
        while True:
            pass


def say_when_stop_requested():
    shutdown.STOP.wait()
    print('stop requested', flush=True)


threading.Thread(target=say_when_stop_requested, daemon=True).start()
sys.exit(run(Stuck, sys.argv[:1]))
"""
FORCED = 'still running {grace:g} s after {name}; stacks follow, exiting'


class StuckNode:
    """The helper above as a process; its stdout and stderr go to one log file."""

    def __init__(self, log_dir, how, grace='grace'):
        self.log_path = log_dir / f'stuck-{how}-{grace}.log'
        self._log = open(self.log_path, 'w')
        self.process = subprocess.Popen([sys.executable, '-c', STUCK_NODE, how, grace],
                                        stdout=self._log, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL)

    def output(self):
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()

    def wait_for(self, text):
        found = wait_until(lambda: text in self.output() or self.process.poll() is not None,
                           HANG_GUARD)
        assert found and text in self.output(), self.output()

    def exit_status(self):
        try:
            return self.process.wait(HANG_GUARD)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            raise AssertionError(f'still running {HANG_GUARD:g} s after the signal:\n'
                                 f'{self.output()}') from None
        finally:
            self._log.close()


@pytest.fixture
def stuck_nodes(tmp_path):
    started = []

    def start(how, grace='grace'):
        node = StuckNode(tmp_path, how, grace)
        started.append(node)
        return node
    yield start
    for node in started:
        if node.process.poll() is None:
            node.process.kill()
            node.process.wait()


@pytest.mark.parametrize('how,sig', [('sleep', signal.SIGTERM), ('sleep', signal.SIGINT),
                                     ('python', signal.SIGTERM)])
def test_a_node_stuck_in_a_callback_exits_1_with_every_threads_stack(stuck_nodes, how, sig):
    node = stuck_nodes(how)
    node.wait_for('blocking in a callback')
    node.process.send_signal(sig)
    # Ended by itself, not by the guard: the grace ran out.
    assert node.exit_status() == shutdown.FORCED_EXIT == 1
    output = node.output()
    assert 'stop requested' in output  # the signal was taken as a stop first
    message = FORCED.format(grace=shutdown.GRACE, name=signal.Signals(sig).name)
    assert message == f'still running 1.5 s after {signal.Signals(sig).name}; stacks follow, ' \
                      'exiting'
    assert message in output
    stacks = output.split(message, 1)[1]
    # Every thread: the stuck callback (inside the spin loop of run) and the
    # thread that watches the signals.
    assert stacks.count('(most recent call first)') >= 2
    assert 'in block' in stacks and 'in run' in stacks
    assert 'in _force_exit_later' in stacks
    assert 'Traceback' not in output


@pytest.mark.parametrize('first,second', [(signal.SIGINT, signal.SIGINT),
                                          (signal.SIGTERM, signal.SIGINT)])
def test_a_second_signal_ends_a_stopping_node_at_once(stuck_nodes, first, second):
    # The grace is an hour here: the test's guard would end the node long before
    # a forced exit, so only the second signal can have ended it.
    node = stuck_nodes('sleep', 'no-grace')
    node.wait_for('blocking in a callback')
    node.process.send_signal(first)
    node.wait_for('stop requested')
    node.process.send_signal(second)
    assert node.exit_status() == shutdown.FORCED_EXIT
    output = node.output()
    assert f'second {signal.Signals(second).name}: exiting now' in output
    assert 'still running' not in output and '(most recent call first)' not in output


def test_sigusr1_prints_the_stacks_of_a_stuck_node_which_then_stops_as_usual(stuck_nodes):
    node = stuck_nodes('sleep')
    node.wait_for('blocking in a callback')
    node.process.send_signal(signal.SIGUSR1)
    node.wait_for('in block')
    assert node.process.poll() is None  # a dump, not a stop
    assert 'stop requested' not in node.output()
    node.process.send_signal(signal.SIGTERM)
    assert node.exit_status() == shutdown.FORCED_EXIT


@pytest.mark.node_processes
def test_sigusr1_prints_every_threads_stack_of_a_working_node_and_it_goes_on(tmp_path):
    # An installed node at work: the dump goes into its output and it keeps running,
    # then stops cleanly.
    node = NodeProcess('sim_rig', ros_arguments(rate=200.0), log_dir=tmp_path)
    try:
        assert wait_until(lambda: 'simulating eq:peq' in node.output()
                          or node.process.poll() is not None, HANG_GUARD), node.output()
        node.process.send_signal(signal.SIGUSR1)
        assert wait_until(lambda: 'in _watch' in node.output(), HANG_GUARD), node.output()
        output = node.output()
        assert output.count('(most recent call first)') >= 2
        assert 'in run' in output  # the main thread, in the spin loop
        assert node.process.poll() is None
    finally:
        code = node.stop(signal.SIGINT, HANG_GUARD)
    assert code == 0, node.output()
    assert 'still running' not in node.output()
