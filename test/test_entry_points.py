"""
The installed executables as processes: start-up errors, and stopping at any moment.

Each is resolved as ``ros2 run musculo_ros <exe>`` resolves it. A node
must stop within 2 s of SIGINT or SIGTERM whenever it comes: during
start-up, during discovery, while it works. The harness of these tests
starts the nodes with both signals blocked (as NodeProcess does), so a
signal sent while the interpreter itself is starting waits for the node's
own handler; a test below also sends one with nothing blocked.
"""

import os
import random
import signal
import subprocess
import sys
import time

from conftest import executable, wait_until
from musculo_ros.tools.closed_loop import NodeProcess, ros_arguments
import pytest

# The node executables as processes, nearly every test (the marker's check, in
# conftest.py, sees NodeProcess only; the Popen of an executable here is marked
# by this line).
pytestmark = pytest.mark.node_processes

NODES = ('sim_rig', 'commander', 'stability_monitor', 'encoder_driver', 'rig_view')
# Wall seconds before a test calls a node hung: a guard only. A stop within the
# node's grace (1.5 s) shows as exit 0 and no stack dump; a node still running
# after it exits 1 with its stacks (test_shutdown.py): that, not a wall-clock
# bound, is what the tests check.
STOP_WAIT = 30.0
# What a node's forced exit prints (musculo_ros.nodes.shutdown).
FORCED_EXIT_MESSAGE = 'still running'
STACK_DUMP = '(most recent call first)'


def _default_stops():
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, signal.SIG_DFL)


def _blocked_stops():
    # As NodeProcess starts a node: a signal sent while the interpreter is still
    # starting (slow on a loaded machine) waits for the package's own handler.
    _default_stops()
    signal.pthread_sigmask(signal.SIG_BLOCK, (signal.SIGINT, signal.SIGTERM))


def _wait_for_exit(process, timeout=STOP_WAIT):
    try:
        return process.wait(timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
        raise AssertionError(f'still running {timeout} s after the signal') from None


@pytest.mark.parametrize('name', NODES)
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_stop_at_a_random_moment_of_start_up_is_clean(tmp_path, name, sig):
    # Moments from the first instant of the process to past discovery; each node
    # and signal a few times (make soak repeats the whole suite).
    rng = random.Random(f'{name}{sig}')
    for delay in sorted(rng.uniform(0.0, 2.5) for _ in range(3)):
        node = NodeProcess(name, ros_arguments(), log_dir=tmp_path)
        start = time.monotonic()
        while time.monotonic() - start < delay and node.process.poll() is None:
            time.sleep(0.01)  # the random moment itself, not a wait for a condition
        node.process.send_signal(sig)
        code = _wait_for_exit(node.process)
        output = node.output()
        assert code == 0, f'{name} after {delay:.2f} s: exit {code}\n{output}'
        assert 'Traceback' not in output
        assert FORCED_EXIT_MESSAGE not in output and STACK_DUMP not in output


def _catches(pid, number):
    """Return whether process ``pid`` has a handler for signal ``number`` (/proc: SigCgt)."""
    try:
        with open(f'/proc/{pid}/status') as status:
            caught = next(int(line.split()[1], 16) for line in status
                          if line.startswith('SigCgt:'))
    except (FileNotFoundError, ProcessLookupError):
        return False
    return bool(caught >> (number - 1) & 1)


def _start_with_default_stops(name, log):
    # The child starts from the default dispositions: a runner started in the
    # background by a shell without job control ignores SIGINT, and its
    # children would inherit that.
    return subprocess.Popen([executable(name)], stdout=log, stderr=subprocess.STDOUT,
                            preexec_fn=_default_stops)


@pytest.mark.parametrize('name', NODES)
def test_without_the_harness_a_stop_once_the_package_has_the_signals_exits_0(tmp_path, name):
    # Nothing blocked. Python itself never catches SIGTERM: once the process
    # has a handler for it, the package's first line (shutdown.install) has run,
    # and from then on a stop, whenever it comes, is a clean exit 0.
    with open(tmp_path / 'log', 'w') as log:
        process = _start_with_default_stops(name, log)
        assert wait_until(lambda: _catches(process.pid, signal.SIGTERM)
                          or process.poll() is not None, STOP_WAIT)
        process.send_signal(signal.SIGINT)
        code = _wait_for_exit(process)
    output = (tmp_path / 'log').read_text()
    assert code == 0, f'exit {code}\n{output}'
    assert 'Traceback' not in output


@pytest.mark.parametrize('name', NODES)
def test_a_sigint_in_the_interpreters_own_start_ends_it_as_python_does(tmp_path, name):
    # Nothing blocked, and the signal at once: before the package's first line
    # runs, SIGINT meets Python's default. The process ends all the same:
    # killed by SIGINT (before Python has a handler, or for an uncaught
    # KeyboardInterrupt, as Python ends since 3.8), exit 1 with a
    # KeyboardInterrupt (in the interpreter's own start-up imports), or 0 if the
    # package had already taken the signal over.
    with open(tmp_path / 'log', 'w') as log:
        process = _start_with_default_stops(name, log)
        process.send_signal(signal.SIGINT)
        code = _wait_for_exit(process)
    output = (tmp_path / 'log').read_text()
    assert code in (0, -signal.SIGINT, 1), f'exit {code}\n{output}'
    if code == 1:
        assert output.strip().endswith('KeyboardInterrupt'), output
    if code == -signal.SIGINT and output:
        assert output.strip().endswith('KeyboardInterrupt'), output


def test_a_busy_node_stops_within_the_grace_period(tmp_path):
    # A stop while the monitor works (analysing, receiving) is still clean, and
    # within the grace: exit 0, and none of the forced exit's stack dump.
    node = NodeProcess('stability_monitor', ros_arguments(), log_dir=tmp_path)
    sim = NodeProcess('sim_rig', ros_arguments(rate=1000.0), log_dir=tmp_path)
    try:
        assert wait_until(lambda: 'monitoring session' in node.output()
                          or node.process.poll() is not None)
        assert node.process.poll() is None, node.output()
        code = node.stop(signal.SIGTERM, STOP_WAIT)
    finally:
        sim.stop(signal.SIGKILL)
    output = node.output()
    assert code == 0, output
    assert not node.hung
    assert FORCED_EXIT_MESSAGE not in output and STACK_DUMP not in output
    assert 'Traceback' not in output


@pytest.mark.parametrize('name,arguments,message', [
    ('commander', {'theta_d': 2.0}, 'theta_d: must lie inside the joint range'),
    ('commander', {'theta_d': 5.0}, 'theta_d: '),
    ('commander', {'control__max_tension': 7.5}, 'control.max_tension'),
    ('sim_rig', {'rate': 'fast'}, "rate: must be of type double, got 'fast' (string)"),
    ('sim_rig', {'rate': 100}, "rate: must be of type double, got '100' (integer) (write 1.0, "
                               'not 1)'),
    ('commander', {'publish_rate': 0.001}, 'publish_rate: must lie in [0.1, 1000] Hz, got 0.001'),
    ('sim_rig', {'geometry__b1': 0.3}, 'geometry.b1: eq:assum2'),
    ('sim_rig', {'initial_tensions': [1.0, -2.0]}, 'initial_tensions: must be 2 finite'),
    ('stability_monitor', {'tolerance': -1.0}, 'tolerance: '),
    ('rig_view', {'view_rate': 0.0}, 'view_rate: must lie in [0.1, 1000] Hz, got 0.0'),
    ('commander', {'thetad': 0.3}, 'thetad: unknown parameter: no musculo_ros node has it '
                                   '(did you mean theta_d?)'),
    ('sim_rig', {'geometry__LO': 0.3}, 'geometry.LO: unknown parameter'),
    ('sim_rig', {'encoder_output': 'serial'},
     "encoder_output: must be one of joint_states, can, got 'serial'"),
    ('sim_rig', {'rate': 1000.0, 'wake_rate': 1.0},
     'wake_rate: 1 Hz would publish 1000 joint states a wake-up'),
    ('encoder_driver', {'encoder__protocol': 'canopen'},
     "encoder.protocol: must be one of cia406, dbc, got 'canopen'"),
    ('encoder_driver', {'encoder__node_id': 200},
     'encoder.node_id: must lie in [1, 127], got 200'),
    ('encoder_driver', {'encoder__protocol': 'dbc'}, 'encoder.dbc_file: the dbc protocol needs'),
    ('encoder_driver', {'can__options': 'port'}, "can.options: expected name=value, got 'port'"),
    # sim_rig as the rig's encoder names the bus setting that can never work, too.
    ('sim_rig', {'encoder_output': 'can', 'can__interface': 'udp_multicast',
                 'can__options': 'port=99999999'},
     'can.options: python-can refuses the options port=99999999'),
    ('sim_rig', {'encoder_output': 'can', 'can__interface': 'nonexistent_iface'},
     "can.interface: python-can has no interface 'nonexistent_iface'"),
])
def test_bad_parameters_end_the_node_with_one_line(tmp_path, name, arguments, message):
    node = NodeProcess(name, ros_arguments(**arguments), log_dir=tmp_path)
    assert _wait_for_exit(node.process) == 2
    output = node.output()
    assert message in output
    assert 'Traceback' not in output
    assert len(output.strip().splitlines()) == 1, output


@pytest.mark.parametrize('content,message', [
    (None, 'params_file: cannot read'),
    ('/**:\n  ros__parameters:\n    theta_d: [1.0\n', 'is not valid YAML'),
    ('- just a list\n', 'is not a ROS 2 parameter file'),
    ('/**:\n  parameters:\n    theta_d: 0.3\n', "section '/**' has no ros__parameters"),
])
@pytest.mark.parametrize('name', NODES)
def test_a_bad_parameter_file_ends_the_node_with_one_line(tmp_path, name, content, message):
    path = tmp_path / 'case.yaml'
    if content is not None:
        path.write_text(content)
    node = NodeProcess(name, ['--ros-args', '--params-file', str(path)], log_dir=tmp_path)
    assert _wait_for_exit(node.process) == 2
    output = node.output()
    assert message in output and str(path) in output
    assert 'Traceback' not in output
    assert len(output.strip().splitlines()) == 1, output


# The encoder driver of the package, run by the package's own node_support.run
# as its executable runs it, with one difference: its bus (a real python-can
# bus, opened by the package's open_bus) says when its shutdown() has returned.
WATCHED_BUS_DRIVER = """
import os
import sys

from musculo_ros.nodes import shutdown
shutdown.install()
from musculo_ros.can.bus import open_bus
from musculo_ros.nodes.encoder_driver import EncoderDriver
from musculo_ros.nodes.node_support import run


def watched_bus(*args):
    bus = open_bus(*args)
    shut_down = bus.shutdown

    def shutdown_and_say():
        caller = sys._getframe(1).f_code.co_name  # the driver's, not a finaliser's
        shut_down()
        os.write(1, f'{type(bus).__name__} shut down by {caller}\\n'.encode())
    bus.shutdown = shutdown_and_say
    return bus


class WatchedDriver(EncoderDriver):
    def __init__(self):
        super().__init__(bus_factory=watched_bus)


sys.exit(run(WatchedDriver))
"""


def _udp_bus():
    return {'can__interface': 'udp_multicast', 'can__channel': '239.74.200.7',
            'can__options': f'port={random.randint(20000, 60000)},hop_limit=0'}


def test_the_encoder_driver_shuts_its_bus_down_on_sigterm_and_exits_0(tmp_path):
    log_path = tmp_path / 'driver.log'
    with open(log_path, 'w') as log:
        process = subprocess.Popen([sys.executable, '-c', WATCHED_BUS_DRIVER,
                                    *ros_arguments(**_udp_bus())],
                                   stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path)
        try:
            # Up, its bus open, and waiting for an encoder that is not there.
            assert wait_until(lambda: 'it is started once it is heard' in log_path.read_text()
                              or process.poll() is not None, STOP_WAIT)
            assert process.poll() is None, log_path.read_text()
            assert 'shut down' not in log_path.read_text()
        finally:
            process.send_signal(signal.SIGTERM)
            code = _wait_for_exit(process)
    output = log_path.read_text()
    assert code == 0, output
    # By the driver as it stopped (EncoderDriver._close), once.
    assert output.count(' shut down by ') == 1, output
    assert 'UdpMulticastBus shut down by _close' in output
    assert 'Traceback' not in output and FORCED_EXIT_MESSAGE not in output


def test_the_installed_encoder_driver_waiting_for_its_encoder_exits_0_on_sigterm(tmp_path):
    node = NodeProcess('encoder_driver', ros_arguments(**_udp_bus()), log_dir=tmp_path)
    try:
        assert wait_until(lambda: 'it is started once it is heard' in node.output())
    finally:
        code = node.stop(signal.SIGTERM, STOP_WAIT)
    assert code == 0, node.output()
    assert 'Traceback' not in node.output() and FORCED_EXIT_MESSAGE not in node.output()


def test_parameters_of_the_other_nodes_in_a_shared_file_are_fine(tmp_path, config_dir):
    path = tmp_path / 'shared.yaml'
    path.write_text((config_dir / 'paper_rig_stable.yaml').read_text()
                    + '    publish_rate: 20.0\n    rate: 200.0\n    tolerance: 0.002\n')
    node = NodeProcess('commander', ['--ros-args', '--params-file', str(path)],
                       log_dir=tmp_path)
    try:
        wait_until(lambda: 'theta_d =' in node.output() or node.process.poll() is not None)
        assert node.process.poll() is None, node.output()
        assert 'theta_d =' in node.output()
    finally:
        assert node.stop() == 0


@pytest.mark.parametrize('name,args', [
    ('stability_report', ['--params-file', 'config/paper_rig_unstable.yaml']),
    ('closed_loop_demo', ['config/paper_rig_stable.yaml']),
])
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_tool_stopped_early_exits_with_the_signal_and_no_traceback(tmp_path, config_dir,
                                                                     name, args, sig):
    args = [str(config_dir.parent / a) if a.startswith('config/') else a for a in args]
    rng = random.Random(f'{name}{sig}')
    for delay in sorted(rng.uniform(0.05, 1.0) for _ in range(3)):
        with open(tmp_path / 'log', 'w+') as log:
            process = subprocess.Popen([executable(name), *args], stdout=log,
                                       stderr=subprocess.STDOUT, preexec_fn=_blocked_stops,
                                       env=dict(os.environ, MUSCULO_ROS_LOG_DIR=str(tmp_path)))
            start = time.monotonic()
            while time.monotonic() - start < delay and process.poll() is None:
                time.sleep(0.01)  # the random moment itself, not a wait for a condition
            process.send_signal(sig)
            code = _wait_for_exit(process)
            log.seek(0)
            output = log.read()
        # Done before the signal (a quick report), or stopped by it.
        assert code in (0, 128 + sig), f'{name} after {delay:.2f} s: exit {code}\n{output}'
        assert 'Traceback' not in output


def test_a_signal_after_the_work_is_done_leaves_the_exit_status_alone(tmp_path):
    # Once main() has returned, the status stands: a signal in the interpreter's
    # finalisation (which gives Python's handlers back to the default) is ignored.
    code = ('import os, signal, sys\n'
            'from musculo_ros.nodes import shutdown\n'
            'shutdown.install_for_tool()\n'
            'status = shutdown.settled(0)\n'
            'os.kill(os.getpid(), signal.SIGINT)\n'
            'os.kill(os.getpid(), signal.SIGTERM)\n'
            'print("still here")\n'
            'sys.exit(status)\n')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout == 'still here\n'


@pytest.mark.parametrize('name,arguments,message', [
    ('recorder', {'topics': []}, 'topics: must be a non-empty list of non-empty strings, got []'),
    ('sim_rig', {'initial_tensions': []},
     'initial_tensions: must be 2 finite, non-negative numbers in N, got []'),
    ('commander', {'theta_d': []}, 'theta_d: must be of type double, got []'),
    ('stability_monitor', {'tolerance': []}, 'tolerance: must be of type double, got []'),
    ('encoder_driver', {'encoder__node_id': []},
     'encoder.node_id: must be of type integer, got []'),
])
def test_an_empty_array_parameter_ends_the_node_with_one_line(tmp_path, name, arguments,
                                                              message):
    # rcl passes `-p name:=[]` on without a type: an array or not, it is refused by name.
    node = NodeProcess(name, ros_arguments(**arguments), log_dir=tmp_path)
    assert _wait_for_exit(node.process) == 2
    output = node.output()
    assert output.strip() == f'{name}: error: {message}', output


def test_an_empty_array_in_a_parameter_file_ends_the_node_with_one_line(tmp_path):
    path = tmp_path / 'case.yaml'
    path.write_text('/**:\n  ros__parameters:\n    topics: []\n')
    node = NodeProcess('recorder', ['--ros-args', '--params-file', str(path)], log_dir=tmp_path)
    assert _wait_for_exit(node.process) == 2
    assert node.output().strip() == ('recorder: error: topics: must be a non-empty list of '
                                     'non-empty strings, got []'), node.output()
