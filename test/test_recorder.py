"""
``recorder``: in process, what it records and with which QoS; as processes, with the loop.

The in-process tests publish from a probe node in the test's own process.
The process tests run the installed executables over DDS: a closed loop
recorded while a test subscriber counts, and a recorder stopped with
SIGINT in the middle of a run.
"""

import random
import re
import resource
import signal
import subprocess
import time

from conftest import DEADLINE, executable, wait_until
from musculo_ros.bag.reader import read_run
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.nodes import topics
from musculo_ros.nodes.recorder import Recorder
from musculo_ros.tools.closed_loop import NodeProcess, ros_arguments
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
# The recorder's own status goes to /diagnostics: leave it out where counts matter.
WITHOUT_DIAGNOSTICS = ['/joint_states', '/tension_setpoints', '/theta_d']


def read_bag(path):
    """Return ``{topic: [(receive stamp ns, raw bytes), ...]}`` and the message types."""
    messages, types = {}, {}
    with AnyReader([path], default_typestore=TYPESTORE) as reader:
        for connection in reader.connections:
            types[connection.topic] = connection.msgtype
        for connection, stamp, raw in reader.messages():
            messages.setdefault(connection.topic, []).append((stamp, bytes(raw)))
    return messages, types


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_records_every_message_and_the_latched_target(in_process, tmp_path, storage):
    probe = in_process.probe()
    theta_d = topics.publisher(probe, topics.THETA_D)
    latched = topics.theta_d_message(0.2618)
    theta_d.publish(latched)  # before the recorder exists: it must still get it
    recorder = in_process.node(Recorder, output=str(tmp_path / 'bag'), storage=storage,
                               topics=WITHOUT_DIAGNOSTICS)
    joint_states = topics.publisher(probe, topics.JOINT_STATES)
    setpoints = topics.publisher(probe, topics.TENSION_SETPOINTS)
    assert in_process.spin_until(lambda: joint_states.get_subscription_count() > 0
                                 and setpoints.get_subscription_count() > 0)
    sent = [topics.joint_state_message(0.001 * k, 'joint1', 0.01 * k, 0.5, effort=-0.1 * k)
            for k in range(200)]
    for message in sent:
        joint_states.publish(message)
    setpoint = topics.setpoint_message(np.array([7.84, 7.03]))
    setpoints.publish(setpoint)
    assert in_process.spin_until(lambda: recorder.received == len(sent) + 2)
    counts = {item.topic: item.count for item in recorder.close()}
    assert counts == {'/theta_d': 1, '/joint_states': 200, '/tension_setpoints': 1}

    messages, types = read_bag(tmp_path / 'bag')
    # Compared as messages: the padding bytes of CDR are not defined.
    assert [_message(raw, JointState) for _, raw in messages['/joint_states']] == sent
    assert _message(messages['/theta_d'][0][1], Float64) == latched
    assert _message(messages['/tension_setpoints'][0][1], Float64MultiArray) == setpoint
    assert types == {'/theta_d': 'std_msgs/msg/Float64',
                     '/joint_states': 'sensor_msgs/msg/JointState',
                     '/tension_setpoints': 'std_msgs/msg/Float64MultiArray'}
    stamps = [stamp for stamp, _ in messages['/joint_states']]
    assert stamps == sorted(stamps) and stamps[0] > 0  # receive times on the node's clock


def test_rclpy_profiles_convert_to_the_recorders_qos_by_rmw_number():
    from musculo_ros.core.recording import Durability, History, Liveliness, Reliability
    from musculo_ros.core.recording import requested_qos
    from musculo_ros.nodes.recorder import offered_qos, subscription_profile
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy
    for policy, ours in ((HistoryPolicy, History), (ReliabilityPolicy, Reliability),
                         (DurabilityPolicy, Durability), (LivelinessPolicy, Liveliness)):
        # (rclpy has dropped the deprecated MANUAL_BY_NODE, which rosbag2 still knows.)
        assert all(ours[m.name] == m.value for m in policy)
    profile = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=3,
                         reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         deadline=Duration(seconds=1.5), lifespan=Duration(nanoseconds=7),
                         liveliness=LivelinessPolicy.MANUAL_BY_TOPIC,
                         liveliness_lease_duration=Duration(seconds=2))
    offer = offered_qos(profile)
    assert (offer.history, offer.depth, offer.reliability, offer.durability) == (
        History.KEEP_ALL, 3, Reliability.BEST_EFFORT, Durability.TRANSIENT_LOCAL)
    assert (offer.deadline, offer.lifespan, offer.liveliness_lease_duration) == (
        1_500_000_000, 7, 2_000_000_000)
    assert offer.liveliness is Liveliness.MANUAL_BY_TOPIC
    subscribe = subscription_profile(requested_qos([offer], 1000))
    assert (subscribe.history, subscribe.depth, subscribe.reliability, subscribe.durability) \
        == (HistoryPolicy.KEEP_LAST, 1000, ReliabilityPolicy.BEST_EFFORT,
            DurabilityPolicy.TRANSIENT_LOCAL)


def test_the_offered_qos_goes_into_the_bag(in_process, tmp_path):
    probe = in_process.probe()
    theta_d = topics.publisher(probe, topics.THETA_D)
    theta_d.publish(topics.theta_d_message(0.1))
    recorder = in_process.node(Recorder, output=str(tmp_path / 'bag'), topics=['/theta_d'])
    assert in_process.spin_until(lambda: recorder.received == 1)
    recorder.close()
    with AnyReader([tmp_path / 'bag'], default_typestore=TYPESTORE) as reader:
        (connection,) = reader.connections
        (offer,) = connection.ext.offered_qos_profiles
    assert (offer.reliability.name, offer.durability.name) == ('RELIABLE', 'TRANSIENT_LOCAL')


def test_a_best_effort_publisher_is_subscribed_again_to_match_it(in_process, tmp_path):
    # A sensor driver that publishes best effort (as many do) never matches the
    # contract's reliable subscription: the recorder must follow its offer.
    probe = in_process.probe()
    recorder = in_process.node(Recorder, output=str(tmp_path / 'bag'), discovery_period=0.05,
                               topics=['/joint_states'])
    sensor = probe.create_publisher(JointState, '/joint_states',
                                    QoSProfile(depth=10,
                                               reliability=ReliabilityPolicy.BEST_EFFORT))
    message = topics.joint_state_message(1.0, 'joint1', 0.3, 0.0)

    def published_and_recorded():
        sensor.publish(message)
        return recorder.received > 0
    assert in_process.spin_until(published_and_recorded)
    recorder.close()
    messages, _ = read_bag(tmp_path / 'bag')
    assert {str(_message(raw, JointState)) for _, raw in messages['/joint_states']} == {
        str(message)}


def test_a_topic_outside_the_package_is_recorded_once_published(in_process, tmp_path):
    recorder = in_process.node(Recorder, output=str(tmp_path / 'bag'),
                               topics=['/joint_states', '/notes'], discovery_period=0.05)
    probe = in_process.probe()
    notes = probe.create_publisher(String, '/notes', 10)
    assert in_process.spin_until(lambda: notes.get_subscription_count() > 0)
    notes.publish(String(data='weights hung'))
    assert in_process.spin_until(lambda: recorder.received == 1)
    recorder.close()
    messages, types = read_bag(tmp_path / 'bag')
    assert types == {'/notes': 'std_msgs/msg/String'}
    assert _message(messages['/notes'][0][1], String) == String(data='weights hung')


def test_a_stop_takes_what_is_still_queued(in_process, tmp_path):
    probe = in_process.probe()
    recorder = in_process.node(Recorder, output=str(tmp_path / 'bag'),
                               topics=['/joint_states'])
    joint_states = topics.publisher(probe, topics.JOINT_STATES)
    first = topics.joint_state_message(0.0, 'joint1', 0.0, 0.0)

    def published_and_recorded():
        joint_states.publish(first)
        return recorder.received > 0
    assert in_process.spin_until(published_and_recorded)
    # Sent while the recorder is not spinning: all queued when the stop comes.
    for k in range(1, 501):
        joint_states.publish(topics.joint_state_message(0.001 * k, 'joint1', 0.0, 0.0))
    recorder.drain(in_process.executor)
    recorder.close()
    messages, _ = read_bag(tmp_path / 'bag')
    stamps = [topics.seconds(_message(raw, JointState).header.stamp)
              for _, raw in messages['/joint_states']]
    # The first message may have gone out more than once before it was heard.
    assert [t for t in stamps if t > 0.0] == [
        topics.seconds(topics.stamp(0.001 * k)) for k in range(1, 501)]


def test_an_unresolvable_topic_name_is_refused_naming_it(in_process, tmp_path):
    with pytest.raises(InvalidParameter, match=r"^topics: '/joint states': topic name must "
                                               'not contain characters'):
        in_process.node(Recorder, output=str(tmp_path / 'bag'), topics=['/joint states'])


@pytest.mark.parametrize('overrides,message', [
    ({'storage': 'rosbag'}, "storage: must be one of mcap, sqlite3, got 'rosbag'"),
    ({'topics': ['/joint_states', '']}, 'topics: must be a non-empty list'),
    ({'discovery_period': 0.0}, 'discovery_period: must lie in'),
])
def test_bad_parameters_are_refused_naming_them(in_process, tmp_path, overrides, message):
    with pytest.raises(InvalidParameter) as error:
        in_process.node(Recorder, output=str(tmp_path / 'bag'), **overrides)
    assert message in str(error.value)
    assert not (tmp_path / 'bag').exists()


# --- as processes, over DDS -------------------------------------------------------

def _recorder(tmp_path, name='bag', **parameters):
    return NodeProcess('recorder', ros_arguments(output=str(tmp_path / name), **parameters),
                       log_dir=tmp_path)


@pytest.mark.node_processes
def test_an_existing_output_ends_the_recorder_with_one_line(tmp_path):
    (tmp_path / 'bag').mkdir()
    recorder = _recorder(tmp_path)
    assert recorder.process.wait(DEADLINE) == 2
    output = recorder.output().strip()
    assert output.startswith('recorder: error: output: ') and 'never overwritten' in output
    assert len(output.splitlines()) == 1
    assert list((tmp_path / 'bag').iterdir()) == []


@pytest.mark.node_processes
def test_two_recorders_started_at_once_on_one_output_one_records_one_is_refused(tmp_path):
    # Started together: whichever claims the directory first records; the
    # other is refused as for any taken name, whenever it comes.
    rivals = [_recorder(tmp_path, diagnostic_rate=10.0) for _ in range(2)]
    try:
        assert wait_until(lambda: any(rival.process.poll() is not None for rival in rivals))
        (loser,) = [rival for rival in rivals if rival.process.poll() is not None]
        (winner,) = [rival for rival in rivals if rival is not loser]
        assert loser.process.wait() == 2
        output = loser.output().strip()
        assert len(output.splitlines()) == 1, output
        assert output.startswith('recorder: error: output: ') and 'never overwritten' in output
    finally:
        codes = [rival.stop() for rival in rivals]
    assert codes == [0, 2] or codes == [2, 0]
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()
    read_bag(tmp_path / 'bag')  # the winner's bag, whole


@pytest.mark.node_processes
def test_a_closed_loop_recording_holds_every_message_a_subscriber_counted(observer, tmp_path,
                                                                          config_dir):
    # DDS loses what a publisher sends before it has discovered a subscriber,
    # so each subscriber hears a topic from its own first match on. Counted
    # from when the recorder said it hears both publishers, the test
    # subscriber has nothing the bag lacks.
    params = config_dir / 'paper_sim_stable.yaml'
    recorder = _recorder(tmp_path, use_sim_time=True, diagnostic_rate=10.0)
    assert observer.spin_until(lambda: observer.recorder_status is not None, DEADLINE)
    nodes = [NodeProcess('sim_rig', ros_arguments(params, publish_clock=True, rate=200.0,
                                                  real_time_factor=5.0), tmp_path),
             NodeProcess('commander', ros_arguments(params, use_sim_time=True), tmp_path)]
    try:
        # Well after the recorder's first match with each publisher, so that
        # nothing the test subscriber still has queued was sent before it.
        assert observer.spin_until(lambda: observer.recorded(topics.JOINT_STATES) >= 500
                                   and observer.recorded(topics.TENSION_SETPOINTS) >= 25,
                                   3 * DEADLINE)
        said_setpoints = observer.recorded(topics.TENSION_SETPOINTS)
        counted_setpoints, counted_from = observer.setpoints, len(observer.trajectory)
        assert observer.spin_until(lambda: observer.setpoints >= counted_setpoints + 20
                                   and len(observer.trajectory) >= counted_from + 1000,
                                   3 * DEADLINE)
    finally:
        codes = [node.stop() for node in nodes]
    assert codes == [0, 0]
    # Whatever was in flight when the publishers stopped has arrived by the
    # time they have left the graph.
    assert observer.spin_until(lambda: observer.remote_publishers() == ['/recorder'], DEADLINE)
    assert recorder.stop() == 0
    messages, _ = read_bag(tmp_path / 'bag')
    recorded_stamps = {topics.parse_joint_state(_message(raw, JointState), 'joint1').t
                       for _, raw in messages['/joint_states']}
    counted_stamps = {sample[0] for sample in observer.trajectory[counted_from:]}
    assert counted_stamps <= recorded_stamps
    assert (len(messages['/tension_setpoints']) - said_setpoints
            >= observer.setpoints - counted_setpoints)
    assert len(messages['/theta_d']) == 1
    assert len(messages['/clock']) > 0
    # Stamped in simulated time, as the loop ran on /clock, which never leads
    # the samples sent.
    last_stamp = max(stamp for stamp, _ in messages['/joint_states']) * 1e-9
    assert 0.0 < last_stamp <= max(recorded_stamps) + 1e-9 < 1e6
    assert f'/joint_states {len(messages["/joint_states"])}' in recorder.output()


def _message(raw, message_type):
    return deserialize_message(raw, message_type)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
@pytest.mark.node_processes
def test_sigint_in_the_middle_of_a_run_leaves_a_complete_bag_within_the_grace(
        observer, tmp_path, config_dir, storage):
    recorder = _recorder(tmp_path, storage=storage, diagnostic_rate=10.0)
    assert observer.spin_until(lambda: observer.recorder_status is not None, DEADLINE)
    sim = NodeProcess('sim_rig', ros_arguments(config_dir / 'paper_sim_stable.yaml',
                                               rate=500.0), tmp_path)
    try:
        # Both listening: the test subscriber, discovered on its own (a loaded
        # machine may match it to sim_rig well after the recorder), has its
        # share of the run too.
        assert observer.spin_until(lambda: observer.recorded(topics.JOINT_STATES) >= 500
                                   and len(observer.trajectory) >= 100, 3 * DEADLINE)
        # While sim_rig still publishes, so that the drain runs its longest; the
        # test subscriber keeps listening.
        recorder.process.send_signal(signal.SIGINT)
        assert observer.spin_until(lambda: recorder.process.poll() is not None, DEADLINE)
        # Not the forced exit (status 1 and every thread's stack), 1.5 s after the signal.
        assert recorder.stop() == 0
        assert 'stacks follow' not in recorder.output()
        sim.process.send_signal(signal.SIGINT)
        assert observer.spin_until(lambda: sim.process.poll() is not None, DEADLINE)
    finally:
        assert sim.stop() == 0
    messages, _ = read_bag(tmp_path / 'bag')
    recorded = [topics.parse_joint_state(_message(raw, JointState), 'joint1').t
                for _, raw in messages['/joint_states']]
    seen = [sample[0] for sample in observer.trajectory]
    # Where both listened (each from its own first match with sim_rig), the
    # bag holds the run up to the stop without a gap.
    assert len(recorded) >= 500
    both_from = max(recorded[0], seen[0])
    assert [t for t in recorded if t >= both_from] == [
        t for t in seen if both_from <= t <= recorded[-1]]
    assert f'/joint_states {len(recorded)}' in recorder.output()


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
@pytest.mark.node_processes
def test_a_stop_at_any_moment_leaves_no_bag_or_a_readable_one(tmp_path, sig):
    rng = random.Random(f'recorder{sig}')
    for index, delay in enumerate(sorted(rng.uniform(0.0, 2.5) for _ in range(3))):
        recorder = _recorder(tmp_path, name=f'bag{index}')
        start = time.monotonic()
        while time.monotonic() - start < delay and recorder.process.poll() is None:
            time.sleep(0.01)  # the random moment itself, not a wait for a condition
        assert recorder.stop(sig) == 0, recorder.output()
        assert 'Traceback' not in recorder.output()
        if (tmp_path / f'bag{index}').exists():
            read_bag(tmp_path / f'bag{index}')  # raises if incomplete
            assert (tmp_path / f'bag{index}' / 'metadata.yaml').is_file()


# Room for a few of the bag's chunks (one a second): a disk that fills.
FILE_SIZE_LIMIT = 256 * 1024


def _limit_file_size():
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, signal.SIG_DFL)
    resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_SIZE_LIMIT, resource.RLIM_INFINITY))


@pytest.mark.node_processes
def test_a_bag_that_cannot_be_written_ends_the_recorder_by_itself(observer, tmp_path,
                                                                  config_dir):
    with open(tmp_path / 'recorder.log', 'w') as log:
        recorder = subprocess.Popen(
            [executable('recorder'), *ros_arguments(output=str(tmp_path / 'bag'),
                                                    diagnostic_rate=10.0)],
            stdout=log, stderr=subprocess.STDOUT, preexec_fn=_limit_file_size)
    sim = NodeProcess('sim_rig', ros_arguments(config_dir / 'paper_sim_stable.yaml',
                                               rate=1000.0), tmp_path)
    try:
        # No signal: the recorder must end itself when the bag stops growing.
        assert observer.spin_until(lambda: recorder.poll() is not None, 6 * DEADLINE)
        assert recorder.returncode == 1
    finally:
        if recorder.poll() is None:
            recorder.kill()
        assert sim.stop() == 0
    output = (tmp_path / 'recorder.log').read_text()
    errors = [line for line in output.splitlines() if '[ERROR]' in line]
    assert len(errors) == 1, output
    assert f'output: cannot write the bag {tmp_path / "bag"}: File too large' in errors[0]
    assert 'Traceback' not in output
    # What reached the file before the limit is the run up to there, counted
    # as the bag holds it, and what was lost is said.
    recording = read_run(tmp_path / 'bag')
    assert len(recording.t) > 0
    last = output.strip().splitlines()[-1]
    # The per-topic counts come before the first '; ', the lost ones after it.
    held = re.search(r'\]: recorded \d+ messages into [^;]*/joint_states (\d+)[,;]', last)
    assert held and int(held.group(1)) == len(recording.t), last
    assert re.search(r'; lost, received but not on the file: [^;]*/joint_states [1-9]', last)
    if (tmp_path / 'bag' / 'metadata.yaml').exists():
        # Room for the summary after the last whole chunk: a complete bag, which any
        # rosbag2 reader opens, with metadata.yaml saying what it holds.
        assert 'no room for the mcap summary' not in last
        with AnyReader([tmp_path / 'bag'], default_typestore=TYPESTORE) as reader:
            (joint_states,) = [c for c in reader.connections if c.topic == '/joint_states']
            assert joint_states.msgcount == len(recording.t)  # metadata.yaml says so too
    else:
        # The last whole chunk ended too near the limit for the summary: the bag is
        # left as a killed recorder leaves it, read up to the cut, and the line says so.
        assert 'no room for the mcap summary: the bag reads as cut short' in last
        assert recording.recovered.startswith('no metadata.yaml, the mcap file ends early')
    assert np.all(np.diff(recording.t) > 0.0)
    assert np.all(np.isfinite(recording.theta)) and np.all(np.isfinite(recording.omega))
