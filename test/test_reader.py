"""The bag reader: a run read back from either storage, its statuses, and every bad bag."""

from concurrent.futures import ThreadPoolExecutor
import math
import shutil
import signal
import sqlite3

from conftest import DEADLINE
from musculo_ros.bag.format import typestore
from musculo_ros.bag.reader import read_run
from musculo_ros.bag.synthetic import write_joint_bag
from musculo_ros.bag.writer import BagWriter
from musculo_ros.core import wire
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.vocabulary import Level
from musculo_ros.tools.closed_loop import NodeProcess, ros_arguments
import numpy as np
import pytest

T = np.arange(0.0, 1.0, 0.01) + 1.7e9  # stamps on the wall clock, as a rig's are
THETA = np.sin(T - T[0])
OMEGA = np.cos(T - T[0])
EFFORT = -0.1 * THETA
SETPOINTS = [(T[10], (7.84, 7.05)), (T[50], (6.0, 5.5))]
TARGETS = [(T[0], 0.2618)]


def write(path, storage='mcap', **changes):
    arguments = {'t': T, 'theta': THETA, 'omega': OMEGA, 'effort': EFFORT,
                 'setpoints': SETPOINTS, 'theta_d': TARGETS, 'storage': storage}
    arguments.update(changes)
    return write_joint_bag(path, **arguments)


@pytest.mark.parametrize('storage,suffix', [('mcap', '.mcap'), ('sqlite3', '.db3')])
def test_a_bare_storage_file_reads_too(tmp_path, storage, suffix):
    bag = write(tmp_path / 'bag', storage)
    files = list(bag.glob(f'*{suffix}'))
    assert len(files) == 1
    recording = read_run(files[0])
    assert recording.storage == storage
    assert len(recording.t) == len(T)


def test_joint_states_without_effort_read_as_nan_and_receive_times_are_kept(tmp_path):
    recording = read_run(write(tmp_path / 'bag', effort=None, setpoints=(), theta_d=(),
                               received_offset=-12.5))
    assert not recording.has_effort
    assert np.all(np.isnan(recording.effort))
    assert np.allclose(recording.received, T - 12.5, rtol=0.0, atol=1e-6)
    assert recording.setpoints.shape == (0, 2)
    assert len(recording.theta_d_values) == 0


def test_setpoints_that_no_rig_would_take_are_left_out(tmp_path):
    bad = [(T[5], (1.0, math.nan)), (T[6], (-1.0, 2.0)), (T[7], (1.0, 2.0))]
    recording = read_run(write(tmp_path / 'bag', setpoints=bad))
    assert recording.setpoints.tolist() == [[1.0, 2.0]]


def test_targets_not_finite_are_left_out(tmp_path):
    targets = [(T[1], math.nan), (T[2], 0.3), (T[3], math.inf)]
    recording = read_run(write(tmp_path / 'bag', theta_d=targets))
    assert recording.theta_d_values.tolist() == [0.3]
    assert np.allclose(recording.theta_d_received, [T[2]], rtol=0.0, atol=1e-6)


def test_joint_states_not_finite_are_kept_for_the_analysis_to_count(tmp_path):
    theta, omega = THETA.copy(), OMEGA.copy()
    theta[3], omega[7] = math.nan, math.inf
    recording = read_run(write(tmp_path / 'bag', theta=theta, omega=omega))
    assert len(recording.t) == len(T)
    assert math.isnan(recording.theta[3]) and recording.omega[7] == math.inf
    assert np.array_equal(np.isfinite(recording.theta), np.isfinite(theta))


STATUSES = [
    wire.Status(T[0] + 0.25, wire.STATUS_NAME, Level.OK, 'waiting', {'state': 'waiting'}),
    wire.Status(T[0] + 0.25, wire.RECORDER_STATUS_NAME, Level.OK, 'recording: 10 messages',
                {'output': 'bag', 'messages /joint_states': '10'}),
    wire.Status(T[0] + 0.75, wire.STATUS_NAME, Level.WARN, 'converging; settling',
                {'session': 's', 'run': 's/1', 'state': 'converging'}),
]


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_the_statuses_of_every_name_come_back_as_received(tmp_path, storage):
    recording = read_run(write(tmp_path / 'bag', storage, statuses=STATUSES,
                               received_offset=-2.0))
    assert len(recording.statuses) == len(STATUSES)
    for read, written in zip(recording.statuses, STATUSES):
        # Stamped with the bag's receive time, to the nanosecond.
        assert read.stamp == pytest.approx(written.stamp - 2.0, abs=1e-6)
        assert (read.name, read.level, read.message, read.values) == (
            written.name, written.level, written.message, written.values)
        assert list(read.values) == list(written.values)  # in the order sent
    assert recording.statuses[2].level is Level.WARN


def test_a_bag_without_statuses_reads_with_none(tmp_path):
    assert read_run(write(tmp_path / 'bag')).statuses == ()


def _bag_of(path, messages):
    """Write ``[(topic, message type, receive ns, message from the types)]``; return the path."""
    bag = BagWriter(path)
    types = typestore().types
    for topic, message_type, received, message in messages:
        if not bag.has_topic(topic):
            bag.add_topic(topic, message_type)
        bag.write(topic, received, typestore().serialize_cdr(message(types), message_type))
    bag.close()
    return path


def _joint_state(types):
    return types['sensor_msgs/msg/JointState'](
        header=types['std_msgs/msg/Header'](
            stamp=types['builtin_interfaces/msg/Time'](sec=1, nanosec=0), frame_id=''),
        name=['joint1'], position=np.array([0.1]), velocity=np.array([0.0]),
        effort=np.array([]))


def test_a_status_array_of_no_diagnostic_level_is_left_out(tmp_path):
    def array(level):
        def make(types):
            status = types['diagnostic_msgs/msg/DiagnosticStatus'](
                level=level, name=wire.STATUS_NAME, message='m', hardware_id='', values=[])
            return types['diagnostic_msgs/msg/DiagnosticArray'](
                header=types['std_msgs/msg/Header'](
                    stamp=types['builtin_interfaces/msg/Time'](sec=0, nanosec=0),
                    frame_id=''),
                status=[status])
        return make
    bag = _bag_of(tmp_path / 'bag', [
        ('/joint_states', 'sensor_msgs/msg/JointState', 1, _joint_state),
        ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 2 * 10**9, array(9)),
        ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 3 * 10**9, array(2))])
    (status,) = read_run(bag).statuses
    assert (status.stamp, status.level) == (3.0, Level.ERROR)


def test_diagnostics_of_another_type_are_named(tmp_path):
    bag = _bag_of(tmp_path / 'bag', [
        ('/joint_states', 'sensor_msgs/msg/JointState', 1, _joint_state),
        ('/diagnostics', 'std_msgs/msg/Float64', 2,
         lambda types: types['std_msgs/msg/Float64'](data=0.3))])
    assert 'is std_msgs/msg/Float64, expected diagnostic_msgs/msg/DiagnosticArray' in \
        error_of(bag)


def error_of(path, **options):
    with pytest.raises(InvalidParameter) as raised:
        read_run(path, **options)
    message = str(raised.value)
    assert '\n' not in message
    return message


def write_one(path, topic, msgtype, message):
    """Write a bag of one message of one topic; ``message`` makes it from the types."""
    bag = BagWriter(path)
    bag.add_topic(topic, msgtype)
    bag.write(topic, 1, typestore().serialize_cdr(message(typestore().types), msgtype))
    bag.close()
    return path


def test_a_missing_path(tmp_path):
    assert 'no such file' in error_of(tmp_path / 'nothing')


def test_something_that_is_not_a_bag(tmp_path):
    (tmp_path / 'notes.txt').write_text('hello')
    assert 'cannot be read as a rosbag2 bag' in error_of(tmp_path / 'notes.txt')
    (tmp_path / 'empty').mkdir()
    assert 'cannot be read as a rosbag2 bag' in error_of(tmp_path / 'empty')


def test_a_truncated_mcap_file(tmp_path):
    bag = write(tmp_path / 'bag', 'mcap')
    storage_file = next(bag.glob('*.mcap'))
    data = storage_file.read_bytes()
    storage_file.write_bytes(data[:len(data) // 2])  # inside its one chunk
    assert error_of(bag).endswith(': the recording was cut short (the mcap file ends early) '
                                  'and holds no complete chunk: no message can be read')


def test_a_garbled_sqlite_database(tmp_path):
    bag = write(tmp_path / 'bag', 'sqlite3')
    database = next(bag.glob('*.db3'))
    data = bytearray(database.read_bytes())
    data[100:4000] = bytes(len(data[100:4000]))
    database.write_bytes(bytes(data))
    assert 'cannot be read' in error_of(bag)


def test_a_sqlite_database_without_its_tables(tmp_path):
    bag = write(tmp_path / 'bag', 'sqlite3')
    with sqlite3.connect(next(bag.glob('*.db3'))) as connection:
        connection.execute('DROP TABLE messages')
    assert 'cannot be read' in error_of(bag)


def test_a_garbled_metadata_file(tmp_path):
    bag = write(tmp_path / 'bag', 'mcap')
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed')
    assert 'cannot be read' in error_of(bag)
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: {version: 9}\n')
    assert 'cannot be read' in error_of(bag)


def test_a_bag_whose_storage_file_is_gone(tmp_path):
    bag = write(tmp_path / 'bag', 'mcap')
    for path in bag.glob('*.mcap'):
        path.unlink()
    assert 'missing' in error_of(bag)


def test_a_bag_without_joint_states(tmp_path):
    bag = write_one(tmp_path / 'bag', '/theta_d', 'std_msgs/msg/Float64',
                    lambda types: types['std_msgs/msg/Float64'](data=0.3))
    message = error_of(bag)
    assert 'no /joint_states' in message and '/theta_d' in message


def test_a_bag_without_samples_of_our_joint(tmp_path):
    bag = write(tmp_path / 'bag', joint_name='elbow')
    message = error_of(bag)
    assert "joint 'joint1'" in message and 'elbow' in message
    assert len(read_run(bag, joint_name='elbow').t) == len(T)


def test_a_bag_copied_without_its_metadata_still_names_the_problem(tmp_path):
    bag = write(tmp_path / 'bag', 'sqlite3')
    copy = tmp_path / 'copy'
    copy.mkdir()
    for path in bag.glob('*.db3'):
        shutil.copy(path, copy / path.name)
    assert 'cannot be read as a rosbag2 bag' in error_of(copy)


def test_joint_states_of_another_type_are_named(tmp_path):
    bag = write_one(tmp_path / 'bag', '/joint_states', 'std_msgs/msg/Float64',
                    lambda types: types['std_msgs/msg/Float64'](data=0.3))
    assert 'is std_msgs/msg/Float64, expected sensor_msgs/msg/JointState' in error_of(bag)


def test_a_topic_recorded_without_its_leading_slash_is_the_same_topic(tmp_path):
    def joint_state(types):
        stamp = types['builtin_interfaces/msg/Time'](sec=3, nanosec=5)
        return types['sensor_msgs/msg/JointState'](
            header=types['std_msgs/msg/Header'](stamp=stamp, frame_id=''), name=['joint1'],
            position=np.array([0.25]), velocity=np.array([0.0]), effort=np.array([]))
    bag = write_one(tmp_path / 'bag', 'joint_states', 'sensor_msgs/msg/JointState', joint_state)
    recording = read_run(bag)
    assert recording.theta.tolist() == [0.25]
    assert recording.t[0] == pytest.approx(3.000000005)


def test_an_mcap_file_cut_inside_a_chunk_is_read_up_to_the_cut(tmp_path):
    # As a killed recorder leaves it: no metadata.yaml and an mcap file without
    # its summary, ending inside a chunk; the whole chunks before the cut are the run.
    count = 20000  # several 1 MiB chunks
    t = 0.001 * np.arange(count)
    bag = write_joint_bag(tmp_path / 'bag', t, 0.1 + 0.01 * np.sin(t), np.cos(t),
                          setpoints=[(0.0, (7.84, 7.03))], theta_d=[(0.0, 0.2618)])
    (bag / 'metadata.yaml').unlink()
    storage_file = next(bag.glob('*.mcap'))
    data = storage_file.read_bytes()
    storage_file.write_bytes(data[:int(len(data) * 0.7)])
    recording = read_run(bag)
    kept = len(recording.t)
    assert 0.3 * count < kept < 0.7 * count
    assert np.allclose(recording.t, t[:kept], rtol=0.0, atol=1e-9)  # stamps in whole ns
    assert np.array_equal(recording.theta, 0.1 + 0.01 * np.sin(t[:kept]))
    assert recording.setpoints.tolist() == [[7.84, 7.03]]
    assert recording.storage == 'mcap'
    assert recording.recovered.startswith('no metadata.yaml, the mcap file ends early: ')


def test_a_cut_before_the_first_chunk_says_the_recording_was_cut_short(tmp_path):
    # What a recorder killed before its first chunk reached the disk leaves.
    bag = write(tmp_path / 'bag', 'mcap')
    (bag / 'metadata.yaml').unlink()
    storage_file = next(bag.glob('*.mcap'))
    storage_file.write_bytes(storage_file.read_bytes()[:200])
    assert error_of(bag) == (f'{bag}: the recording was cut short (no metadata.yaml, the '
                             'mcap file ends early) and holds no complete chunk: no message '
                             'can be read')


@pytest.mark.node_processes
def test_a_bag_of_a_recorder_killed_mid_run_is_read_up_to_the_kill(observer, tmp_path,
                                                                   config_dir):
    recorder = NodeProcess('recorder', ros_arguments(output=str(tmp_path / 'bag'),
                                                     diagnostic_rate=10.0), tmp_path)
    assert observer.spin_until(lambda: observer.recorder_status is not None, DEADLINE)
    sim = NodeProcess('sim_rig', ros_arguments(config_dir / 'paper_sim_stable.yaml',
                                               rate=1000.0), tmp_path)
    try:
        # Some chunks on the disk, as the recorder says; far fewer joint states
        # than fill the 1 MiB chunk that rosbags alone would wait for.
        # The test subscriber, matched to sim_rig on its own (on a loaded machine
        # perhaps well after the recorder), hears the run too.
        assert observer.spin_until(
            lambda: int((observer.recorder_status or {}).get('on file /joint_states', 0))
            >= 1000 and len(observer.trajectory) >= 100, 6 * DEADLINE)
        # The file is read in another thread while the test subscriber spins: one
        # that stops spinning for longer than its queue lasts (1000 samples) loses
        # samples.
        with ThreadPoolExecutor(1) as reader:
            def read_spinning():
                reading = reader.submit(read_run, tmp_path / 'bag')
                assert observer.spin_until(reading.done, DEADLINE)
                return reading.result()
            # And the file holds samples the test subscriber heard too (it may
            # have joined after the recorder's last flush): read it at each flush.
            first_heard = observer.trajectory[0][0]
            while read_spinning().t[-1] < first_heard:
                flushed = observer.recorder_status['on file /joint_states']
                assert observer.spin_until(
                    lambda: observer.recorder_status['on file /joint_states'] != flushed,
                    DEADLINE)
            recorder.process.kill()
            said_on_file = int(observer.recorder_status['on file /joint_states'])
            assert recorder.stop() == -signal.SIGKILL
            recording = read_spinning()
        # The test subscriber, busy or descheduled on a loaded machine, may still
        # hold the recorder's last samples in its queue: let it take them.
        assert observer.spin_until(lambda: observer.trajectory[-1][0] >= recording.t[-1],
                                   DEADLINE)
        seen = list(observer.trajectory)
    finally:
        recorder.stop()
        assert sim.stop() == 0
    assert not (tmp_path / 'bag' / 'metadata.yaml').exists()
    assert recording.recovered.startswith('no metadata.yaml, the mcap file ends early: ')
    recorded = list(zip(recording.t, recording.theta, recording.omega))
    # All that the recorder said had reached the file before the kill is there:
    # it lost at most what came in since its last flush (FLUSH_PERIOD).
    assert len(recorded) >= said_on_file > 0
    assert np.all(np.diff(recording.t) > 0.0)  # in order, each sample once
    assert np.all(np.isfinite(recording.theta)) and np.all(np.isfinite(recording.omega))
    # Each sample is one sim_rig sent, as the test subscriber heard it, from the
    # subscriber's first sample on (before it, only the recorder listened): so
    # no more were read than were sent, and none is corrupt.
    heard = {t: (theta, omega) for t, theta, omega, _ in seen}
    both = [(t, theta, omega) for t, theta, omega in recorded if t >= seen[0][0]]
    assert both and all(heard.get(t) == (theta, omega) for t, theta, omega in both)
