"""
The topics the nodes share: QoS, message builders and checks.

One place for what crosses the wire, so that the commander that writes a
setpoint and the nodes that read it agree on its form.
"""

import math

from builtin_interfaces.msg import Time
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

# /theta_d is latched: a node that joins late still learns the target.
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)

# Joint states are kept this deep, sender and receiver: the monitor times a
# step from the first sample that shows it, and a node busy analysing a new
# command must find every sample that arrived meanwhile (1 s at 1 kHz).
JOINT_STATE_DEPTH = 1000

# At most one warning about dropped messages per this many seconds.
WARN_THROTTLE = 1.0


def setpoint_message(tensions):
    """Return the ``/tension_setpoints`` message for tensions (F1, F2) in N."""
    message = Float64MultiArray()
    message.layout.dim = [MultiArrayDimension(label='muscles', size=2, stride=2)]
    message.data = [float(tensions[0]), float(tensions[1])]
    return message


def check_setpoint(message):
    """Return the tensions of a setpoint message, or raise ValueError naming the field."""
    data = list(message.data)
    if len(data) != 2:
        raise ValueError(f'data: expected 2 tensions [F1, F2] in N, got {len(data)} values')
    for index, value in enumerate(data):
        if not math.isfinite(value):
            raise ValueError(f'data[{index}]: tension must be finite, got {value}')
        if value < 0.0:
            raise ValueError(f'data[{index}]: a muscle cannot push, got {value} N')
    return data


def stamp(seconds):
    """Return a builtin_interfaces/Time for ``seconds`` (>= 0)."""
    whole = math.floor(seconds)
    return Time(sec=int(whole), nanosec=min(int(round((seconds - whole) * 1e9)), 999999999))


def seconds(time_message):
    """Return a builtin_interfaces/Time as float seconds."""
    return time_message.sec + 1e-9 * time_message.nanosec
