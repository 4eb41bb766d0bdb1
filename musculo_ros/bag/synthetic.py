"""
Synthetic bags: a run made from arrays, written by the one writer (for tests and tools).

:func:`write_joint_bag` writes the wire contract's topics of a run given as
arrays with :class:`musculo_ros.bag.writer.BagWriter`, the recorder's
writer: so a synthetic bag is a bag as the recorder writes it, in either
storage, and :func:`musculo_ros.bag.reader.read_run` reads it back.
"""

import os
import pathlib
from typing import Any, Iterable, Sequence

from musculo_ros.bag.format import DIAGNOSTICS, JOINT_STATES, MESSAGE_TYPES, Storage
from musculo_ros.bag.format import TENSION_SETPOINTS, THETA_D, typestore
from musculo_ros.bag.writer import BagWriter
from musculo_ros.core import wire
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import JOINT_NAME
import numpy as np
import numpy.typing as npt


def write_joint_bag(path: str | os.PathLike[str], t: npt.ArrayLike, theta: npt.ArrayLike,
                    omega: npt.ArrayLike, effort: npt.ArrayLike | None = None,
                    setpoints: Iterable[tuple[float, Sequence[float]]] = (),
                    theta_d: Iterable[tuple[float, float]] = (),
                    storage: Storage | str = Storage.MCAP, joint_name: str = JOINT_NAME.default,
                    received_offset: float = 0.0,
                    statuses: Iterable[wire.Status] = ()) -> pathlib.Path:
    """
    Write a rosbag2 bag (Jazzy, CDR) of a run from arrays; return its path.

    ``t`` (s, the stamps), ``theta`` (rad), ``omega`` (rad/s) and
    ``effort`` (N m, or None for joint states without effort, as an
    encoder sends) are sample arrays of ``/joint_states``; ``setpoints``
    are ``(time, (F1, F2))`` pairs of ``/tension_setpoints``, ``theta_d``
    ``(time, rad)`` pairs of ``/theta_d``, and ``statuses`` each a
    ``/diagnostics`` array of one status, at its ``stamp`` (s). Each message
    is received at its time plus ``received_offset`` (s): a recorder on
    another clock. ``storage`` is ``mcap`` or ``sqlite3``.
    """
    try:
        storage = Storage(storage)
    except ValueError:
        raise InvalidParameter('storage', f'must be one of '
                                          f'{", ".join(s.value for s in Storage)}, '
                                          f'got {storage!r}') from None
    types = typestore().types

    def nanoseconds(seconds: float) -> int:
        return int(round((seconds + received_offset) * 1e9))

    messages: list[tuple[int, str, Any]] = []
    stamps = np.asarray(t, dtype=float)
    theta, omega = np.asarray(theta, dtype=float), np.asarray(omega, dtype=float)
    efforts = None if effort is None else np.asarray(effort, dtype=float)
    for k, stamp_s in enumerate(stamps):
        message = types['sensor_msgs/msg/JointState'](
            header=_header(stamp_s), name=[joint_name], position=theta[k:k + 1],
            velocity=omega[k:k + 1],
            effort=np.array([], dtype=float) if efforts is None else efforts[k:k + 1])
        messages.append((nanoseconds(stamp_s), JOINT_STATES, message))
    for at_time, tensions in setpoints:
        message = types['std_msgs/msg/Float64MultiArray'](
            layout=types['std_msgs/msg/MultiArrayLayout'](
                dim=[types['std_msgs/msg/MultiArrayDimension'](label=wire.SETPOINT_LABEL,
                                                               size=2, stride=2)],
                data_offset=0),
            data=np.asarray(tensions, dtype=float))
        messages.append((nanoseconds(at_time), TENSION_SETPOINTS, message))
    for at_time, value in theta_d:
        messages.append((nanoseconds(at_time), THETA_D,
                         types['std_msgs/msg/Float64'](data=float(value))))
    for status in statuses:
        messages.append((nanoseconds(status.stamp), DIAGNOSTICS, _diagnostics(status)))
    # Stable: messages received at one time keep the order given.
    messages.sort(key=lambda item: item[0])
    bag = BagWriter(path, storage, parameter='path')
    for topic, message_type in MESSAGE_TYPES.items():
        bag.add_topic(topic, message_type)
    serialize = typestore().serialize_cdr
    for nanosecond, topic, message in messages:
        bag.write(topic, nanosecond, serialize(message, MESSAGE_TYPES[topic]))
    bag.close()
    return pathlib.Path(path)


def _header(seconds: float) -> Any:
    types = typestore().types
    sec, nanosec = wire.stamp_fields(seconds)
    return types['std_msgs/msg/Header'](
        stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec), frame_id='')


def _diagnostics(status: wire.Status) -> Any:
    """Return a DiagnosticArray of one status, stamped with its receive time."""
    types = typestore().types
    message = types['diagnostic_msgs/msg/DiagnosticStatus'](
        level=int(status.level), name=status.name, message=status.message,
        hardware_id=wire.HARDWARE_ID,
        values=[types['diagnostic_msgs/msg/KeyValue'](key=key, value=value)
                for key, value in status.values.items()])
    return types['diagnostic_msgs/msg/DiagnosticArray'](header=_header(status.stamp),
                                                        status=[message])
