"""
The bag reader: the run recorded in a rosbag2 bag, as arrays (rosbags, no rclpy).

:func:`read_run` opens any rosbag2 bag (a directory with ``metadata.yaml``,
or a bare ``.mcap`` / ``.db3`` file; sqlite3 or mcap storage), as written
by ``ros2 bag record`` or by the package's recorder (CDR of the wire,
Jazzy types), and returns a :class:`musculo_ros.core.recorded_run.Recording`
of plain numpy arrays: the joint states of one joint (stamps, angle,
velocity, effort), the tension setpoints, the targets and the
``/diagnostics`` statuses. Each message's receive time in the bag is kept
too, since setpoints carry no stamp: they are placed on the joint states'
clock through the receive times.

Every message is taken through the wire contract's parser
(:mod:`musculo_ros.core.wire`), the one the nodes use: a setpoint, target
or status array that a node would drop is left out, as it never acted.

Every failure to read (a missing path, something that is not a bag, a
truncated or corrupt file, a bag without joint states of the joint) is an
:class:`musculo_ros.core.errors.InvalidParameter` naming the bag, one line.
"""

import math
import os
import pathlib
from typing import Any, Iterable

from musculo_ros.bag.format import DIAGNOSTICS, JOINT_STATES, MESSAGE_TYPES, Storage
from musculo_ros.bag.format import TENSION_SETPOINTS, typestore
from musculo_ros.core import wire
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import JOINT_NAME
from musculo_ros.core.recorded_run import Recording
import numpy as np


def read_run(path: str | os.PathLike[str], joint_name: str = JOINT_NAME.default) -> Recording:
    """
    Read the run recorded in the bag at ``path`` for joint ``joint_name``.

    Returns a :class:`Recording`. Joint states without our joint are
    skipped; those with a non-finite angle or velocity are kept, for the
    analysis to drop and count (:func:`musculo_ros.core.run_analysis.usable_samples`);
    an effort that is absent or not finite is NaN. The statuses of every
    name are kept, in the order received, each stamped with its receive time.
    """
    bag = pathlib.Path(path)
    if not bag.exists():
        raise InvalidParameter(str(path), 'no such file or directory')
    contents = _Contents(joint_name)
    recovered = ''
    try:
        storage = _read_bag(bag, contents)
    except InvalidParameter:
        raise
    except Exception as error:  # noqa: B902 - a corrupt bag fails anywhere inside rosbags
        reason = ' '.join(str(error).split()) or type(error).__name__
        # A recorder that was killed (or lost its power) leaves an mcap file
        # without its summary, and no metadata.yaml: read what it holds.
        contents = _Contents(joint_name)
        cut = _read_cut_short_mcap(bag, contents)
        if not cut:
            raise InvalidParameter(str(path),
                                   f'cannot be read as a rosbag2 bag: {reason}') from None
        if not contents.messages:
            # Killed before its first chunk reached the disk: rosbags' own
            # reason ("Expected metadata file ...") would misname it.
            raise InvalidParameter(str(path), f'the recording was cut short ({cut}) and holds '
                                              'no complete chunk: no message can be read')
        recovered = f'{cut}: {contents.messages} messages read up to the cut'
        storage = Storage.MCAP.value
    if not contents.joints:
        raise InvalidParameter(
            str(path), f'{JOINT_STATES} has no valid sample of joint {joint_name!r} '
                       f'(joints seen: {", ".join(sorted(contents.names_seen)) or "none"})')
    joints = np.array(contents.joints, dtype=float)
    # Stamps, not arrival order, are the run's time (as in the monitor).
    joints = joints[np.argsort(joints[:, 1], kind='stable')]
    setpoints = np.array(contents.setpoints, dtype=float).reshape(-1, 4)
    targets = np.array(contents.targets, dtype=float).reshape(-1, 3)
    # The last column of each: where the message came in the bag, to order ties.
    return Recording(
        t=joints[:, 1], theta=joints[:, 2], omega=joints[:, 3], effort=joints[:, 4],
        received=joints[:, 0], setpoint_received=setpoints[:, 0],
        setpoints=setpoints[:, 1:3], theta_d_received=targets[:, 0],
        theta_d_values=targets[:, 1], joint_name=joint_name, source=str(path),
        storage=storage, recovered=recovered, statuses=tuple(contents.statuses),
        joint_order=joints[:, 5], setpoint_order=setpoints[:, 3], theta_d_order=targets[:, 2])


class _Contents:
    """What :func:`read_run` keeps of the messages of a bag, as they are read."""

    def __init__(self, joint_name: str) -> None:
        self.joint_name = joint_name
        # Each with its place in the bag's order last (messages received at one instant).
        self.joints: list[tuple[float, float, float, float, float, int]] = []
        self.setpoints: list[tuple[float, float, float, int]] = []
        self.targets: list[tuple[float, float, int]] = []
        self.statuses: list[wire.Status] = []
        self.names_seen: set[str] = set()
        self.messages = 0

    def add(self, topic: str, received_ns: int, message: Any) -> None:
        """Keep one deserialised message of ``topic`` received at ``received_ns``."""
        self.messages += 1
        received = received_ns * 1e-9
        try:
            if topic == JOINT_STATES:
                self.names_seen.update(message.name)
                sample = wire.parse_joint_state(message, self.joint_name, require_finite=False)
                effort = math.nan if sample.effort is None else sample.effort
                self.joints.append((received, sample.t, sample.theta, sample.omega, effort,
                                    self.messages))
            elif topic == TENSION_SETPOINTS:
                first, second = wire.parse_setpoint(message)
                self.setpoints.append((received, first, second, self.messages))
            elif topic == DIAGNOSTICS:
                self.statuses.extend(wire.parse_statuses(message, received, name=None))
            else:
                self.targets.append((received, wire.parse_theta_d(message), self.messages))
        except ValueError:
            # What a node would drop: no sample of our joint, a setpoint the rig
            # would refuse, a target not finite, a status of no level.
            pass


def _check_types(path: pathlib.Path, topics_and_types: Iterable[tuple[str, str]]) -> None:
    topics_and_types = list(topics_and_types)
    topics = {topic for topic, _ in topics_and_types}
    if JOINT_STATES not in topics:
        raise InvalidParameter(str(path), f'has no {JOINT_STATES} topic (topics: '
                                          f'{", ".join(sorted(topics)) or "none"})')
    for topic, message_type in topics_and_types:
        _check_type(path, topic, message_type)


def _check_type(path: pathlib.Path, topic: str, message_type: str) -> None:
    if topic in MESSAGE_TYPES and message_type != MESSAGE_TYPES[topic]:
        raise InvalidParameter(str(path), f'{topic} is {message_type}, expected '
                                          f'{MESSAGE_TYPES[topic]}')


def _read_bag(bag: pathlib.Path, contents: _Contents) -> str:
    """Read a complete bag into ``contents``; return its storage plugin's name."""
    from rosbags.highlevel import AnyReader
    with AnyReader([bag], default_typestore=typestore()) as reader:
        storage = _storage_of(reader)
        _check_types(bag, [(_topic(c), c.msgtype) for c in reader.connections])
        wanted = [c for c in reader.connections if _topic(c) in MESSAGE_TYPES]
        for connection, received, raw in reader.messages(connections=wanted):
            contents.add(_topic(connection), received,
                         reader.deserialize(raw, connection.msgtype))
    return storage


def _read_cut_short_mcap(bag: pathlib.Path, contents: _Contents) -> str:
    """
    Read the messages of an mcap file that ends early into ``contents``.

    Returns why the bag needed it (empty if it is no such bag). The file is
    read record by record from its start, up to the first record that is
    incomplete: what a recorder wrote before it died, whole chunks of it
    (rosbag2 writes 1 MiB chunks, the package's recorder one a second).
    """
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    files = [bag] if bag.is_file() else sorted(bag.glob('*.mcap'))
    if len(files) != 1 or not _is_mcap(files[0]) or (
            bag.is_dir() and (bag / 'metadata.yaml').is_file()
            and not _mcap_is_cut_short(files[0])):
        return ''
    types = typestore()
    schemas, channels = {}, {}
    reason = 'no metadata.yaml' if bag.is_dir() and not (bag / 'metadata.yaml').exists() else ''
    try:
        with open(files[0], 'rb') as stream:
            for record in StreamReader(stream).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = ('/' + record.topic.lstrip('/'),
                                           schemas.get(record.schema_id, ''))
                    _check_type(bag, *channels[record.id])
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic, message_type = channels[record.channel_id]
                    if topic in MESSAGE_TYPES:
                        contents.add(topic, record.log_time,
                                     types.deserialize_cdr(record.data, message_type))
    except InvalidParameter:
        raise
    except Exception:  # noqa: B902 - the cut: the first incomplete record
        reason = ', '.join(filter(None, (reason, 'the mcap file ends early')))
    return reason


_MCAP_MAGIC = b'\x89MCAP0\r\n'


def _is_mcap(path: pathlib.Path) -> bool:
    with open(path, 'rb') as stream:
        return stream.read(len(_MCAP_MAGIC)) == _MCAP_MAGIC


def _mcap_is_cut_short(path: pathlib.Path) -> bool:
    with open(path, 'rb') as stream:
        stream.seek(0, 2)
        size = stream.tell()
        stream.seek(max(0, size - 8))
        return stream.read(8) != _MCAP_MAGIC


def _topic(connection: Any) -> str:
    """Return the topic of a connection, fully qualified (a recorder may leave the slash out)."""
    return '/' + connection.topic.lstrip('/')


def _storage_of(reader: Any) -> str:
    """Return the storage plugin of an open bag: ``mcap``, ``sqlite3`` or ``unknown``."""
    storage = reader.readers[0].storage
    # A bag directory holds its storage files; a bare .mcap or .db3 file is one.
    inner = getattr(storage, 'storages', None) or [storage]
    return _storage_name(type(inner[0]).__name__)


def _storage_name(class_name: str) -> str:
    lowered = class_name.lower()
    return next((s.value for s in Storage if s.value in lowered), 'unknown')
