"""Joint states read off their bytes: the wire contract's answer for every message, and cheaply."""

import math
import struct

from musculo_ros.core.joint_state_bytes import JointStateBytes, learn_layout
from musculo_ros.core.wire import parse_joint_state
from musculo_ros.nodes import topics
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState


def _deserialize(data):
    return deserialize_message(data, JointState)


def _reader():
    return JointStateBytes('joint1', _deserialize, serialize_message)


class SteadySender:
    """
    Serialized joint states of one layout, as a publisher over Fast DDS sends them.

    Serialized alone, every message may end in bytes and padding that the
    serializer left unset (a middleware's sender keeps them as they were): so
    one message is serialized, and the stamp and values of each next one are
    written where the first one's distinct values are found in its bytes.
    """

    def __init__(self, names=('joint1',), frame=''):
        self.names = list(names)
        marks = [1000.0 + k for k in range(3 * len(names))]
        message = JointState(name=self.names, position=marks[0::3], velocity=marks[1::3],
                             effort=marks[2::3])
        message.header.frame_id = frame
        message.header.stamp.sec, message.header.stamp.nanosec = 0x5EC, 0x0A05EC
        self._bytes = bytearray(serialize_message(message))
        self._places = [self._bytes.find(struct.pack('<d', mark)) for mark in marks]
        self._stamp = self._bytes.find(struct.pack('<iI', 0x5EC, 0x0A05EC))
        assert -1 not in self._places and self._stamp > 0

    def message(self, t, positions, velocities, efforts=None):
        efforts = efforts or [0.0] * len(self.names)
        values = [v for triple in zip(positions, velocities, efforts) for v in triple]
        for place, value in zip(self._places, values):
            struct.pack_into('<d', self._bytes, place, value)
        struct.pack_into('<iI', self._bytes, self._stamp, *topics.stamp_fields(t))
        return bytes(self._bytes)


def test_a_steady_stream_is_read_from_its_bytes_with_the_positions_the_parser_gives():
    reader, sender = _reader(), SteadySender()
    for k in range(200):
        data = sender.message(1e-3 * k, [0.5 * math.sin(0.1 * k)], [math.cos(0.1 * k)])
        expected = parse_joint_state(_deserialize(data), 'joint1').theta
        assert reader.position(data) == pytest.approx(expected, rel=0.0, abs=1e-15)
    assert reader.parsed == 1 and reader.read_from_bytes == 199


@pytest.mark.parametrize('names, index', [(('joint1',), 0), (('base', 'joint1', 'tip'), 1)])
def test_the_joint_is_found_among_others_and_in_a_frame(names, index):
    reader, sender = _reader(), SteadySender(names, frame='rig_base')
    for k in range(20):
        positions = [0.1 * k + j for j in range(len(names))]
        velocities = [-0.2 * k - j for j in range(len(names))]
        assert reader.position(sender.message(0.01 * k, positions, velocities)) \
            == pytest.approx(positions[index], rel=0.0, abs=1e-15)
    assert reader.read_from_bytes == 19


@pytest.mark.parametrize('position, velocity, error', [
    (math.nan, 0.0, 'position[0]: must be finite, got nan'),
    (math.inf, 0.0, 'position[0]: must be finite, got inf'),
    (0.1, -math.inf, 'velocity[0]: must be finite, got -inf'),
    (0.1, math.nan, 'velocity[0]: must be finite, got nan'),
])
def test_a_value_that_is_not_finite_is_refused_with_the_parsers_words_after_good_ones(
        position, velocity, error):
    reader, sender = _reader(), SteadySender()
    for k in range(5):
        reader.position(sender.message(0.01 * k, [0.1], [0.0]))
    assert reader.read_from_bytes == 4
    with pytest.raises(ValueError) as refused:
        reader.position(sender.message(1.0, [position], [velocity]))
    assert str(refused.value) == error
    # And the stream goes on from its bytes.
    assert reader.position(sender.message(1.1, [0.3], [0.0])) == pytest.approx(0.3, abs=1e-15)
    assert reader.read_from_bytes == 5


@pytest.mark.parametrize('message, error', [
    (JointState(name=['other'], position=[0.1], velocity=[0.0]),
     "name: no joint 'joint1' in ['other']"),
    (JointState(name=['joint1'], position=[], velocity=[0.0]),
     "position: 0 values, none for joint 'joint1'"),
    (JointState(name=['joint1'], position=[0.1], velocity=[]),
     "velocity: 0 values, none for joint 'joint1'"),
    (JointState(name=['other', 'joint1'], position=[0.1], velocity=[0.0, 0.0]),
     "position: 1 values, none for joint 'joint1'"),
])
def test_a_message_of_another_layout_is_parsed_and_refused_as_the_wire_contract_does(
        message, error):
    reader, sender = _reader(), SteadySender()
    for k in range(5):
        reader.position(sender.message(0.01 * k, [0.1], [0.0]))
    with pytest.raises(ValueError) as refused:
        reader.position(serialize_message(message))
    assert str(refused.value) == error


def test_an_effort_that_is_not_finite_is_accepted_as_the_parser_accepts_it():
    reader, sender = _reader(), SteadySender()
    for k, effort in enumerate((0.5, math.nan, math.inf, 1.0)):
        assert reader.position(sender.message(0.01 * k, [0.2], [0.0], [effort])) \
            == pytest.approx(0.2, abs=1e-15)
    assert reader.read_from_bytes == 3


def test_a_sender_that_changes_its_layout_is_learnt_again():
    reader = _reader()
    one, three = SteadySender(), SteadySender(('a', 'joint1', 'b'))
    for k in range(10):
        reader.position(one.message(0.01 * k, [0.1], [0.0]))
    for k in range(10):
        assert reader.position(three.message(0.01 * k, [9.0, 0.4, 9.0], [0.0] * 3)) \
            == pytest.approx(0.4, abs=1e-15)
    assert reader.parsed == 2 and reader.read_from_bytes == 18


def test_messages_serialized_one_by_one_are_each_read_right():
    # Each serialized alone, padding may differ from one to the next: read from the
    # bytes or parsed, every position is the parser's and every bad message refused.
    reader = _reader()
    for k in range(50):
        message = topics.joint_state_message(0.01 * k, 'joint1', 0.02 * k, 0.0)
        assert reader.position(serialize_message(message)) == pytest.approx(0.02 * k, abs=1e-15)
        with pytest.raises(ValueError, match='position'):
            reader.position(serialize_message(
                topics.joint_state_message(0.01 * k, 'joint1', math.nan, 0.0)))
    assert reader.parsed + reader.read_from_bytes == 100


def test_nothing_is_learnt_from_bytes_the_serializer_does_not_lay_out_so():
    data = SteadySender().message(0.0, [0.1], [0.0])
    # A serializer that writes another layout (here: eight more bytes in front).
    assert learn_layout(data, 'joint1', _deserialize,
                        lambda message: bytes(8) + serialize_message(message)) is None
    # And one that does: the layout is learnt.
    assert learn_layout(data, 'joint1', _deserialize, serialize_message) is not None
