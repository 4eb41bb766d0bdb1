"""The wire contract: every message built and parsed, in process and without nodes."""

import math

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from musculo_ros.core.convergence import JointSample
from musculo_ros.core.vocabulary import Level
from musculo_ros.nodes import topics
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray


def joint_state(names, position, velocity, effort=(), t=(1, 0)):
    message = JointState()
    message.header.stamp = Time(sec=t[0], nanosec=t[1])
    message.name = list(names)
    message.position = [float(x) for x in position]
    message.velocity = [float(x) for x in velocity]
    message.effort = [float(x) for x in effort]
    return message


def raises_naming(field, call, *args, **kwargs):
    """Assert that ``call`` raises ValueError whose text starts with ``field:``; return it."""
    with pytest.raises(ValueError) as error:
        call(*args, **kwargs)
    assert str(error.value).startswith(f'{field}:'), str(error.value)
    return str(error.value)


# --- /joint_states -------------------------------------------------------------------

def test_joint_state_round_trip():
    message = topics.joint_state_message(12.25, 'joint1', 0.2617, -0.5, 0.0125)
    assert list(message.name) == ['joint1']
    sample = topics.parse_joint_state(message, 'joint1')
    assert isinstance(sample, JointSample)
    assert sample == JointSample(12.25, 0.2617, -0.5, 0.0125)


def test_a_refilled_joint_state_is_the_message_built_anew():
    refill = topics.JointStateRefill('joint1')
    for t, theta, omega, effort in ((12.25, 0.2617, -0.5, 0.0125), (0.9999999996, -1.0, 3.0, 0.0),
                                    (86400.000000001, 1.5, 0.0, -2.5)):
        assert refill.fill(t, theta, omega, effort) == topics.joint_state_message(
            t, 'joint1', theta, omega, effort)
    without = topics.JointStateRefill('joint2', with_effort=False)
    assert without.fill(1.5, 0.1, 0.2) == topics.joint_state_message(1.5, 'joint2', 0.1, 0.2)


def test_joint_state_of_the_right_joint_among_several():
    message = joint_state(['wrist', 'joint1', 'elbow'], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0],
                          [7.0, 8.0, 9.0], t=(3, 500000000))
    assert topics.parse_joint_state(message, 'joint1') == JointSample(3.5, 2.0, 5.0, 8.0)
    assert topics.parse_joint_state(message, 'elbow') == JointSample(3.5, 3.0, 6.0, 9.0)


def test_a_missing_joint_is_named():
    message = topics.joint_state_message(1.0, 'joint2', 0.1, 0.0, 0.0)
    text = raises_naming('name', topics.parse_joint_state, message, 'joint1')
    assert 'joint1' in text


def test_an_empty_position_array_is_named():
    raises_naming('position', topics.parse_joint_state, joint_state(['joint1'], [], [0.0]),
                  'joint1')


def test_a_velocity_shorter_than_the_joints_index_is_named():
    message = joint_state(['wrist', 'joint1'], [0.1, 0.2], [0.3], [0.0, 0.0])
    raises_naming('velocity', topics.parse_joint_state, message, 'joint1')


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_a_position_or_velocity_not_finite_is_named_with_its_index(bad):
    raises_naming('position[0]', topics.parse_joint_state,
                  topics.joint_state_message(1.0, 'joint1', bad, 0.0, 0.0), 'joint1')
    raises_naming('velocity[0]', topics.parse_joint_state,
                  topics.joint_state_message(1.0, 'joint1', 0.0, bad, 0.0), 'joint1')
    message = joint_state(['wrist', 'joint1'], [0.0, bad], [0.0, 0.0])
    raises_naming('position[1]', topics.parse_joint_state, message, 'joint1')


def test_an_effort_missing_or_unmeasured_is_none():
    assert topics.parse_joint_state(joint_state(['joint1'], [0.1], [0.2]),
                                    'joint1').effort is None
    # Effort for the first joint only: none for the second.
    message = joint_state(['wrist', 'joint1'], [0.0, 0.1], [0.0, 0.2], [1.5])
    assert topics.parse_joint_state(message, 'joint1').effort is None
    assert topics.parse_joint_state(message, 'wrist').effort == 1.5
    for bad in (math.nan, math.inf):
        sample = topics.parse_joint_state(
            topics.joint_state_message(1.0, 'joint1', 0.1, 0.2, bad), 'joint1')
        assert sample.effort is None
        assert (sample.theta, sample.omega) == (0.1, 0.2)


# --- /tension_setpoints --------------------------------------------------------------

def test_setpoint_round_trip():
    message = topics.setpoint_message([7.84, 7.028915540235608])
    assert isinstance(message, Float64MultiArray)
    assert [(d.label, d.size) for d in message.layout.dim] == [('muscles', 2)]
    assert topics.parse_setpoint(message) == [7.84, 7.028915540235608]
    assert topics.parse_setpoint(message, max_tension=20.0) == [7.84, 7.028915540235608]
    assert topics.parse_setpoint(topics.setpoint_message([0.0, 20.0]), 20.0) == [0.0, 20.0]


@pytest.mark.parametrize('data', [[], [7.84], [7.84, 7.03, 1.0]])
def test_a_setpoint_of_the_wrong_length_is_named(data):
    raises_naming('data', topics.parse_setpoint, Float64MultiArray(data=data))


@pytest.mark.parametrize('bad', [-0.5, math.nan, math.inf, -math.inf])
def test_a_bad_tension_is_named_with_its_index(bad):
    raises_naming('data[1]', topics.parse_setpoint, topics.setpoint_message([7.84, bad]))
    raises_naming('data[0]', topics.parse_setpoint, topics.setpoint_message([bad, 7.84]))


def test_a_tension_above_the_limit_is_named_with_the_limit():
    text = raises_naming('data[1]', topics.parse_setpoint,
                         topics.setpoint_message([7.84, 20.5]), max_tension=20.0)
    assert 'control.max_tension' in text
    assert '20.5' in text


# --- /theta_d ------------------------------------------------------------------------

def test_theta_d_round_trip():
    assert topics.parse_theta_d(topics.theta_d_message(0.2617993877991494)) == \
        0.2617993877991494
    assert topics.parse_theta_d(topics.theta_d_message(-1)) == -1.0


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_a_theta_d_not_finite_is_named(bad):
    raises_naming('data', topics.parse_theta_d, Float64(data=bad))


# --- /diagnostics --------------------------------------------------------------------

def test_diagnostics_round_trip():
    values = {'session': 'abc', 'run': 'abc/2', 'state': 'converged', 'theta_d': '0.26'}
    array = topics.diagnostics_message(Time(sec=4, nanosec=5), Level.WARN, 'converged; hm',
                                       values)
    assert array.header.stamp == Time(sec=4, nanosec=5)
    found = topics.parse_statuses(array)
    assert found == [(1, 'converged; hm', values)]
    level, _, parsed = found[0]
    assert level is Level.WARN
    assert list(parsed) == list(values)  # in the order published


@pytest.mark.parametrize('level', list(Level))
def test_every_level_comes_back_as_itself(level):
    array = topics.diagnostics_message(Time(), level, 'm', {})
    assert topics.parse_statuses(array) == [(level, 'm', {})]
    assert topics.parse_statuses(array)[0][0] is level


def test_statuses_of_another_name_are_skipped():
    array = topics.diagnostics_message(Time(), Level.ERROR, 'mine', {'k': 'v'})
    other = DiagnosticStatus(name='someone/else', level=bytes([0]), message='theirs')
    other.values = [KeyValue(key='k', value='w')]
    array.status = [other] + list(array.status) + [other]
    assert topics.parse_statuses(array) == [(2, 'mine', {'k': 'v'})]
    assert topics.parse_statuses(array, name='someone/else') == [(0, 'theirs', {'k': 'w'})] * 2
    array.status = [other]
    assert topics.parse_statuses(array) == []


# --- time ----------------------------------------------------------------------------

@pytest.mark.parametrize('t', [0.0, 1e-9, 0.5, 1.25, 12.345678901, 999.999999999, 86400.000000001,
                               0.9999999996, 1.9999999999, 7.0 - 1e-12])
def test_stamp_and_seconds_round_trip_to_a_nanosecond(t):
    message = topics.stamp(t)
    assert isinstance(message, Time)
    assert 0 <= message.nanosec < 1000000000
    assert message.sec == math.floor(t) or message.sec == math.floor(t) + 1
    assert abs(topics.seconds(message) - t) <= 1e-9


def test_a_stamp_comes_back_to_the_same_nanosecond():
    for sec, nanosec in ((0, 0), (0, 1), (5, 123456789), (100, 999999999), (86399, 500000000)):
        assert topics.stamp(topics.seconds(Time(sec=sec, nanosec=nanosec))) == \
            Time(sec=sec, nanosec=nanosec)


def test_the_clock_message_carries_the_stamp():
    assert topics.clock_message(3.25).clock == Time(sec=3, nanosec=250000000)
