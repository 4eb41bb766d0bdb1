"""
The recorder's QoS rule, free of ROS and of the bag library: which QoS to ask for.

What ``ros2 bag record`` decides, so that it can be tested in process:

- which QoS a recorder asks of a topic, given what its publishers offer
  (:func:`requested_qos`): reliable only if every publisher is reliable,
  transient local only if every publisher is (so that a latched
  ``/theta_d`` is received, and a best-effort sensor is not refused);
- when a subscription made before the publishers appeared must be made
  again (:func:`refuses`): when some publisher cannot serve it.

A QoS is a :class:`Qos` of the enumerations below, which carry rmw's
numbers (as rclpy's policies and rosbags' enumerations do), so that the
node (:mod:`musculo_ros.nodes.recorder`) and the bag
(:mod:`musculo_ros.bag.format`) convert to and from it by number.
"""

from dataclasses import dataclass
import enum
from typing import Sequence

# A duration never set (a deadline, lifespan or lease) as Jazzy's rmw reports
# it and rosbag2 writes it: the largest int64 of nanoseconds.
INFINITE_NS = 2**63 - 1


class History(enum.IntEnum):
    """rmw_qos_history_policy_e."""

    SYSTEM_DEFAULT = 0
    KEEP_LAST = 1
    KEEP_ALL = 2
    UNKNOWN = 3


class Reliability(enum.IntEnum):
    """rmw_qos_reliability_policy_e."""

    SYSTEM_DEFAULT = 0
    RELIABLE = 1
    BEST_EFFORT = 2
    UNKNOWN = 3
    BEST_AVAILABLE = 4


class Durability(enum.IntEnum):
    """rmw_qos_durability_policy_e."""

    SYSTEM_DEFAULT = 0
    TRANSIENT_LOCAL = 1
    VOLATILE = 2
    UNKNOWN = 3
    BEST_AVAILABLE = 4


class Liveliness(enum.IntEnum):
    """rmw_qos_liveliness_policy_e."""

    SYSTEM_DEFAULT = 0
    AUTOMATIC = 1
    MANUAL_BY_NODE = 2
    MANUAL_BY_TOPIC = 3
    UNKNOWN = 4
    BEST_AVAILABLE = 5


@dataclass(frozen=True)
class Qos:
    """A QoS profile, as a publisher offers it or a subscription asks for it; durations in ns."""

    history: History
    depth: int
    reliability: Reliability
    durability: Durability
    deadline: int = INFINITE_NS
    lifespan: int = INFINITE_NS
    liveliness: Liveliness = Liveliness.AUTOMATIC
    liveliness_lease_duration: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False


def requested_qos(offers: Sequence[Qos], depth: int) -> Qos:
    """
    Return the QoS to subscribe with to a topic whose publishers offer ``offers``.

    rosbag2's rule: the strongest reliability and durability that every
    offer can serve. ``offers`` empty (no publisher seen yet) asks for
    reliable and volatile, which any reliable publisher serves.
    """
    reliable = all(offer.reliability == Reliability.RELIABLE for offer in offers)
    latched = bool(offers) and all(
        offer.durability == Durability.TRANSIENT_LOCAL for offer in offers)
    return Qos(History.KEEP_LAST, depth,
               Reliability.RELIABLE if reliable else Reliability.BEST_EFFORT,
               Durability.TRANSIENT_LOCAL if latched else Durability.VOLATILE)


def refuses(offer: Qos, request: Qos) -> bool:
    """
    Return whether a publisher offering ``offer`` cannot serve ``request``.

    DDS matches a reliable reader only with reliable writers, and a
    transient-local reader only with transient-local writers.
    """
    return ((request.reliability == Reliability.RELIABLE
             and offer.reliability != Reliability.RELIABLE)
            or (request.durability == Durability.TRANSIENT_LOCAL
                and offer.durability != Durability.TRANSIENT_LOCAL))
