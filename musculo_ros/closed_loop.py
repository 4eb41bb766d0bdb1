"""
Run the installed nodes in closed loop as separate processes, and watch them.

The demo (``closed_loop_demo``) and the node tests both start
``sim_rig``, ``commander`` and ``stability_monitor`` exactly as
``ros2 run musculo_ros <exe>`` would (the executable found through the
ament index in ``lib/musculo_ros``) and observe them over DDS with an
:class:`Observer` node. Nothing here imitates ``ros2`` or ``launch``:
it starts processes and listens to topics.
"""

import gc
import os
import pathlib
import signal
import subprocess
import time

from ament_index_python.packages import get_package_prefix
from diagnostic_msgs.msg import DiagnosticArray
from musculo_ros.topics import JOINT_STATE_DEPTH, LATCHED, seconds
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMessage
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

STATUS_NAME = 'musculo_ros/stability'


def executable_path(name):
    """Return ``<prefix>/lib/musculo_ros/<name>``, where ``ros2 run`` looks."""
    return str(pathlib.Path(get_package_prefix('musculo_ros')) / 'lib' / 'musculo_ros' / name)


def ros_arguments(params_file=None, **parameters):
    """Return ``--ros-args`` for a parameter file and ``name=value`` overrides."""
    args = ['--ros-args']
    if params_file is not None:
        args += ['--params-file', str(params_file)]
    for name, value in parameters.items():
        text = ('true' if value else 'false') if isinstance(value, bool) else repr(value)
        args += ['-p', f'{name.replace("__", ".")}:={text}']
    return args


class NodeProcess:
    """One executable of the package running as its own process."""

    def __init__(self, name, arguments=(), log_dir=None):
        self.name = name
        self.hung = False
        log_dir = pathlib.Path(log_dir or os.environ.get('TMPDIR', '/tmp'))
        self.log_path = log_dir / f'{name}-{os.getpid()}-{time.monotonic_ns()}.log'
        self._log = open(self.log_path, 'w')
        self.process = subprocess.Popen([executable_path(name), *arguments],
                                        stdout=self._log, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL)

    def stop(self, sig=signal.SIGINT, timeout=10.0):
        """
        Send ``sig`` and wait; return the exit status.

        A node still running after ``timeout`` is asked for a dump of its
        threads' stacks (SIGUSR1, into its log) and then killed.
        """
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.hung = True
                self.process.send_signal(signal.SIGUSR1)
                try:
                    self.process.wait(1.0)
                except subprocess.TimeoutExpired:
                    pass
                self.process.kill()
                self.process.wait()
        self._log.close()
        return self.process.returncode

    def output(self):
        """Return what the process printed so far."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()


class Observer(Node):
    """Listens to what the closed loop publishes."""

    def __init__(self, context=None):
        super().__init__('musculo_ros_observer', context=context)
        self.reset()
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)
        self.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, 10)
        self.create_subscription(JointState, 'joint_states', self._on_joint_state,
                                 JOINT_STATE_DEPTH)
        self.create_subscription(Float64MultiArray, 'tension_setpoints', self._on_setpoint, 10)
        self.create_subscription(Float64, 'theta_d', self._on_theta_d, LATCHED)
        self.create_subscription(ClockMessage, 'clock', self._on_clock, 10)

    def destroy_node(self):
        # Executor first, then its wait-set generator collected, then the node:
        # a wait set finalised after the entities it watched can crash rclpy.
        self._executor.shutdown()
        self._executor = None
        gc.collect()
        return super().destroy_node()

    def reset(self):
        """Forget what was seen, before a new run."""
        self.status = self.level = self.joint_state = self.setpoint = None
        self.theta_d = self.clock = None
        self.joint_states = self.setpoints = 0
        self.trajectory = []  # (stamp s, position rad, velocity rad/s, effort N m)

    def _on_diagnostics(self, message):
        for status in message.status:
            if status.name == STATUS_NAME:
                self.status = {kv.key: kv.value for kv in status.values}
                self.level = int.from_bytes(status.level, 'little') \
                    if isinstance(status.level, bytes) else int(status.level)

    def _on_joint_state(self, message):
        self.joint_state = message
        self.joint_states += 1
        self.trajectory.append((seconds(message.header.stamp), message.position[0],
                                message.velocity[0], message.effort[0]))

    def _on_setpoint(self, message):
        self.setpoint = list(message.data)
        self.setpoints += 1

    def _on_theta_d(self, message):
        self.theta_d = message.data

    def _on_clock(self, message):
        self.clock = seconds(message.clock)

    @property
    def theta(self):
        return None if self.joint_state is None else self.joint_state.position[0]

    def state(self):
        return None if self.status is None else self.status['state']

    def spin_until(self, predicate, timeout):
        """Spin until ``predicate()`` holds or ``timeout`` wall seconds pass; return it."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._executor.spin_once(timeout_sec=0.05)
            if predicate():
                return True
        return bool(predicate())


def run_case(observer, params_file, real_time_factor=10.0, rate=100.0, timeout=60.0,
             log_dir=None):
    """
    Run one case in closed loop on /clock; return what the monitor reported.

    Waits until the monitor reports ``converged`` or ``diverged`` (or
    ``timeout`` wall seconds pass), then stops the three processes with
    SIGINT, as ``ros2 launch`` does.
    """
    observer.reset()
    start = time.monotonic()
    processes = [
        NodeProcess('sim_rig', ros_arguments(params_file, publish_clock=True,
                                             real_time_factor=real_time_factor, rate=rate),
                    log_dir),
        NodeProcess('stability_monitor', ros_arguments(params_file, use_sim_time=True),
                    log_dir),
    ]
    try:
        # The commander comes last, once the monitor watches the limp rig: the
        # monitor then sees the step input arrive and times the settling from it.
        observer.spin_until(lambda: observer.status is not None
                            and observer.status['theta'] != 'nan', timeout)
        processes.append(NodeProcess('commander', ros_arguments(params_file, use_sim_time=True),
                                     log_dir))
        finished = observer.spin_until(
            lambda: observer.state() in ('converged', 'diverged'), timeout)
    finally:
        exit_codes = [p.stop() for p in processes]
    result = dict(observer.status or {})
    result.update(finished=finished, wall_time=time.monotonic() - start,
                  sim_time=observer.clock, exit_codes=exit_codes,
                  joint_states_seen=observer.joint_states)
    return result
