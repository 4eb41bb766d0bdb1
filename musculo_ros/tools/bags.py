"""
Reading and writing rosbag2 bags of a run, with the ``rosbags`` library (no rclpy).

:func:`read_run` opens any rosbag2 bag (a directory with ``metadata.yaml``,
or a bare ``.mcap`` / ``.db3`` file; sqlite3 or mcap storage), as written
by ``ros2 bag record`` or by the package's recorder (CDR of the wire,
Jazzy types), and returns a :class:`musculo_ros.core.run_analysis.Recording`
of plain numpy arrays: the joint states of one joint (stamps, angle,
velocity, effort), the tension setpoints and the targets. Each message's
receive time in the bag is kept too, since setpoints carry no stamp:
they are placed on the joint states' clock through the receive times.

:func:`write_joint_bag` writes such a bag from arrays (either storage),
for tests and for tools that make synthetic runs.

Every failure to read (a missing path, something that is not a bag, a
truncated or corrupt file, a bag without joint states of the joint) is an
:class:`musculo_ros.core.errors.InvalidParameter` naming the bag, one line.
"""

import math
import pathlib

from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.run_analysis import Recording
import numpy as np

JOINT_STATES = '/joint_states'
TENSION_SETPOINTS = '/tension_setpoints'
THETA_D = '/theta_d'
DIAGNOSTICS = '/diagnostics'
# The message types of the wire contract (musculo_ros/nodes/topics.py).
MESSAGE_TYPES = {
    JOINT_STATES: 'sensor_msgs/msg/JointState',
    TENSION_SETPOINTS: 'std_msgs/msg/Float64MultiArray',
    THETA_D: 'std_msgs/msg/Float64',
}
STORAGES = ('mcap', 'sqlite3')


def _typestore():
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY)


def _stamp_seconds(stamp):
    return stamp.sec + 1e-9 * stamp.nanosec


def read_run(path, joint_name='joint1'):
    """
    Read the run recorded in the bag at ``path`` for joint ``joint_name``.

    Returns a :class:`Recording`. Joint states without our joint are
    skipped; those with a non-finite angle or velocity are kept, for the
    analysis to drop and count (:func:`musculo_ros.core.run_analysis.usable_samples`);
    an effort that is absent or not finite is NaN.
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
        storage = 'mcap'
    joints, setpoints, targets, names_seen = (contents.joints, contents.setpoints,
                                              contents.targets, contents.names_seen)
    if not joints:
        raise InvalidParameter(
            str(path), f'{JOINT_STATES} has no valid sample of joint {joint_name!r} '
                       f'(joints seen: {", ".join(sorted(names_seen)) or "none"})')
    joints = np.array(joints, dtype=float)
    # Stamps, not arrival order, are the run's time (as in the monitor).
    joints = joints[np.argsort(joints[:, 1], kind='stable')]
    setpoints = np.array(setpoints, dtype=float).reshape(-1, 3)
    targets = np.array(targets, dtype=float).reshape(-1, 2)
    return Recording(
        t=joints[:, 1], theta=joints[:, 2], omega=joints[:, 3], effort=joints[:, 4],
        received=joints[:, 0], setpoint_received=setpoints[:, 0],
        setpoints=setpoints[:, 1:], theta_d_received=targets[:, 0],
        theta_d_values=targets[:, 1], joint_name=joint_name, source=str(path),
        storage=storage, recovered=recovered)


class _Contents:
    """What :func:`read_run` keeps of the messages of a bag, as they are read."""

    def __init__(self, joint_name):
        self.joint_name = joint_name
        self.joints, self.setpoints, self.targets = [], [], []
        self.names_seen = set()
        self.messages = 0

    def add(self, topic, received_ns, message):
        """Keep one deserialised message of ``topic`` received at ``received_ns``."""
        self.messages += 1
        received = received_ns * 1e-9
        if topic == JOINT_STATES:
            self.names_seen.update(message.name)
            sample = _joint_sample(message, self.joint_name)
            if sample is not None:
                self.joints.append((received,) + sample)
        elif topic == TENSION_SETPOINTS:
            data = np.asarray(message.data, dtype=float)
            # Setpoints the rig would drop (wrong length, NaN, negative) never acted.
            if data.size == 2 and np.all(np.isfinite(data)) and np.all(data >= 0.0):
                self.setpoints.append((received, data[0], data[1]))
        elif math.isfinite(message.data):
            self.targets.append((received, float(message.data)))


def _check_types(path, topics_and_types):
    topics = {topic for topic, _ in topics_and_types}
    if JOINT_STATES not in topics:
        raise InvalidParameter(str(path), f'has no {JOINT_STATES} topic (topics: '
                                          f'{", ".join(sorted(topics)) or "none"})')
    for topic, message_type in topics_and_types:
        _check_type(path, topic, message_type)


def _check_type(path, topic, message_type):
    if topic in MESSAGE_TYPES and message_type != MESSAGE_TYPES[topic]:
        raise InvalidParameter(str(path), f'{topic} is {message_type}, expected '
                                          f'{MESSAGE_TYPES[topic]}')


def _read_bag(bag, contents):
    """Read a complete bag into ``contents``; return its storage plugin's name."""
    from rosbags.highlevel import AnyReader
    with AnyReader([bag], default_typestore=_typestore()) as reader:
        storage = _storage_of(reader)
        _check_types(bag, [(_topic(c), c.msgtype) for c in reader.connections])
        wanted = [c for c in reader.connections if _topic(c) in MESSAGE_TYPES]
        for connection, received, raw in reader.messages(connections=wanted):
            contents.add(_topic(connection), received,
                         reader.deserialize(raw, connection.msgtype))
    return storage


def _read_cut_short_mcap(bag, contents):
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
    typestore = _typestore()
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
                                     typestore.deserialize_cdr(record.data, message_type))
    except InvalidParameter:
        raise
    except Exception:  # noqa: B902 - the cut: the first incomplete record
        reason = ', '.join(filter(None, (reason, 'the mcap file ends early')))
    return reason


_MCAP_MAGIC = b'\x89MCAP0\r\n'


def _is_mcap(path):
    with open(path, 'rb') as stream:
        return stream.read(len(_MCAP_MAGIC)) == _MCAP_MAGIC


def _mcap_is_cut_short(path):
    with open(path, 'rb') as stream:
        stream.seek(0, 2)
        size = stream.tell()
        stream.seek(max(0, size - 8))
        return stream.read(8) != _MCAP_MAGIC


def _topic(connection):
    """Return the topic of a connection, fully qualified (a recorder may leave the slash out)."""
    return '/' + connection.topic.lstrip('/')


def _storage_of(reader):
    """Return the storage plugin of an open bag: ``mcap``, ``sqlite3`` or ``unknown``."""
    storage = reader.readers[0].storage
    # A bag directory holds its storage files; a bare .mcap or .db3 file is one.
    inner = getattr(storage, 'storages', None) or [storage]
    return _storage_name(type(inner[0]).__name__)


def _storage_name(class_name):
    lowered = class_name.lower()
    return next((s for s in STORAGES if s in lowered), 'unknown')


def _joint_sample(message, joint_name):
    """Return ``(stamp, theta, omega, effort)`` of our joint, or None if it has none."""
    names = list(message.name)
    if joint_name not in names:
        return None
    index = names.index(joint_name)
    if len(message.position) <= index or len(message.velocity) <= index:
        return None
    theta, omega = float(message.position[index]), float(message.velocity[index])
    effort = float(message.effort[index]) if len(message.effort) > index else math.nan
    return _stamp_seconds(message.header.stamp), theta, omega, effort


def write_joint_bag(path, t, theta, omega, effort=None, setpoints=(), theta_d=(),
                    storage='mcap', joint_name='joint1', received_offset=0.0):
    """
    Write a rosbag2 bag (Jazzy, CDR) of a run from arrays; return its path.

    ``t`` (s, the stamps), ``theta`` (rad), ``omega`` (rad/s) and
    ``effort`` (N m, or None for joint states without effort, as an
    encoder sends) are sample arrays of ``/joint_states``; ``setpoints``
    are ``(time, (F1, F2))`` pairs of ``/tension_setpoints`` and
    ``theta_d`` ``(time, rad)`` pairs of ``/theta_d``. Each message is
    received at its time plus ``received_offset`` (s): a recorder on
    another clock. ``storage`` is ``mcap`` or ``sqlite3``.
    """
    from musculo_ros.core.recording import BagWriter

    if storage not in STORAGES:
        raise InvalidParameter('storage', f'must be one of {", ".join(STORAGES)}, got {storage!r}')
    typestore = _typestore()
    types = typestore.types
    joint_state = types['sensor_msgs/msg/JointState']
    header = types['std_msgs/msg/Header']
    time = types['builtin_interfaces/msg/Time']
    multi_array = types['std_msgs/msg/Float64MultiArray']
    layout = types['std_msgs/msg/MultiArrayLayout']
    dimension = types['std_msgs/msg/MultiArrayDimension']
    float64 = types['std_msgs/msg/Float64']

    def stamp(seconds):
        whole = math.floor(seconds)
        return time(sec=int(whole), nanosec=min(int(round((seconds - whole) * 1e9)), 999999999))

    def nanoseconds(seconds):
        return int(round((seconds + received_offset) * 1e9))

    messages = []
    for k, stamp_s in enumerate(np.asarray(t, dtype=float)):
        efforts = np.array([] if effort is None else [effort[k]], dtype=float)
        message = joint_state(header=header(stamp=stamp(stamp_s), frame_id=''),
                              name=[joint_name], position=np.array([theta[k]], dtype=float),
                              velocity=np.array([omega[k]], dtype=float), effort=efforts)
        messages.append((nanoseconds(stamp_s), JOINT_STATES, message))
    for at_time, tensions in setpoints:
        message = multi_array(
            layout=layout(dim=[dimension(label='muscles', size=2, stride=2)], data_offset=0),
            data=np.asarray(tensions, dtype=float))
        messages.append((nanoseconds(at_time), TENSION_SETPOINTS, message))
    for at_time, value in theta_d:
        messages.append((nanoseconds(at_time), THETA_D, float64(data=float(value))))
    messages.sort(key=lambda item: item[0])
    bag = BagWriter(path, storage, parameter='path')
    for topic, message_type in MESSAGE_TYPES.items():
        bag.add_topic(topic, message_type)
    for nanosecond, topic, message in messages:
        bag.write(topic, nanosecond, typestore.serialize_cdr(message, MESSAGE_TYPES[topic]))
    bag.close()
    return pathlib.Path(path)
