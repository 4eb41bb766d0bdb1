"""
The wire contract: every topic's name and QoS, and every message built and parsed.

One place for what crosses the wire, so that the nodes that write a
message and the nodes (and tools) that read it agree on its form. No node
builds or parses one of these messages by hand. The names and the parsers
are :mod:`musculo_ros.core.wire`'s (ROS-free and duck-typed, so that the bag
reader holds a recorded message to the same rules), re-exported here beside
the rclpy types, the QoS and the builders. A parser returns plain values or
raises ``ValueError`` whose text names the offending field, so that the node
can drop the message with one throttled warning and go on.
"""

import math

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from musculo_ros.core import wire
from musculo_ros.core.onset import RECENT_SAMPLES
from musculo_ros.core.wire import CLOCK, COMMANDER_STATUS_NAME, DIAGNOSTICS  # noqa: F401
from musculo_ros.core.wire import dropped_text  # noqa: F401
from musculo_ros.core.wire import ENCODER_STATUS_NAME, HARDWARE_ID  # noqa: F401
from musculo_ros.core.wire import JOINT_STATES, RECORDER_STATUS_NAME, STATUS_NAME  # noqa: F401
from musculo_ros.core.wire import parse_joint_state, parse_setpoint, parse_theta_d  # noqa: F401
from musculo_ros.core.wire import seconds, stamp_fields, TENSION_SETPOINTS, THETA_D  # noqa: F401
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

# --- topics and their QoS ----------------------------------------------------

# Joint states are kept this deep, sender and receiver: the monitor times a
# step from the first sample that shows it, and a node busy analysing a new
# command (or descheduled on a loaded machine) must find every sample that
# arrived meanwhile: 2 s at the 500 samples a wall second the demo sends.
JOINT_STATE_DEPTH = 1000
JOINT_STATES_QOS = QoSProfile(depth=JOINT_STATE_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
# The stability monitor's subscription keeps deeper still: a monitor busy for longer
# (descheduled on a machine loaded 5 to 7 times over) loses the samples of the step,
# and times its run from after the loss. It keeps as many as its onset detector
# replays (onset.RECENT_SAMPLES: 10 s of the demo, 5 s of a 1 kHz rig); full, they
# take some 2 MB more than JOINT_STATE_DEPTH's.
MONITOR_JOINT_STATE_DEPTH = RECENT_SAMPLES
SETPOINTS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# /theta_d is latched: a node that joins late still learns the target.
THETA_D_QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         reliability=ReliabilityPolicy.RELIABLE)
DIAGNOSTICS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# rclpy's time source takes /clock best effort, one deep: a reliable writer
# serves it and any reliable reader too.
CLOCK_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

# What flows on each topic, and with which QoS: every publisher and subscription
# of the package is made from this table.
_CONTRACT = {
    JOINT_STATES: (JointState, JOINT_STATES_QOS),
    TENSION_SETPOINTS: (Float64MultiArray, SETPOINTS_QOS),
    THETA_D: (Float64, THETA_D_QOS),
    DIAGNOSTICS: (DiagnosticArray, DIAGNOSTICS_QOS),
    CLOCK: (Clock, CLOCK_QOS),
}


def publisher(node, topic, lifecycle=False):
    """
    Create ``node``'s publisher of ``topic`` with the topic's type and QoS.

    ``lifecycle``: a managed node's publisher, which sends only while the
    node is active.
    """
    message_type, qos = _CONTRACT[topic]
    if lifecycle:
        return node.create_lifecycle_publisher(message_type, topic, qos)
    return node.create_publisher(message_type, topic, qos)


def contract(topic):
    """
    Return ``(message type, QoS)`` of ``topic``, or None if the package does not publish it.

    ``topic`` relative (``joint_states``) or absolute in the root namespace
    (``/joint_states``), as a recorder's topic list gives it.
    """
    return _CONTRACT.get(topic[1:] if topic.startswith('/') else topic)


def subscription(node, topic, callback, depth=None):
    """
    Create ``node``'s subscription to ``topic`` with the topic's type and QoS.

    ``depth``: keep this many samples instead of the topic's depth (its
    QoS otherwise the same, so that every publisher still matches).
    """
    message_type, qos = _CONTRACT[topic]
    if depth is not None:
        qos = QoSProfile(depth=depth, history=qos.history, reliability=qos.reliability,
                         durability=qos.durability)
    return node.create_subscription(message_type, topic, callback, qos)


# At most one warning about dropped messages per this many seconds.
WARN_THROTTLE = 1.0


# --- time ----------------------------------------------------------------------

def stamp(seconds_):
    """Return a builtin_interfaces/Time for ``seconds_`` (>= 0)."""
    sec, nanosec = stamp_fields(seconds_)
    return Time(sec=sec, nanosec=nanosec)


def clock_message(seconds_):
    """Return the ``/clock`` message for simulated time ``seconds_``."""
    return Clock(clock=stamp(seconds_))


# --- /joint_states -------------------------------------------------------------

def joint_state_message(t, joint_name, theta, omega, effort=None):
    """
    Return a JointState: stamp t (s), position rad, velocity rad/s, effort N m.

    ``effort`` None leaves the effort empty: an encoder cannot know it.
    """
    message = JointState()
    message.header.stamp = stamp(t)
    message.name = [joint_name]
    message.position = [float(theta)]
    message.velocity = [float(omega)]
    message.effort = [] if effort is None else [float(effort)]
    return message


class JointStateRefill:
    """
    One joint's JointState, refilled in place for each sample and published at once.

    :meth:`fill` returns the message :func:`joint_state_message` would
    build, in a fraction of the time (a new message runs every field's
    checks, a refill sets the stamp and the values): for a publisher of
    a thousand samples a second. Publishing copies the message, so the next fill
    may reuse it; do not keep what :meth:`fill` returned.
    """

    def __init__(self, joint_name, with_effort=True):
        self._message = joint_state_message(0.0, joint_name, 0.0, 0.0,
                                            0.0 if with_effort else None)
        self._stamp = self._message.header.stamp
        self._position, self._velocity = self._message.position, self._message.velocity
        self._effort = self._message.effort if with_effort else None

    def fill(self, t, theta, omega, effort=None):
        """Return the message with stamp t (s), position rad, velocity rad/s, effort N m."""
        self._stamp.sec, self._stamp.nanosec = stamp_fields(t)
        self._position[0] = theta
        self._velocity[0] = omega
        if self._effort is not None:
            self._effort[0] = effort
        return self._message


# --- /tension_setpoints --------------------------------------------------------

def setpoint_message(tensions):
    """Return the ``/tension_setpoints`` message for tensions (F1, F2) in N."""
    message = Float64MultiArray()
    message.layout.dim = [MultiArrayDimension(label=wire.SETPOINT_LABEL, size=2, stride=2)]
    message.data = [float(tensions[0]), float(tensions[1])]
    return message


# --- /theta_d ------------------------------------------------------------------

def theta_d_message(theta_d):
    """Return the ``/theta_d`` message for a target angle in rad."""
    return Float64(data=float(theta_d))


# --- /diagnostics --------------------------------------------------------------

def diagnostics_message(header_stamp, level, text, values, name=STATUS_NAME):
    """Return a DiagnosticArray holding one status (the monitor's unless ``name`` says)."""
    status = DiagnosticStatus(name=name, hardware_id=HARDWARE_ID, level=bytes([level]),
                              message=text)
    status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
    array = DiagnosticArray()
    array.header.stamp = header_stamp
    array.status = [status]
    return array


def parse_statuses(array, name=STATUS_NAME):
    """
    Return ``(level, message, {key: value})`` of each status called ``name``.

    :func:`musculo_ros.core.wire.parse_statuses` for a node or harness on
    the live graph, which has no receive time to give them.
    """
    return [(status.level, status.message, status.values)
            for status in wire.parse_statuses(array, math.nan, name)]
