"""The encoder protocols: the registry, CiA 406 events, the DBC decoder (no ROS, no bus)."""

import pathlib

import cantools
from musculo_ros.can import cia406
from musculo_ros.can.cia406 import MalformedFrame, NmtState
from musculo_ros.can.protocols import (Cia406Protocol, DbcProtocol, make_protocol, Position,
                                       PROTOCOLS, Rebooted)
from musculo_ros.core.config import default_parameters, ENCODER_PARAMETERS
from musculo_ros.core.errors import InvalidParameter
import pytest

DBC_FILE = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'joint_encoder.dbc'


def values(**changes):
    result = default_parameters(ENCODER_PARAMETERS)
    result.update({name.replace('__', '.'): value for name, value in changes.items()})
    return result


def test_the_registry_builds_each_protocol_by_name():
    assert set(PROTOCOLS) == {'cia406', 'dbc'}
    assert isinstance(make_protocol(values()), Cia406Protocol)
    dbc = make_protocol(values(encoder__protocol='dbc', encoder__dbc_file=str(DBC_FILE)))
    assert isinstance(dbc, DbcProtocol) and dbc.can_ids() == (0x190,)
    with pytest.raises(InvalidParameter) as error:
        make_protocol(values(encoder__protocol='ssi'))
    assert error.value.parameter == 'encoder.protocol'


def test_cia406_listens_to_its_node_only():
    protocol = Cia406Protocol(node_id=3)
    assert set(protocol.can_ids()) == {0x183, 0x703, 0x583, 0x83}


def test_cia406_decodes_tpdo1_signed_and_unsigned():
    data = cia406.encode_position(-5, signed=True)
    assert Cia406Protocol(signed=True).handle(0x181, data, 0.0) == Position(-5)
    assert Cia406Protocol(signed=False).handle(0x181, data, 0.0) == Position(2 ** 32 - 5)
    with pytest.raises(MalformedFrame):
        Cia406Protocol().handle(0x181, bytes(3), 0.0)


def test_a_boot_up_frame_is_a_reboot_that_wants_a_start():
    protocol = Cia406Protocol()
    protocol._started = True  # as after a start sequence
    assert not protocol.wants_start()
    assert protocol.handle(0x701, bytes([0x05]), 0.0) is None
    assert protocol.handle(0x701, bytes([0x00]), 0.0) == Rebooted(NmtState.BOOT_UP)
    assert protocol.wants_start()


def test_a_fall_back_to_pre_operational_is_a_reboot():
    protocol = Cia406Protocol()
    protocol._started = True
    protocol._started_at = -10.0  # long ago
    protocol.handle(0x701, bytes([0x05]), 0.0)
    assert protocol.handle(0x701, bytes([0x7F]), 0.0) == Rebooted(NmtState.PRE_OPERATIONAL)
    assert protocol.state is NmtState.PRE_OPERATIONAL


def test_an_encoder_never_started_wants_a_start_once_heard():
    protocol = Cia406Protocol()
    protocol.defer_start()
    assert protocol.handle(0x701, bytes([0x7F]), 0.0) is None
    assert protocol.wants_start()


def test_a_malformed_heartbeat_is_malformed():
    with pytest.raises(MalformedFrame):
        Cia406Protocol().handle(0x701, bytes([0x05, 0x05]), 0.0)


def test_the_dbc_signal_of_the_sample_file():
    protocol = DbcProtocol(str(DBC_FILE), 'JointEncoder', 'position_counts')
    message = cantools.database.load_file(str(DBC_FILE)).get_message_by_name('JointEncoder')
    data = message.encode({'position_counts': -123456, 'sequence': 9, 'status': 1,
                           'temperature': -4})
    assert protocol.handle(0x190, data, 0.0) == Position(-123456)
    assert protocol.handle(0x191, data, 0.0) is None
    with pytest.raises(MalformedFrame) as error:
        protocol.handle(0x190, data[:6], 0.0)
    assert error.value.field == 'dlc'


def test_a_file_that_is_no_dbc_names_the_parameter(tmp_path):
    path = tmp_path / 'bad.dbc'
    path.write_text('this is not a DBC file\n')
    with pytest.raises(InvalidParameter) as error:
        DbcProtocol(str(path), 'JointEncoder', 'position_counts')
    assert error.value.parameter == 'encoder.dbc_file'
    with pytest.raises(InvalidParameter) as error:
        DbcProtocol(str(tmp_path / 'missing.dbc'), 'JointEncoder', 'position_counts')
    assert 'cannot read' in str(error.value)
