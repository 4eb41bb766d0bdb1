"""The wire contract's parsers on any object with the message's fields: rclpy, rosbags, plain."""

import math
from types import SimpleNamespace

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from musculo_ros.bag.format import typestore
from musculo_ros.core import wire
from musculo_ros.core.convergence import JointSample
from musculo_ros.core.vocabulary import Level
from musculo_ros.nodes import topics
import numpy as np
import pytest
from rclpy.serialization import serialize_message


def joint_state(names, position, velocity, effort=(), sec=1, nanosec=0):
    """Return a JointState as a plain object: its fields only (arrays, as rosbags gives them)."""
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
                           name=list(names), position=np.array(position, dtype=float),
                           velocity=np.array(velocity, dtype=float),
                           effort=np.array(effort, dtype=float))


def status(name, level, message='', values=()):
    return SimpleNamespace(name=name, level=level, message=message, hardware_id='x',
                           values=[SimpleNamespace(key=k, value=v) for k, v in values])


def raises_naming(field, call, *args, **kwargs):
    """Assert that ``call`` raises ValueError whose text starts with ``field:``; return it."""
    with pytest.raises(ValueError) as error:
        call(*args, **kwargs)
    assert str(error.value).startswith(f'{field}:'), str(error.value)
    return str(error.value)


# --- time ----------------------------------------------------------------------------

@pytest.mark.parametrize('t', [0.0, 1e-9, 0.5, 12.345678901, 0.9999999996, 86400.000000001])
def test_stamp_fields_and_seconds_round_trip_to_a_nanosecond(t):
    sec, nanosec = wire.stamp_fields(t)
    assert type(sec) is int and type(nanosec) is int
    assert 0 <= nanosec < 1000000000
    assert abs(wire.seconds(SimpleNamespace(sec=sec, nanosec=nanosec)) - t) <= 1e-9


# --- /joint_states -------------------------------------------------------------------

def test_a_joint_state_of_plain_fields_gives_the_sample_of_its_joint():
    message = joint_state(['wrist', 'joint1'], [1.0, 2.0], [3.0, 4.0], [5.0, 6.0], 3, 500000000)
    assert wire.parse_joint_state(message, 'joint1') == JointSample(3.5, 2.0, 4.0, 6.0)
    assert wire.parse_joint_state(message, 'wrist') == JointSample(3.5, 1.0, 3.0, 5.0)


def test_the_refusals_of_a_joint_state_name_the_field():
    assert 'joint1' in raises_naming('name', wire.parse_joint_state,
                                     joint_state(['elbow'], [0.0], [0.0]), 'joint1')
    raises_naming('position', wire.parse_joint_state, joint_state(['joint1'], [], [0.0]),
                  'joint1')
    raises_naming('velocity', wire.parse_joint_state,
                  joint_state(['wrist', 'joint1'], [0.0, 0.1], [0.0]), 'joint1')
    raises_naming('position[1]', wire.parse_joint_state,
                  joint_state(['wrist', 'joint1'], [0.0, math.nan], [0.0, 0.0]), 'joint1')
    raises_naming('velocity[0]', wire.parse_joint_state,
                  joint_state(['joint1'], [0.0], [math.inf]), 'joint1')


def test_a_reader_that_counts_non_finite_samples_gets_them_back():
    message = joint_state(['joint1'], [math.nan], [math.inf], [math.nan])
    sample = wire.parse_joint_state(message, 'joint1', require_finite=False)
    assert math.isnan(sample.theta) and sample.omega == math.inf
    assert sample.effort is None
    # The joint and the arrays are still required.
    raises_naming('name', wire.parse_joint_state, message, 'elbow', require_finite=False)
    raises_naming('velocity', wire.parse_joint_state, joint_state(['joint1'], [0.0], []),
                  'joint1', require_finite=False)


def test_an_effort_absent_or_not_finite_is_none():
    assert wire.parse_joint_state(joint_state(['joint1'], [0.1], [0.2]), 'joint1').effort is None
    for bad in (math.nan, math.inf, -math.inf):
        sample = wire.parse_joint_state(joint_state(['joint1'], [0.1], [0.2], [bad]), 'joint1')
        assert sample == JointSample(1.0, 0.1, 0.2, None)


# --- /tension_setpoints --------------------------------------------------------------

def test_a_setpoint_of_plain_data_gives_its_tensions_as_floats():
    tensions = wire.parse_setpoint(SimpleNamespace(data=np.array([7.84, 7.03])))
    assert tensions == [7.84, 7.03] and all(type(f) is float for f in tensions)
    assert wire.parse_setpoint(SimpleNamespace(data=[0.0, 20.0]), max_tension=20.0) == [0.0, 20.0]


@pytest.mark.parametrize('data,field', [([], 'data'), ([1.0, 2.0, 3.0], 'data'),
                                        ([1.0, math.nan], 'data[1]'), ([-0.5, 1.0], 'data[0]'),
                                        ([1.0, 20.5], 'data[1]')])
def test_the_refusals_of_a_setpoint_name_the_field(data, field):
    raises_naming(field, wire.parse_setpoint, SimpleNamespace(data=np.array(data)),
                  max_tension=20.0)


# --- /theta_d ------------------------------------------------------------------------

def test_a_theta_d_of_plain_data_gives_its_angle_and_refuses_a_non_finite_one():
    value = wire.parse_theta_d(SimpleNamespace(data=np.float64(0.2618)))
    assert value == 0.2618 and type(value) is float
    for bad in (math.nan, math.inf):
        raises_naming('data', wire.parse_theta_d, SimpleNamespace(data=bad))


# --- dropped messages ---------------------------------------------------------------

@pytest.mark.parametrize('topic, parse, bad, what', [
    (wire.JOINT_STATES, lambda m: wire.parse_joint_state(m, 'joint1'),
     joint_state(['elbow'], [0.0], [0.0]), 'a joint state'),
    (wire.TENSION_SETPOINTS, wire.parse_setpoint, SimpleNamespace(data=[1.0]),
     'a setpoint on /tension_setpoints'),
    (wire.THETA_D, wire.parse_theta_d, SimpleNamespace(data=math.nan), 'a message on /theta_d'),
])
def test_a_dropped_message_is_one_line_saying_what_was_dropped_and_the_parsers_reason(
        topic, parse, bad, what):
    with pytest.raises(ValueError) as error:
        parse(bad)
    assert wire.dropped_text(topic, error.value) == f'dropped {what}: {error.value}'


# --- /diagnostics --------------------------------------------------------------------

def test_statuses_come_back_stamped_with_the_receive_time_given():
    array = SimpleNamespace(status=[
        status(wire.STATUS_NAME, 1, 'converged; hm', [('state', 'converged'), ('run', 's/2')]),
        status(wire.RECORDER_STATUS_NAME, 0, 'recording')])
    (found,) = wire.parse_statuses(array, 12.5)
    assert found == wire.Status(12.5, wire.STATUS_NAME, Level.WARN, 'converged; hm',
                                {'state': 'converged', 'run': 's/2'})
    assert found.level is Level.WARN
    assert list(found.values) == ['state', 'run']  # in the order sent
    assert [s.name for s in wire.parse_statuses(array, 0.0, name=None)] == [
        wire.STATUS_NAME, wire.RECORDER_STATUS_NAME]
    assert wire.parse_statuses(array, 0.0, name='someone/else') == []


@pytest.mark.parametrize('level', list(Level))
def test_a_level_as_rclpy_bytes_or_as_a_rosbags_int_is_the_same_level(level):
    for given in (bytes([level]), int(level), np.uint8(level)):
        (found,) = wire.parse_statuses(SimpleNamespace(status=[status('n', given)]), 0.0,
                                       name='n')
        assert found.level is level


def test_a_status_of_no_diagnostic_level_is_refused_naming_the_level():
    text = raises_naming('level', wire.parse_statuses,
                         SimpleNamespace(status=[status('n', bytes([7]))]), 0.0, name='n')
    assert '7' in text


# --- one parser for both libraries ---------------------------------------------------

def test_the_nodes_parse_with_the_wires_parsers():
    for name in ('parse_joint_state', 'parse_setpoint', 'parse_theta_d', 'seconds',
                 'stamp_fields'):
        assert getattr(topics, name) is getattr(wire, name)
    for name in ('JOINT_STATES', 'TENSION_SETPOINTS', 'THETA_D', 'DIAGNOSTICS', 'CLOCK',
                 'STATUS_NAME', 'ENCODER_STATUS_NAME', 'COMMANDER_STATUS_NAME',
                 'RECORDER_STATUS_NAME', 'HARDWARE_ID'):
        assert getattr(topics, name) == getattr(wire, name)


def _as_rosbags(message, message_type):
    """Return an rclpy message as rosbags deserialises it from the same CDR bytes."""
    return typestore().deserialize_cdr(serialize_message(message), message_type)


def test_an_rclpy_message_and_its_rosbags_twin_parse_alike():
    joint = topics.joint_state_message(12.25, 'joint1', 0.2617, -0.5, 0.0125)
    assert wire.parse_joint_state(_as_rosbags(joint, 'sensor_msgs/msg/JointState'),
                                  'joint1') == wire.parse_joint_state(joint, 'joint1')
    setpoint = topics.setpoint_message([7.84, 7.03])
    assert wire.parse_setpoint(_as_rosbags(setpoint, 'std_msgs/msg/Float64MultiArray')) == \
        wire.parse_setpoint(setpoint)
    target = topics.theta_d_message(0.2618)
    assert wire.parse_theta_d(_as_rosbags(target, 'std_msgs/msg/Float64')) == \
        wire.parse_theta_d(target)
    array = DiagnosticArray(status=[
        DiagnosticStatus(name=wire.STATUS_NAME, level=bytes([2]), message='m',
                         values=[KeyValue(key='k', value='v')])])
    assert wire.parse_statuses(_as_rosbags(array, 'diagnostic_msgs/msg/DiagnosticArray'),
                               3.0) == wire.parse_statuses(array, 3.0) == [
        wire.Status(3.0, wire.STATUS_NAME, Level.ERROR, 'm', {'k': 'v'})]
