"""The CiA 301/406 frames: COB-IDs, TPDO1 position, heartbeat, NMT."""

from musculo_ros.can import cia406
from musculo_ros.can.cia406 import MalformedFrame, NmtCommand, NmtState
import pytest


def test_cob_ids_of_node_5():
    assert cia406.tpdo1_cob_id(5) == 0x185
    assert cia406.heartbeat_cob_id(5) == 0x705
    assert cia406.sdo_tx_cob_id(5) == 0x585
    assert cia406.emcy_cob_id(5) == 0x85


@pytest.mark.parametrize('signed, counts, data', [
    (False, 0x12345678, bytes([0x78, 0x56, 0x34, 0x12])),
    (False, 0xFFFFFFFF, bytes([0xFF] * 4)),
    (True, -1, bytes([0xFF] * 4)),
    (True, -2 ** 31, bytes([0, 0, 0, 0x80])),
])
def test_position_is_little_endian_in_bytes_0_to_3(signed, counts, data):
    assert cia406.decode_position(data, signed) == counts
    assert cia406.decode_position(data + bytes([1, 2, 3, 4]), signed) == counts
    assert cia406.encode_position(counts, signed) == data


@pytest.mark.parametrize('length', [0, 2, 3, 9])
def test_a_tpdo_of_the_wrong_length_is_malformed(length):
    with pytest.raises(MalformedFrame) as error:
        cia406.decode_position(bytes(length), False)
    assert error.value.field == 'dlc'


def test_heartbeat_states_and_the_toggle_bit():
    assert cia406.decode_heartbeat(bytes([0x00])) is NmtState.BOOT_UP
    assert cia406.decode_heartbeat(bytes([0x05])) is NmtState.OPERATIONAL
    assert cia406.decode_heartbeat(bytes([0x85])) is NmtState.OPERATIONAL  # node guarding
    assert cia406.decode_heartbeat(bytes([0x7F])) is NmtState.PRE_OPERATIONAL
    assert str(NmtState.PRE_OPERATIONAL) == 'pre-operational'
    with pytest.raises(MalformedFrame):
        cia406.decode_heartbeat(bytes([0x05, 0x00]))
    with pytest.raises(MalformedFrame) as error:
        cia406.decode_heartbeat(bytes([0x33]))
    assert error.value.field == 'state'


def test_nmt_start_frame():
    assert cia406.nmt_command(NmtCommand.START, 7) == (0x000, bytes([0x01, 0x07]))
