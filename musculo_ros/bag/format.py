"""
The bag format: the rosbag2 version, the storages, the message types and the QoS.

What the writer (:mod:`musculo_ros.bag.writer`) and the reader
(:mod:`musculo_ros.bag.reader`) agree on, with the ``rosbags`` library and
no rclpy: the one bag format version (:data:`BAG_VERSION`, Jazzy's), the
storage plugins, the message types of the wire contract's topics, the
Jazzy typestore, and the conversion of the recorder's QoS
(:class:`musculo_ros.core.recording.Qos`) to and from rosbags' types, whose
enumerations carry rmw's numbers, so that the recorded
``offered_qos_profiles`` are what ``ros2 bag play`` reads back.
"""

import enum
import functools
from typing import Final

from musculo_ros.core import wire
from musculo_ros.core.recording import Durability, History, INFINITE_NS, Liveliness, Qos
from musculo_ros.core.recording import Reliability
from rosbags import interfaces
from rosbags.rosbag2 import StoragePlugin
from rosbags.typesys import get_typestore, Stores
from rosbags.typesys.store import Typestore

# The rosbag2 bag format version of ROS 2 Jazzy, and the distribution that
# rosbag2 names in metadata.yaml (rosbags would write its own name there).
BAG_VERSION: Final = 9
ROS_DISTRO = 'jazzy'


class Storage(str, enum.Enum):
    """A rosbag2 storage plugin."""

    MCAP = 'mcap'  # Jazzy's default
    SQLITE3 = 'sqlite3'

    def __str__(self) -> str:
        return self.value


PLUGINS = {Storage.MCAP: StoragePlugin.MCAP, Storage.SQLITE3: StoragePlugin.SQLITE3}

# The wire contract's topics in a bag (root namespace) and their message types.
JOINT_STATES = '/' + wire.JOINT_STATES
TENSION_SETPOINTS = '/' + wire.TENSION_SETPOINTS
THETA_D = '/' + wire.THETA_D
DIAGNOSTICS = '/' + wire.DIAGNOSTICS
MESSAGE_TYPES = {
    JOINT_STATES: 'sensor_msgs/msg/JointState',
    TENSION_SETPOINTS: 'std_msgs/msg/Float64MultiArray',
    THETA_D: 'std_msgs/msg/Float64',
    DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
}


@functools.cache
def typestore() -> Typestore:
    """Return the ROS 2 Jazzy message definitions (made once: it takes a while)."""
    return get_typestore(Stores.ROS2_JAZZY)


# --- QoS -------------------------------------------------------------------------

INFINITE = interfaces.QosTime(*divmod(INFINITE_NS, 10**9))


def qos_time(nanoseconds: int) -> interfaces.QosTime:
    """Return a duration in ns as a rosbag2 QoS time, rmw's infinity where it is one."""
    return interfaces.QosTime(*divmod(min(nanoseconds, INFINITE_NS), 10**9))


def bag_qos(qos: Qos) -> interfaces.Qos:
    """Return the recorder's QoS as rosbags writes it into a bag."""
    return interfaces.Qos(
        interfaces.QosHistory(int(qos.history)), qos.depth,
        interfaces.QosReliability(int(qos.reliability)),
        interfaces.QosDurability(int(qos.durability)), qos_time(qos.deadline),
        qos_time(qos.lifespan), interfaces.QosLiveliness(int(qos.liveliness)),
        qos_time(qos.liveliness_lease_duration), qos.avoid_ros_namespace_conventions)


def _nanoseconds(time: interfaces.QosTime) -> int:
    return time.sec * 10**9 + time.nsec


def qos_of_bag(qos: interfaces.Qos) -> Qos:
    """Return a QoS that rosbags read from a bag as the recorder's."""
    return Qos(History(qos.history.value), qos.depth, Reliability(qos.reliability.value),
               Durability(qos.durability.value), _nanoseconds(qos.deadline),
               _nanoseconds(qos.lifespan), Liveliness(qos.liveliness.value),
               _nanoseconds(qos.liveliness_lease_duration),
               qos.avoid_ros_namespace_conventions)
