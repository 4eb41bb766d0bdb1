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
import uuid

from ament_index_python.packages import get_package_prefix
from musculo_ros.core.monitor_rules import status_of_session
from musculo_ros.core.node_parameters import JOINT_NAME
from musculo_ros.nodes import topics
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

# Where node logs go unless a log_dir is given (the soak sets it per run).
LOG_DIR_VARIABLE = 'MUSCULO_ROS_LOG_DIR'
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def executable_path(name):
    """Return ``<prefix>/lib/musculo_ros/<name>``, where ``ros2 run`` looks."""
    return str(pathlib.Path(get_package_prefix('musculo_ros')) / 'lib' / 'musculo_ros' / name)


def ros_arguments(params_file=None, node_name=None, **parameters):
    """Return ``--ros-args`` for a parameter file, a node name and ``name=value`` overrides."""
    args = ['--ros-args']
    if node_name is not None:
        args += ['-r', f'__node:={node_name}']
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
        log_dir = pathlib.Path(log_dir or os.environ.get(LOG_DIR_VARIABLE)
                               or os.environ.get('TMPDIR', '/tmp'))
        self.log_path = log_dir / f'{name}-{os.getpid()}-{time.monotonic_ns()}.log'
        self._log = open(self.log_path, 'w')
        # Started with SIGINT and SIGTERM blocked: a stop sent while the
        # interpreter is still starting waits until the node takes the signals
        # over (musculo_ros.nodes.shutdown), instead of meeting Python's default.
        self.process = subprocess.Popen([executable_path(name), *arguments],
                                        stdout=self._log, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, preexec_fn=_block_stops)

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


def _block_stops():
    # Defaults first: a runner started in the background by a shell without job
    # control ignores SIGINT, and the node would inherit that.
    for number in _STOP_SIGNALS:
        signal.signal(number, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)


# The topics an Observer listens to.
_OBSERVED = (topics.DIAGNOSTICS, topics.JOINT_STATES, topics.TENSION_SETPOINTS, topics.THETA_D,
             topics.CLOCK)


class Observer(Node):
    """
    Listens to what the closed loop publishes.

    It takes the monitor's status only from the monitoring session it is
    told to watch (:meth:`reset`): a status of an earlier run, late in the
    queue or sent by anyone else, is counted in :attr:`ignored_statuses`
    and never taken for the current verdict. Malformed messages are
    counted in :attr:`malformed` and dropped.
    """

    def __init__(self, context=None):
        super().__init__('musculo_ros_observer', context=context)
        self.reset()
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)
        topics.subscription(self, topics.DIAGNOSTICS, self._on_diagnostics)
        topics.subscription(self, topics.JOINT_STATES, self._on_joint_state)
        topics.subscription(self, topics.TENSION_SETPOINTS, self._on_setpoint)
        topics.subscription(self, topics.THETA_D, self._on_theta_d)
        topics.subscription(self, topics.CLOCK, self._on_clock)

    def destroy_node(self, settle=5.0):
        """
        Destroy the node once the nodes it watched have left the graph (at most ``settle`` s).

        The observer outlives the processes it watched, and DDS learns of
        their end some time later, on its own threads. Destroying the node
        while they still update the graph is a race inside rclpy and Fast
        DDS (a rare segfault in ``destroy_node``), so this waits, spinning,
        until no other node publishes on the observed topics. Then the
        executor, its wait-set generator collected, and only then the
        node: a wait set finalised after the entities it watched can crash
        rclpy too.
        """
        self.spin_until(lambda: not self.remote_publishers(), settle)
        self._executor.shutdown()
        self._executor = None
        gc.collect()
        return super().destroy_node()

    def remote_publishers(self):
        """Return the other nodes that publish on the topics observed."""
        me = self.get_fully_qualified_name()
        return sorted({f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                       for topic in _OBSERVED for i in self.get_publishers_info_by_topic(
                           f'/{topic}')} - {me})

    def reset(self, session=None, joint_name=JOINT_NAME.default):
        """Forget what was seen; from now on take statuses of ``session`` only (None: any)."""
        self.session = session
        self.joint_name = joint_name
        self.status = self.level = self.message = self.joint_state = self.setpoint = None
        self.theta_d = self.clock = None
        self.recorder_status = None
        self.joint_states = self.setpoints = self.ignored_statuses = self.malformed = 0
        self.trajectory = []  # (stamp s, position rad, velocity rad/s, effort N m or None)

    def _on_diagnostics(self, message):
        for level, text, values in topics.parse_statuses(message):
            if self.session is not None and not status_of_session(values, self.session):
                self.ignored_statuses += 1
                continue
            self.status, self.level, self.message = values, level, text
        for _, _, values in topics.parse_statuses(message, topics.RECORDER_STATUS_NAME):
            self.recorder_status = values

    def recorded(self, topic):
        """Return how many messages of ``topic`` the recorder last said it holds (0: none)."""
        if self.recorder_status is None:
            return 0
        return int(self.recorder_status.get(f'messages /{topic}', '0'))

    def _on_joint_state(self, message):
        try:
            sample = topics.parse_joint_state(message, self.joint_name)
        except ValueError:
            self.malformed += 1
            return
        self.joint_state = sample
        self.joint_states += 1
        self.trajectory.append((sample.t, sample.theta, sample.omega, sample.effort))

    def _on_setpoint(self, message):
        try:
            self.setpoint = topics.parse_setpoint(message)
        except ValueError:
            self.malformed += 1
            return
        self.setpoints += 1

    def _on_theta_d(self, message):
        try:
            self.theta_d = topics.parse_theta_d(message)
        except ValueError:
            self.malformed += 1

    def _on_clock(self, message):
        self.clock = topics.seconds(message.clock)

    @property
    def theta(self):
        return None if self.joint_state is None else self.joint_state.theta

    def state(self):
        return None if self.status is None else self.status['state']

    def spin_until(self, predicate, timeout, interrupted=None):
        """
        Spin until ``predicate()`` holds or ``timeout`` wall seconds pass; return it.

        ``interrupted()``, when given, is asked between spins: once true, the
        wait raises :class:`Interrupted`.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if interrupted is not None and interrupted():
                raise Interrupted()
            self._executor.spin_once(timeout_sec=0.05)
            if predicate():
                return True
        return bool(predicate())

    def call(self, service_type, name, request, timeout, attempts=4, interrupted=None):
        """
        Call service ``name`` and return its response, or None if none came in ``timeout`` s.

        A request is sent again when its response does not come: Fast DDS
        drops a response sent before the server has matched the client's
        response reader ("failed to send response (timeout)"), although
        the client already sees the service as ready. Only for services
        where a second call does what the first did.
        """
        client = self.create_client(service_type, name)
        try:
            if not self.spin_until(client.service_is_ready, timeout, interrupted):
                return None
            for _ in range(attempts):
                future = client.call_async(request)
                if self.spin_until(future.done, timeout / attempts, interrupted):
                    return future.result()
                client.remove_pending_request(future)
            return None
        finally:
            self.destroy_client(client)


class Interrupted(Exception):
    """A wait of the observer was cut short by a stop request."""


def new_session(name):
    """Return a fresh monitoring session name for a run of case ``name``."""
    return f'{name}-{uuid.uuid4().hex[:8]}'


# The verdicts that end a run.
VERDICTS = ('converged', 'diverged')


def run_case(observer, params_file, real_time_factor=5.0, rate=100.0, timeout=60.0,
             log_dir=None, interrupted=None, record=None, storage='mcap'):
    """
    Run one case in closed loop on /clock; return what its own monitor reported.

    Starts ``sim_rig`` and ``stability_monitor`` (in a monitoring session
    of its own), then ``commander`` once the monitor watches the limp rig,
    waits until that monitor reports ``converged`` or ``diverged`` (or
    ``timeout`` wall seconds pass), and stops the three processes with
    SIGINT, as ``ros2 launch`` does. Only statuses of this run's session
    count: a late status of an earlier case can never be taken for this
    one's verdict. ``interrupted`` is passed on to
    :meth:`Observer.spin_until`.

    ``record``: the path of a bag to record the run into (``storage``:
    mcap or sqlite3). The ``recorder`` starts first, the commander only
    once the recorder holds joint states (DDS loses what is sent before
    two nodes have discovered each other), and it stops last, once the
    others have left the graph, so that the bag holds the whole run.
    """
    session = new_session(pathlib.Path(params_file).stem)
    observer.reset(session)
    start = time.monotonic()
    processes, recorder, finished, recording = [], None, False, True
    try:
        if record is not None:
            recorder = NodeProcess('recorder', ros_arguments(
                output=str(record), storage=storage, use_sim_time=True), log_dir)
            recording = _recorder_up(observer, recorder, timeout, interrupted)
        if recording:
            processes += [
                NodeProcess('sim_rig', ros_arguments(params_file, publish_clock=True,
                                                     real_time_factor=real_time_factor,
                                                     rate=rate), log_dir),
                NodeProcess('stability_monitor', ros_arguments(params_file, use_sim_time=True,
                                                               session=session), log_dir),
            ]
        # The commander comes last, once the monitor watches the limp rig: the
        # monitor then sees the step input arrive and times the settling from it.
        watching = recording and observer.spin_until(
            lambda: observer.status is not None and observer.status['theta'] != 'nan'
            and (recorder is None or observer.recorded(topics.JOINT_STATES) > 0),
            timeout, interrupted)
        if watching:
            processes.append(NodeProcess('commander', ros_arguments(params_file,
                                                                    use_sim_time=True),
                                         log_dir))
            # A bag must hold the command: a run that ends fast (rig stable: 0.5 s of
            # wall time) can end before the recorder has matched the commander.
            finished = observer.spin_until(
                lambda: observer.state() in VERDICTS
                and (recorder is None or observer.recorded(topics.TENSION_SETPOINTS) > 0),
                timeout, interrupted)
    finally:
        exit_codes = [p.stop() for p in processes]
        _stop_recorder_last(observer, recorder, processes, exit_codes)
    result = dict(observer.status or {})
    result.update(finished=finished, session=session, wall_time=time.monotonic() - start,
                  sim_time=observer.clock, exit_codes=exit_codes,
                  joint_states_seen=observer.joint_states,
                  ignored_statuses=observer.ignored_statuses,
                  logs={p.name: str(p.log_path) for p in processes},
                  bag=None if record is None else str(record))
    return result


# Longest wait (s) for the loop's nodes to leave the graph before the recorder stops.
SETTLE_BEFORE_RECORDER_STOP = 5.0


def _recorder_up(observer, recorder, timeout, interrupted):
    # A recorder that refused its output has exited: no need to wait for it.
    observer.spin_until(lambda: observer.recorder_status is not None
                        or recorder.process.poll() is not None, timeout, interrupted)
    return observer.recorder_status is not None


def _stop_recorder_last(observer, recorder, processes, exit_codes):
    if recorder is None:
        return
    # What was in flight when the others stopped reaches the recorder before
    # they have left the graph.
    observer.spin_until(lambda: observer.remote_publishers() == ['/recorder'],
                        SETTLE_BEFORE_RECORDER_STOP)
    processes.append(recorder)
    exit_codes.append(recorder.stop())


def run_hardware_path(observer, params_file, can_channel, can_options, timeout=60.0,
                      log_dir=None, rate=200.0, interrupted=None, record=None, storage='mcap'):
    """
    Run one case over the hardware path, CAN included; return what its monitor reported.

    ``sim_rig`` plays the rig's CiA 406 encoder on the CAN bus
    (``can_channel``, ``can_options``, python-can's ``udp_multicast``
    interface), holding the link at theta0; ``encoder_driver`` reads it
    and publishes ``/joint_states`` without effort; the monitor watches
    and the commander commands, all on wall time as on the real rig.
    Once the monitor has the command, the link is released through
    ``/sim_rig/release``, as the experimenter lets go of it; the monitor
    must time the run from that release. ``record``, ``storage``: as for
    :func:`run_case` (on wall time, as on the rig).
    """
    from std_srvs.srv import Trigger
    session = new_session(pathlib.Path(params_file).stem + '-can')
    observer.reset(session)
    start = time.monotonic()
    bus = {'can__interface': 'udp_multicast', 'can__channel': can_channel,
           'can__options': can_options}
    processes, recorder, recording = [], None, True
    finished = released = False
    try:
        if record is not None:
            recorder = NodeProcess('recorder', ros_arguments(output=str(record),
                                                             storage=storage), log_dir)
            recording = _recorder_up(observer, recorder, timeout, interrupted)
        if recording:
            processes += [
                NodeProcess('sim_rig', ros_arguments(params_file, encoder_output='can',
                                                     hold_until_release=True, rate=rate,
                                                     **bus), log_dir),
                NodeProcess('encoder_driver', ros_arguments(params_file, **bus), log_dir),
                NodeProcess('stability_monitor', ros_arguments(params_file, session=session),
                            log_dir),
            ]
        watching = recording and observer.spin_until(
            lambda: observer.status is not None and observer.status['theta'] != 'nan'
            and (recorder is None or observer.recorded(topics.JOINT_STATES) > 0),
            timeout, interrupted)
        if watching:
            processes.append(NodeProcess('commander', ros_arguments(params_file), log_dir))
            # The experimenter lets go once the command is in place, and in
            # the bag: the recorder may discover the commander after the monitor.
            commanded = observer.spin_until(
                lambda: observer.status.get('tensions', 'none') != 'none'
                and (recorder is None or observer.recorded(topics.TENSION_SETPOINTS) > 0),
                timeout, interrupted)
            response = commanded and observer.call(Trigger, '/sim_rig/release',
                                                   Trigger.Request(), timeout,
                                                   interrupted=interrupted)
            released = response is not None
            finished = released and observer.spin_until(
                lambda: observer.state() in VERDICTS, timeout, interrupted)
    finally:
        exit_codes = [p.stop() for p in processes]
        _stop_recorder_last(observer, recorder, processes, exit_codes)
    result = dict(observer.status or {})
    result.update(finished=finished, released=released, session=session,
                  bag=None if record is None else str(record),
                  wall_time=time.monotonic() - start, exit_codes=exit_codes,
                  joint_states_seen=observer.joint_states,
                  ignored_statuses=observer.ignored_statuses,
                  efforts=sum(1 for sample in observer.trajectory if sample[3] is not None),
                  logs={p.name: str(p.log_path) for p in processes})
    return result
