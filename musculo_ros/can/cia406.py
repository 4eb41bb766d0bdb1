"""
CANopen encoders (CiA 301 communication, CiA 406 device profile): the frames.

Only what the rig needs is here, as plain codecs with no bus and no
ROS: the COB-IDs of one node, the position in TPDO1, the NMT states of
a heartbeat or boot-up frame, and the NMT command frame. SDO transfers
(the cyclic timer 0x6200, the device type 0x1000) and the NMT state
machine of the simulated encoder are the ``canopen`` library's
(:mod:`musculo_ros.can.protocols`, :mod:`musculo_ros.can.sim_encoder`).
"""

from collections.abc import Sequence
import enum
import struct

# COB-ID bases of the predefined connection set (CiA 301).
NMT_COB_ID = 0x000
EMCY_BASE = 0x080
TPDO1_BASE = 0x180
SDO_TX_BASE = 0x580  # server to client: the encoder's answers
SDO_RX_BASE = 0x600
HEARTBEAT_BASE = 0x700

# Object dictionary entries used (index, subindex).
DEVICE_TYPE = (0x1000, 0)
PRODUCER_HEARTBEAT_TIME = (0x1017, 0)
CYCLIC_TIMER = (0x6200, 0)
POSITION_VALUE = (0x6004, 0)
# The device type's low 16 bits name the profile: 406 for encoders.
ENCODER_PROFILE = 406

_POSITION = {False: struct.Struct('<I'), True: struct.Struct('<i')}


class MalformedFrame(ValueError):
    """A frame that cannot be what its COB-ID says; names the field at fault."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        super().__init__(f'{field}: {reason}')


class NmtState(enum.IntEnum):
    """NMT states as a heartbeat reports them (the toggle bit masked off)."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F

    def __str__(self) -> str:
        return self.name.lower().replace('_', '-')


class NmtCommand(enum.IntEnum):
    """NMT command specifiers."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


def tpdo1_cob_id(node_id: int) -> int:
    return TPDO1_BASE + node_id


def heartbeat_cob_id(node_id: int) -> int:
    return HEARTBEAT_BASE + node_id


def sdo_tx_cob_id(node_id: int) -> int:
    return SDO_TX_BASE + node_id


def emcy_cob_id(node_id: int) -> int:
    return EMCY_BASE + node_id


def decode_position(data: bytes | bytearray | Sequence[int], signed: bool) -> int:
    """
    Return the position (counts) in the first four bytes of a TPDO1, little-endian.

    CiA 406 maps the position value (0x6004, U32; I32 with some vendors)
    first; 4 to 8 bytes are accepted (some encoders map a speed or status
    after it), anything shorter is malformed.
    """
    if not 4 <= len(data) <= 8:
        raise MalformedFrame('dlc', f'a TPDO1 with the position has 4 to 8 bytes, got '
                                    f'{len(data)}')
    return _POSITION[signed].unpack_from(bytes(data))[0]


def encode_position(counts: int, signed: bool, length: int = 4) -> bytes:
    """Return the TPDO1 payload for ``counts`` (the simulated encoder's side)."""
    limit = 2 ** 31 if signed else 2 ** 32
    low = -limit if signed else 0
    if not low <= counts < limit:
        raise ValueError(f'position {counts} does not fit a {"I" if signed else "U"}32')
    return _POSITION[signed].pack(counts) + bytes(length - 4)


def decode_heartbeat(data: bytes | bytearray | Sequence[int]) -> NmtState:
    """Return the :class:`NmtState` of a heartbeat or boot-up frame."""
    if len(data) != 1:
        raise MalformedFrame('dlc', f'a heartbeat has 1 byte, got {len(data)}')
    value = data[0] & 0x7F
    try:
        return NmtState(value)
    except ValueError:
        raise MalformedFrame('state', f'0x{value:02X} is no NMT state') from None


def nmt_command(command: NmtCommand, node_id: int) -> tuple[int, bytes]:
    """Return the (COB-ID, payload) of an NMT command to ``node_id`` (0: all nodes)."""
    return NMT_COB_ID, bytes([int(command), node_id])
