"""The one bag writer, without ROS: flushed, never overwritten, failures kept; read by others."""

import datetime
import errno
import pathlib
import sqlite3
import subprocess
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from musculo_ros.bag import writer
from musculo_ros.bag.format import qos_of_bag, Storage
from musculo_ros.bag.reader import read_run
from musculo_ros.bag.writer import BagWriter, default_output
from musculo_ros.core import wire
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.recording import Durability, History, Qos, Reliability
from musculo_ros.core.vocabulary import Level
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
RELIABLE_VOLATILE = Qos(History.KEEP_LAST, 10, Reliability.RELIABLE, Durability.VOLATILE)
RELIABLE_LATCHED = Qos(History.KEEP_LAST, 1, Reliability.RELIABLE, Durability.TRANSIENT_LOCAL)


# Fill a bag in a process whose files may not grow beyond a limit (a full disk),
# on a clock that flushes every 100 messages; say what the bag holds and lost.
_LIMITED = """
import resource, sys
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.bag.writer import BagWriter
from test_writer import _joint_state
resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, resource.RLIM_INFINITY))
ticks = iter(range(10**6))
bag = BagWriter(sys.argv[1], sys.argv[2], flush_period=100, clock=lambda: next(ticks))
bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
try:
    for k in range(20000):
        bag.write('/joint_states', 10**9 + k * 10**6, _joint_state(k * 10**6, 0.01 * k))
    bag.close()
except InvalidParameter as error:
    print('write' if not bag.closed else 'close', error)
bag.close()
print(bag.counts()[0].count, sum(item.count for item in bag.lost()))
"""


@pytest.mark.parametrize('storage', list(Storage))
def test_a_bag_that_cannot_grow_keeps_and_counts_what_reached_the_file(tmp_path, storage):
    done = subprocess.run([sys.executable, '-c', _LIMITED, str(tmp_path / 'bag'), storage],
                          capture_output=True, text=True, timeout=120,
                          cwd=pathlib.Path(__file__).parent)
    assert done.returncode == 0, done.stderr
    failure, counts = done.stdout.strip().splitlines()
    where, text = failure.split(' ', 1)
    assert where in ('write', 'close')
    # The reason as the storage gives it: EFBIG, or sqlite's own words for it.
    reason = {Storage.MCAP: 'File too large', Storage.SQLITE3: 'disk I/O error'}[storage]
    assert text == f'output: cannot write the bag {tmp_path / "bag"}: {reason}'
    held, lost = map(int, counts.split())
    assert held > 0 and lost > 0
    # The bag is finished with what reached the file, and says so.
    recording = read_run(tmp_path / 'bag')
    assert len(recording.t) == held
    assert np.array_equal(recording.theta, 0.01 * np.arange(held))
    metadata = (tmp_path / 'bag' / 'metadata.yaml').read_text()
    assert f'message_count: {held}\n' in metadata


def _bag_on_a_test_clock(path, storage, count, during=None):
    """Write ``count`` joint states at 1 kHz on the writer's own clock, flushed every second."""
    now = [0.0]
    bag = BagWriter(path, storage, flush_period=1.0, clock=lambda: now[0])
    bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    for k in range(count):
        now[0] = 0.001 * k
        bag.write('/joint_states', 10**9 + k * 10**6, _joint_state(k * 10**6, 0.01 * k))
        if during is not None:
            during(k)
    return bag


def test_a_failed_bag_with_no_room_for_its_summary_is_left_cut_short(tmp_path, monkeypatch):
    bag = _bag_on_a_test_clock(tmp_path / 'bag', Storage.MCAP, 2500)
    (on_file,) = bag.counts(on_file=True)

    # The disk is full: the write fails, and after the cut back to the last whole
    # chunk the summary does not fit either.
    def full():
        raise OSError(errno.EFBIG, 'File too large')
    with pytest.raises(InvalidParameter, match='output: cannot write the bag .*File too large'):
        bag._guard(full)
    monkeypatch.setattr(bag._writer, 'close', lambda: full())
    bag.close()
    assert not bag.summary_written
    # No metadata.yaml, which would promise a complete file: the bag is what a killed
    # recorder leaves, read up to the cut, holding exactly what had reached the file.
    assert not (tmp_path / 'bag' / 'metadata.yaml').exists()
    cut = read_run(tmp_path / 'bag')
    assert cut.recovered.startswith('no metadata.yaml, the mcap file ends early')
    assert len(cut.t) == on_file.count == 2001
    assert np.array_equal(cut.theta, 0.01 * np.arange(2001))
    assert [item.count for item in bag.lost()] == [2500 - 2001]


def test_what_is_written_reaches_the_file_within_the_flush_period(tmp_path):
    def read_while_writing(k):
        if k == 1999:
            # Read by another reader while the writer still writes, as after a kill.
            cut = read_run(tmp_path / 'bag')
            assert cut.recovered.startswith('no metadata.yaml, the mcap file ends early')
            assert 1000 <= len(cut.t) <= 2000
            assert np.array_equal(cut.theta, 0.01 * np.arange(len(cut.t)))
    # 2.5 s at 1 kHz on the writer's clock: some 250 KiB, a quarter of a 1 MiB chunk.
    bag = _bag_on_a_test_clock(tmp_path / 'bag', Storage.MCAP, 2500, read_while_writing)
    assert [item.count for item in bag.counts(on_file=True)] == [2001]
    bag.close()
    assert len(read_run(tmp_path / 'bag').t) == 2500


def test_a_sqlite3_bag_is_committed_within_the_flush_period(tmp_path):
    bag = _bag_on_a_test_clock(tmp_path / 'bag', Storage.SQLITE3, 1500)
    # Read by another connection while the writer still holds the database.
    committed = read_run(tmp_path / 'bag' / 'bag.db3')
    assert len(committed.t) == 1001
    bag.close()


def test_a_rival_that_claims_the_path_first_gets_one_refusal(tmp_path, monkeypatch):
    # The window between the check and the claim: a second recorder started at
    # once on the same output (or on the default name, in the same second).
    real = writer.typestore

    def rival_claims_it():
        (tmp_path / 'bag').mkdir()
        return real()
    monkeypatch.setattr(writer, 'typestore', rival_claims_it)
    with pytest.raises(InvalidParameter, match=r'^output: .*bag exists; a bag is never '
                                               r'overwritten'):
        BagWriter(tmp_path / 'bag')
    assert list((tmp_path / 'bag').iterdir()) == []


@pytest.mark.parametrize('storage', list(Storage))
def test_the_bag_names_the_ros_distribution_as_rosbag2_does(tmp_path, storage):
    bag = BagWriter(tmp_path / 'bag', storage)
    bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    bag.write('/joint_states', 1, _joint_state(0, 0.0))
    bag.close()
    metadata = (tmp_path / 'bag' / 'metadata.yaml').read_text()
    assert '\n  ros_distro: jazzy\n' in metadata and 'rosbags' not in metadata
    if storage is Storage.SQLITE3:
        with sqlite3.connect(tmp_path / 'bag' / 'bag.db3') as connection:
            assert connection.execute('SELECT ros_distro FROM schema').fetchall() == [
                ('jazzy',)]


def test_the_default_name_is_that_of_ros2_bag_record():
    when = datetime.datetime(2026, 12, 13, 17, 4, 5)
    assert default_output(when) == 'rosbag2_2026_12_13-17_04_05'


def _joint_state(stamp_ns, theta):
    seconds, nanoseconds = divmod(stamp_ns, 10**9)
    header = TYPESTORE.types['std_msgs/msg/Header'](
        stamp=TYPESTORE.types['builtin_interfaces/msg/Time'](sec=seconds, nanosec=nanoseconds),
        frame_id='')
    message = TYPESTORE.types['sensor_msgs/msg/JointState'](
        header=header, name=['joint1'], position=np.array([theta]),
        velocity=np.array([0.0]), effort=np.array([], dtype=np.float64))
    return TYPESTORE.serialize_cdr(message, 'sensor_msgs/msg/JointState')


@pytest.mark.parametrize('storage', list(Storage))
def test_a_bag_reads_back_with_the_jazzy_types_and_the_offered_qos(tmp_path, storage):
    path = tmp_path / 'bag'
    bag = BagWriter(path, storage)
    bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState', [RELIABLE_VOLATILE])
    bag.add_topic('/theta_d', 'std_msgs/msg/Float64', [RELIABLE_LATCHED])
    written = [(1_000_000_000 + k * 1_000_000, _joint_state(k * 1_000_000, 0.01 * k))
               for k in range(50)]
    for stamp, data in written:
        bag.write('/joint_states', stamp, data)
    latched = TYPESTORE.serialize_cdr(TYPESTORE.types['std_msgs/msg/Float64'](data=0.2618),
                                      'std_msgs/msg/Float64')
    bag.write('/theta_d', 999_000_000, latched)
    bag.close()
    bag.close()  # a second close does nothing
    assert [(c.topic, c.count) for c in bag.counts()] == [('/joint_states', 50), ('/theta_d', 1)]

    with AnyReader([path], default_typestore=TYPESTORE) as reader:
        connections = {c.topic: c for c in reader.connections}
        assert connections['/joint_states'].msgtype == 'sensor_msgs/msg/JointState'
        assert [qos_of_bag(qos) for qos in connections['/theta_d'].ext.offered_qos_profiles] \
            == [RELIABLE_LATCHED]
        assert 'float64[] position' in connections['/joint_states'].msgdef.data
        read = [(stamp, bytes(raw)) for connection, stamp, raw
                in reader.messages([connections['/joint_states']])]
        assert read == [(stamp, bytes(data)) for stamp, data in written]
        theta = [reader.deserialize(raw, c.msgtype).position[0]
                 for c, _, raw in reader.messages([connections['/joint_states']])]
        assert np.allclose(theta, 0.01 * np.arange(50))
    assert (path / 'metadata.yaml').is_file()


def test_an_existing_output_is_never_overwritten(tmp_path):
    (tmp_path / 'bag').mkdir()
    (tmp_path / 'bag' / 'notes.txt').write_text('keep me')
    with pytest.raises(InvalidParameter, match=r'^output: .*bag exists; a bag is never '
                                               r'overwritten'):
        BagWriter(tmp_path / 'bag')
    assert (tmp_path / 'bag' / 'notes.txt').read_text() == 'keep me'
    with pytest.raises(InvalidParameter, match='is not a directory'):
        BagWriter(tmp_path / 'missing' / 'bag')


def test_an_unknown_message_type_is_refused_naming_the_topic(tmp_path):
    bag = BagWriter(tmp_path / 'bag', Storage.SQLITE3)
    with pytest.raises(InvalidParameter, match='/odd: my_msgs/msg/Odd is not a ROS 2 Jazzy'):
        bag.add_topic('/odd', 'my_msgs/msg/Odd')
    bag.close()


# --- read back by readers other than rosbags -----------------------------------------
# What the recorder writes: the CDR bytes of rclpy's messages, as they came off the wire.

def _recorded_messages():
    """Return ``[(topic, message type, receive ns, rclpy message)]`` of a short run."""
    from builtin_interfaces.msg import Time
    from musculo_ros.nodes import topics
    status = topics.diagnostics_message(Time(sec=2, nanosec=5), Level.WARN, 'converging',
                                        {'state': 'converging', 'run': 's/1'})
    return ([('/theta_d', 'std_msgs/msg/Float64', 10**9, topics.theta_d_message(0.2618)),
             ('/tension_setpoints', 'std_msgs/msg/Float64MultiArray', 10**9 + 1,
              topics.setpoint_message([7.84, 7.03]))]
            + [('/joint_states', 'sensor_msgs/msg/JointState', 10**9 + 10**6 * (k + 1),
                topics.joint_state_message(1.0 + 0.001 * k, 'joint1', 0.01 * k, 0.5, -0.1 * k))
               for k in range(20)]
            + [('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 2 * 10**9 + 7, status)])


def _write_recorded(path, storage):
    from rclpy.serialization import serialize_message
    messages = _recorded_messages()
    bag = BagWriter(path, storage)
    for topic, message_type, _, _ in messages:
        if not bag.has_topic(topic):
            bag.add_topic(topic, message_type, [RELIABLE_VOLATILE])
    for topic, _, received, message in messages:
        bag.write(topic, received, serialize_message(message))
    bag.close()
    return messages


def _parsed(topic, received_ns, message):
    """Return what the wire contract's parser makes of a message, whoever decoded it."""
    if topic == '/joint_states':
        return wire.parse_joint_state(message, 'joint1')
    if topic == '/tension_setpoints':
        return wire.parse_setpoint(message)
    if topic == '/theta_d':
        return wire.parse_theta_d(message)
    return wire.parse_statuses(message, received_ns * 1e-9, name=None)


def test_an_mcap_bag_reads_back_with_the_mcap_librarys_ros2_decoder(tmp_path):
    messages = _write_recorded(tmp_path / 'bag', Storage.MCAP)
    with open(tmp_path / 'bag' / 'bag.mcap', 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        decoded = [(channel.topic, schema.name, schema.encoding, channel.message_encoding,
                    message.log_time, _parsed(channel.topic, message.log_time, ros))
                   for schema, channel, message, ros in reader.iter_decoded_messages()]
    # Decoded from the message definitions in the file, by another library.
    assert decoded == [
        (topic, message_type, 'ros2msg', 'cdr', received, _parsed(topic, received, message))
        for topic, message_type, received, message in messages]
    (status,) = decoded[-1][-1]
    assert status == wire.Status(2.000000007, wire.STATUS_NAME, Level.WARN, 'converging',
                                 {'state': 'converging', 'run': 's/1'})


def test_a_sqlite3_bag_reads_back_with_sqlite_and_rclpy(tmp_path):
    from musculo_ros.nodes.recorder import message_class
    from rclpy.serialization import deserialize_message
    messages = _write_recorded(tmp_path / 'bag', Storage.SQLITE3)
    with sqlite3.connect(tmp_path / 'bag' / 'bag.db3') as connection:
        topics_ = {row[0]: row[1:] for row in connection.execute(
            'SELECT id, name, type, serialization_format FROM topics')}
        rows = connection.execute(
            'SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp').fetchall()
    assert sorted(topics_.values()) == sorted({(topic, message_type, 'cdr')
                                               for topic, message_type, _, _ in messages})
    read = []
    for topic_id, received, data in rows:
        topic, message_type, _ = topics_[topic_id]
        read.append((topic, received, deserialize_message(data, message_class(message_type))))
    assert read == [(topic, received, message) for topic, _, received, message in messages]
