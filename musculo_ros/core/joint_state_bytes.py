"""
A joint's position read off serialized JointStates, each held to the wire contract.

``rig_view`` takes ``/joint_states`` at up to 1 kHz but draws only the
newest at 30 Hz. Taken as rclpy messages, every one would cost a Python
JointState with its header, names and arrays before the view looked at it:
over a third of a bare subscriber's CPU (``bench/bench_rig_view.py``
measures both). So the view takes them serialized (rclpy's raw
subscription) and reads each with :class:`JointStateBytes`:

* A message that does not fit the layout below is deserialized and parsed
  by :func:`musculo_ros.core.wire.parse_joint_state`, which accepts it or
  raises the ``ValueError`` naming the field that every node warns with.
* From an accepted message the reader learns its layout: serialized again
  with the stamp and every value set to one filler and then to another,
  the bytes that differ are those of the stamp and the values (with any
  padding the serializer left unset); the joint's own position and velocity
  are found by setting each alone to the other filler. The rest, the
  structure (encoding, frame, joint names, array lengths), is kept as the
  message had it. A scrambled copy of the message, every free byte changed
  and check values written at the joint's places, must deserialize to the
  same structure and those values, or nothing is learnt (a sender that
  encodes otherwise than the serializer given is then always parsed).
* A later message of the same length whose structure bytes are the learned
  message's has the same frame, joint names and array lengths: the wire
  contract accepts it exactly when the joint's position and velocity are
  finite (a non-finite effort only reads as none), and those two are read
  straight from their bytes. One that is not finite, or whose structure
  bytes differ, goes to the parser, which names the field.

So every message is held to the contract and a malformed one is reported
whatever came before it, while a well-formed stream costs a few byte
comparisons a message. Padding counts as structure unless the serializer
showed it free: a sender whose padding changes from message to message is
parsed more often (rclpy's publishers over Fast DDS leave it as it was).
Learning costs a few serializations (under a millisecond); it is tried
after the 1st, 2nd, 4th, 8th... message parsed and accepted, so a sender
whose layout keeps changing costs a bounded amount more than parsing. No
ROS: the serializer and deserializer are given (rclpy's
``serialize_message`` and ``deserialize_message`` in the node).
"""

from dataclasses import dataclass
import math
import struct
from typing import Any, Callable, List, Optional, Sequence, Tuple

from musculo_ros.core.wire import parse_joint_state

_DOUBLE = 8  # bytes
_ORDERS = (struct.Struct('<d'), struct.Struct('>d'))
# The stamp and every value are set to one filler and then to the other, to see which
# bytes they occupy: fillers whose bytes differ in every place, the same in either
# byte order, that are a valid stamp (int32 sec, uint32 nanosec under 1e9) and
# finite doubles.
_STAMP_FILLERS = (0x11111111, 0x22222222)
_VALUE_BYTES = (b'\x11' * _DOUBLE, b'\x22' * _DOUBLE)
_VALUE_FILLERS = tuple(struct.unpack('<d', filler)[0] for filler in _VALUE_BYTES)
# The values written into the scrambled copy, and the change made to its free bytes.
_CHECK_POSITION, _CHECK_VELOCITY, _SCRAMBLE = 1.25, -0.5, 0x5A


@dataclass(frozen=True)
class _Layout:
    """Where a learned JointState keeps the joint's values, and what its structure bytes are."""

    size: int
    structure: Tuple[Tuple[int, bytes], ...]  # (offset, bytes) of each run of structure bytes
    position_at: int
    velocity_at: int
    double: struct.Struct                     # a double in the message's byte order


class JointStateBytes:
    """
    Read the position of ``joint_name`` from serialized JointStates (see the module).

    ``deserialize`` turns bytes into a JointState (any object with its
    fields whose values may be set), ``serialize`` such a message into
    bytes; ``deserialize`` may raise on bytes that are none. :attr:`read_from_bytes`
    and :attr:`parsed` count the messages taken each way, for the tests
    and the benchmark.
    """

    def __init__(self, joint_name: str, deserialize: Callable[[bytes], Any],
                 serialize: Callable[[Any], bytes]):
        self._joint_name = joint_name
        self._deserialize = deserialize
        self._serialize = serialize
        self._layout: Optional[_Layout] = None
        self._accepted = 0       # messages parsed and accepted
        self._learn_at = 1       # ... when the next learning is tried
        self.read_from_bytes = 0
        self.parsed = 0

    def position(self, data: bytes) -> float:
        """
        Return the joint's position, in rad, from one serialized JointState.

        Raises the ``ValueError`` of :func:`musculo_ros.core.wire.parse_joint_state`
        for a message the wire contract does not accept.
        """
        layout = self._layout
        if layout is not None and len(data) == layout.size:
            for offset, part in layout.structure:
                if not data.startswith(part, offset):
                    break
            else:
                (position,) = layout.double.unpack_from(data, layout.position_at)
                (velocity,) = layout.double.unpack_from(data, layout.velocity_at)
                if math.isfinite(position) and math.isfinite(velocity):
                    self.read_from_bytes += 1
                    return position
        return self._parse(data)

    def _parse(self, data: bytes) -> float:
        self.parsed += 1
        message = self._deserialize(data)
        theta = parse_joint_state(message, self._joint_name).theta
        self._accepted += 1
        if self._accepted >= self._learn_at:
            self._learn_at *= 2
            # Learnt anew: a sender whose layout changed (another frame, more joints)
            # is read from its bytes again.
            self._layout = learn_layout(data, self._joint_name, self._deserialize,
                                        self._serialize)
        return theta


def _structure_of(message: Any) -> tuple:
    return (message.header.frame_id, list(message.name), len(message.position),
            len(message.velocity), len(message.effort))


def _filled(message: Any, filler: int, joint: Optional[Tuple[str, int]] = None) -> Any:
    """
    Return ``message`` with its stamp and every value set to filler ``filler``.

    ``joint`` (field, index): that one value set to the other filler instead.
    """
    message.header.stamp.sec = message.header.stamp.nanosec = _STAMP_FILLERS[filler]
    for field in ('position', 'velocity', 'effort'):
        values = [_VALUE_FILLERS[filler]] * len(getattr(message, field))
        if joint is not None and joint[0] == field:
            values[joint[1]] = _VALUE_FILLERS[1 - filler]
        setattr(message, field, values)
    return message


def _runs(offsets: Sequence[int], size: int) -> List[Tuple[int, int]]:
    """Return (start, end) of each run of offsets in [0, size) that are not in ``offsets``."""
    runs, start, skip = [], None, set(offsets)
    for offset in range(size + 1):
        if offset < size and offset not in skip:
            start = offset if start is None else start
        elif start is not None:
            runs.append((start, offset))
            start = None
    return runs


def learn_layout(data: bytes, joint_name: str, deserialize: Callable[[bytes], Any],
                 serialize: Callable[[Any], bytes]) -> Optional[_Layout]:
    """
    Return the layout of ``data``, a JointState the wire contract accepted, or None.

    None when the serializer does not lay the message out at ``data``'s
    length, when the joint's position or velocity is not found, or when the
    scrambled copy does not read back (see the module).
    """
    message = deserialize(data)
    index = list(message.name).index(joint_name)
    size = len(data)

    def serialized(message: Any) -> Optional[bytes]:
        # Serialized alone, a message may end in padding up to the next double that
        # the middleware does not send: those bytes are no part of ``data``.
        found = serialize(message)
        return found[:size] if size <= len(found) < size + _DOUBLE else None

    low, high = (serialized(_filled(deserialize(data), filler)) for filler in (0, 1))
    if low is None or high is None:
        return None
    # The bytes of the stamp and the values; padding the serializer left unset may
    # differ too, and it is as free.
    varied = [offset for offset in range(size) if low[offset] != high[offset]]
    places = {}
    for field in ('position', 'velocity'):
        marked = serialized(_filled(deserialize(data), 0, (field, index)))
        found = [] if marked is None else [
            offset for offset in varied
            if marked.startswith(_VALUE_BYTES[1], offset)
            and low.startswith(_VALUE_BYTES[0], offset)]
        if len(found) != 1:
            return None
        places[field] = found[0]
    joint_bytes = {places[field] + k for field in places for k in range(_DOUBLE)}
    scrambled = bytearray(data)
    for offset in varied:
        if offset not in joint_bytes:
            scrambled[offset] ^= _SCRAMBLE
    # The byte order is the one in which the values written in read back.
    double = next((order for order in _ORDERS
                   if _reads_back(scrambled, order, places, message, index, deserialize)), None)
    if double is None:
        return None
    structure = tuple((start, data[start:end]) for start, end in _runs(varied, size))
    return _Layout(size, structure, places['position'], places['velocity'], double)


def _reads_back(scrambled: bytearray, double: struct.Struct, places: dict, message: Any,
                index: int, deserialize: Callable[[bytes], Any]) -> bool:
    """Return whether the scrambled copy, the check values written in, reads back right."""
    copy = bytearray(scrambled)
    double.pack_into(copy, places['position'], _CHECK_POSITION)
    double.pack_into(copy, places['velocity'], _CHECK_VELOCITY)
    try:
        check = deserialize(bytes(copy))
    except Exception:  # noqa: B902 - bytes that are no JointState: the layout is wrong
        return False
    return (_structure_of(check) == _structure_of(message)
            and check.position[index] == _CHECK_POSITION
            and check.velocity[index] == _CHECK_VELOCITY)
