"""Synthetic bags: a run from arrays, by the one writer, as the recorder would record it."""

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from musculo_ros.bag.format import MESSAGE_TYPES
from musculo_ros.bag.reader import read_run
from musculo_ros.core import wire
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.vocabulary import Level
from musculo_ros.nodes import topics
import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from test_reader import EFFORT, OMEGA, SETPOINTS, STATUSES, T, TARGETS, THETA, write


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_written_bag_reads_back_as_written(tmp_path, storage):
    recording = read_run(write(tmp_path / 'bag', storage))
    assert recording.storage == storage
    assert recording.joint_name == 'joint1'
    assert np.allclose(recording.t, T, rtol=0.0, atol=1e-6)  # stamps to the nanosecond
    assert np.array_equal(recording.theta, THETA)
    assert np.array_equal(recording.omega, OMEGA)
    assert np.array_equal(recording.effort, EFFORT)
    assert np.allclose(recording.received, T, rtol=0.0, atol=1e-6)
    assert np.array_equal(recording.setpoints, [f for _, f in SETPOINTS])
    assert np.allclose(recording.setpoint_received, [at for at, _ in SETPOINTS], atol=1e-6)
    assert recording.theta_d_values.tolist() == [0.2618]


def test_the_writer_refuses_an_unknown_storage(tmp_path):
    with pytest.raises(InvalidParameter) as refused:
        write(tmp_path / 'bag', storage='csv')
    assert str(refused.value) == "storage: must be one of mcap, sqlite3, got 'csv'"
    assert not (tmp_path / 'bag').exists()


def _messages(path):
    """Return ``[(topic, receive ns, CDR bytes)]`` of a bag, in the order received."""
    with AnyReader([path]) as reader:
        return [(connection.topic, received, bytes(raw))
                for connection, received, raw in reader.messages()]


def test_its_messages_are_those_the_nodes_send(tmp_path):
    # Decoded by rclpy, each message equals the one the nodes' builders make:
    # a synthetic bag is what the recorder would record of sim_rig, the
    # commander and the monitor.
    path = write(tmp_path / 'bag', statuses=STATUSES)
    decoded = {topic: [] for topic in MESSAGE_TYPES}
    classes = {'/joint_states': JointState, '/tension_setpoints': Float64MultiArray,
               '/theta_d': Float64, '/diagnostics': DiagnosticArray}
    for topic, _, data in _messages(path):
        decoded[topic].append(deserialize_message(data, classes[topic]))
    assert decoded['/joint_states'] == [
        topics.joint_state_message(t, 'joint1', theta, omega, effort)
        for t, theta, omega, effort in zip(T, THETA, OMEGA, EFFORT)]
    assert decoded['/tension_setpoints'] == [topics.setpoint_message(f) for _, f in SETPOINTS]
    assert decoded['/theta_d'] == [topics.theta_d_message(value) for _, value in TARGETS]
    assert decoded['/diagnostics'] == [
        topics.diagnostics_message(topics.stamp(s.stamp), s.level, s.message, s.values, s.name)
        for s in STATUSES]


def test_joint_states_without_effort_are_those_an_encoder_sends(tmp_path):
    path = write(tmp_path / 'bag', effort=None)
    joint_states = [deserialize_message(data, JointState)
                    for topic, _, data in _messages(path) if topic == '/joint_states']
    assert joint_states[5] == topics.joint_state_message(T[5], 'joint1', THETA[5], OMEGA[5])


def test_messages_go_into_the_bag_in_the_order_received(tmp_path):
    statuses = [wire.Status(T[3] + 5e-4, wire.STATUS_NAME, Level.OK, 'waiting', {}),
                wire.Status(T[0] - 1.0, wire.STATUS_NAME, Level.STALE, 'first', {})]
    path = write(tmp_path / 'bag', statuses=statuses, received_offset=0.5)
    messages = _messages(path)
    received = [ns for _, ns, _ in messages]
    assert received == sorted(received)
    assert received[0] == round((T[0] - 1.0 + 0.5) * 1e9)
    topics_in_order = [topic for topic, _, _ in messages]
    # At one receive time, the order given: the joint state at T[0] before the target.
    assert topics_in_order[:3] == ['/diagnostics', '/joint_states', '/theta_d']
    # The status between the joint states at T[3] and T[4].
    at = topics_in_order.index('/diagnostics', 1)
    joint_times = [ns for topic, ns, _ in messages if topic == '/joint_states']
    assert joint_times[3] < received[at] < joint_times[4]
    assert deserialize_message(messages[0][2], DiagnosticArray).header.stamp == \
        Time(sec=int(T[0] - 1.0), nanosec=0)
