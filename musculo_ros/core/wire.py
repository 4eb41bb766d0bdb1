"""
The wire contract's names and parsers, free of ROS: what every message means.

The topic and status names, and one parser per message of the contract.
Each parser takes any object with the message's fields (duck-typed): an
rclpy message off the live graph (:mod:`musculo_ros.nodes.topics`, which
holds the rclpy types, the QoS and the builders) or a rosbags message out
of a bag (:mod:`musculo_ros.bag.reader`). So a node and the bag reader
hold a message to the same rules. A parser returns plain values or raises
``ValueError`` whose text starts with the offending field (``data[1]:``),
so that a node can drop the message with one throttled warning
(:func:`dropped_text`, every node's) and go on.
"""

from dataclasses import dataclass
import math
from typing import Any

from musculo_ros.core.onset import JointSample
from musculo_ros.core.vocabulary import Level

# --- names -----------------------------------------------------------------------

# Topics, relative: in the root namespace each is '/' + its name.
JOINT_STATES = 'joint_states'
TENSION_SETPOINTS = 'tension_setpoints'
THETA_D = 'theta_d'
DIAGNOSTICS = 'diagnostics'
CLOCK = 'clock'

# The statuses in /diagnostics: the monitor's, the encoder driver's, the commander's,
# the recorder's.
STATUS_NAME = 'musculo_ros/stability'
ENCODER_STATUS_NAME = 'musculo_ros/encoder'
COMMANDER_STATUS_NAME = 'musculo_ros/commander'
RECORDER_STATUS_NAME = 'musculo_ros/recorder'
HARDWARE_ID = 'musculo_ros_rig'

# What a node's warning calls one message of each topic it subscribes to.
_A_MESSAGE_OF = {JOINT_STATES: 'a joint state',
                 TENSION_SETPOINTS: f'a setpoint on /{TENSION_SETPOINTS}',
                 THETA_D: f'a message on /{THETA_D}'}


def dropped_text(topic: str, error: object) -> str:
    """
    Return a node's warning that it dropped a message of ``topic`` (relative).

    ``error``: the parser's ``ValueError``, whose text names the field.
    The same line in every node that drops one, so that one search of
    the logs finds every node's.
    """
    return f'dropped {_A_MESSAGE_OF[topic]}: {error}'


# --- time ------------------------------------------------------------------------

def stamp_fields(seconds_: float) -> tuple[int, int]:
    """Return ``(sec, nanosec)`` of a builtin_interfaces/Time for ``seconds_`` (>= 0)."""
    whole = math.floor(seconds_)
    return int(whole), min(int(round((seconds_ - whole) * 1e9)), 999999999)


def seconds(time_message: Any) -> float:
    """Return a builtin_interfaces/Time (fields ``sec``, ``nanosec``) as float seconds."""
    return time_message.sec + 1e-9 * time_message.nanosec


# --- /joint_states ---------------------------------------------------------------

def parse_joint_state(message: Any, joint_name: str,
                      require_finite: bool = True) -> JointSample:
    """
    Return the :class:`JointSample` of ``joint_name`` in a JointState.

    Position and velocity are required and must be finite; effort is
    optional (None where the sender gives none, as an encoder does, or
    gives one that is not finite). ``require_finite`` False keeps a
    position or velocity that is not finite, for a reader that drops and
    counts such samples itself (:func:`musculo_ros.core.fit.usable_samples`).
    """
    names = list(message.name)
    if joint_name not in names:
        raise ValueError(f'name: no joint {joint_name!r} in {names}')
    index = names.index(joint_name)
    values = {}
    for field in ('position', 'velocity'):
        array = getattr(message, field)
        if len(array) <= index:
            raise ValueError(f'{field}: {len(array)} values, none for joint {joint_name!r}')
        values[field] = float(array[index])
        if require_finite and not math.isfinite(values[field]):
            raise ValueError(f'{field}[{index}]: must be finite, got {values[field]}')
    effort: float | None = (float(message.effort[index]) if len(message.effort) > index
                            else None)
    if effort is not None and not math.isfinite(effort):
        effort = None  # an effort the sender could not measure tells nothing
    return JointSample(seconds(message.header.stamp), values['position'], values['velocity'],
                       effort)


# --- /tension_setpoints ----------------------------------------------------------

# The label of a setpoint's one layout dimension (size 2: F1, F2), as its builders write it.
SETPOINT_LABEL = 'muscles'


def parse_setpoint(message: Any, max_tension: float = math.inf) -> list[float]:
    """Return the tensions [F1, F2] (N) of a setpoint, or raise ValueError naming the field."""
    data = [float(value) for value in message.data]
    if len(data) != 2:
        raise ValueError(f'data: expected 2 tensions [F1, F2] in N, got {len(data)} values')
    for index, value in enumerate(data):
        if not math.isfinite(value):
            raise ValueError(f'data[{index}]: tension must be finite, got {value}')
        if value < 0.0:
            raise ValueError(f'data[{index}]: a muscle cannot push, got {value} N')
        if value > max_tension:
            raise ValueError(f'data[{index}]: {value:g} N exceeds control.max_tension '
                             f'({max_tension:g} N)')
    return data


# --- /theta_d --------------------------------------------------------------------

def parse_theta_d(message: Any) -> float:
    """Return the target angle (rad) of a ``/theta_d`` message."""
    if not math.isfinite(message.data):
        raise ValueError(f'data: theta_d must be finite, got {message.data}')
    return float(message.data)


# --- /diagnostics ----------------------------------------------------------------

@dataclass(frozen=True)
class Status:
    """
    One status of a ``/diagnostics`` array, as the receiver got it.

    ``stamp`` is when it was received (s, on the receiver's clock: the
    caller's to give, a bag's receive time for instance), ``values`` its
    key/values in the order sent.
    """

    stamp: float
    name: str
    level: Level
    message: str
    values: dict[str, str]


def _level(value: Any) -> Level:
    # rclpy gives the byte field as bytes, rosbags as an int.
    number = int.from_bytes(value, 'little') if isinstance(value, bytes) else int(value)
    try:
        return Level(number)
    except ValueError:
        raise ValueError(f'level: {number} is not a diagnostic level (OK 0, WARN 1, ERROR 2, '
                         'STALE 3)') from None


def parse_statuses(array: Any, received: float,
                   name: str | None = STATUS_NAME) -> list[Status]:
    """
    Return the :class:`Status` of each status called ``name`` in a DiagnosticArray.

    ``name`` None takes every status. Each is stamped ``received`` (s).
    """
    found = []
    for status in array.status:
        if name is not None and status.name != name:
            continue
        found.append(Status(received, status.name, _level(status.level), status.message,
                            {kv.key: kv.value for kv in status.values}))
    return found
