"""The encoder protocols: the registry, CiA 406 events, the DBC decoder (no ROS, no bus)."""

import pathlib
import threading
import uuid

import can
import cantools
from conftest import DEADLINE
from musculo_ros.can import cia406
from musculo_ros.can.cia406 import MalformedFrame, NmtState
from musculo_ros.can.protocols import (Cia406Protocol, DbcProtocol, EncoderProtocol,
                                       make_protocol, Position, PROTOCOLS, Rebooted, StartFailed)
from musculo_ros.core.config import default_parameters
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import ENCODER_PARAMETERS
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


def test_a_protocol_missing_a_method_cannot_be_made():
    class NoDecoding(EncoderProtocol):  # everything but handle
        @classmethod
        def from_parameters(cls, values):
            return cls()

        def can_ids(self):
            return (0x190,)

        def describe(self):
            return 'no decoding'
    with pytest.raises(TypeError, match='handle'):
        NoDecoding()


def test_a_protocol_without_a_start_sequence_keeps_the_defaults():
    # The DBC protocol asks nothing of the encoder and knows no NMT state.
    protocol = DbcProtocol(str(DBC_FILE), 'JointEncoder', 'position_counts')
    assert protocol.check() is None and protocol.start() == []
    assert not protocol.wants_start()
    assert protocol.emergencies == 0 and protocol.state is None
    assert protocol.field_range == 0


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


class Clock:
    """A monotonic clock the test moves by hand."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_an_encoder_left_pre_operational_is_started_again_at_most_once_a_second():
    # Every NMT start is lost: the encoder beats pre-operational every 50 ms,
    # for 10 s of the test's clock. The driver's loop, with that clock.
    clock = Clock()
    protocol = Cia406Protocol(nmt_start=True, clock=clock)
    bus = can.Bus(interface='virtual', channel=f'nmt-{uuid.uuid4().hex[:8]}')
    protocol.attach(bus)
    starts = []
    try:
        protocol.defer_start()  # silent at configure
        for beat in range(200):
            clock.now = 100.0 + 0.05 * beat
            protocol.handle(0x701, bytes([0x7F]), clock.now)
            if protocol.wants_start():
                report = protocol.start()
                assert report == [(True, 'NMT start sent to node 1')]
                starts.append(clock.now)
    finally:
        protocol.detach()
        bus.shutdown()
    gaps = [later - earlier for earlier, later in zip(starts, starts[1:])]
    assert starts[0] == 100.0  # heard: started at once
    assert len(starts) >= 5  # and started again while it stays pre-operational ...
    assert min(gaps) >= 1.0 - 1e-9  # ... at most once a second


def test_an_encoder_that_goes_operational_is_not_started_again():
    clock = Clock()
    protocol = Cia406Protocol(nmt_start=True, clock=clock)
    bus = can.Bus(interface='virtual', channel=f'nmt-{uuid.uuid4().hex[:8]}')
    protocol.attach(bus)
    try:
        protocol.start()
        for beat in range(100):
            clock.now = 100.0 + 0.05 * beat
            protocol.handle(0x701, bytes([0x05]), clock.now)  # operational
            assert not protocol.wants_start()
    finally:
        protocol.detach()
        bus.shutdown()


def test_a_stop_ends_a_wait_for_an_sdo_answer_that_does_not_come():
    # A node stopping at start-up must not wait out the SDO time-outs (a minute here).
    protocol = Cia406Protocol(sdo_timeout=60.0)
    stopping = threading.Event()
    protocol.abandon = stopping.is_set
    bus = can.Bus(interface='virtual', channel=f'sdo-{uuid.uuid4().hex[:8]}')
    protocol.attach(bus)
    failures = []

    def check():
        try:
            protocol.check()
        except StartFailed as error:
            failures.append(error)
    waiting = threading.Thread(target=check)
    waiting.start()
    try:
        stopping.set()
        waiting.join(DEADLINE)
        assert not waiting.is_alive()
    finally:
        protocol.detach()
        bus.shutdown()
    assert len(failures) == 1 and 'no SDO answer from node 1' in str(failures[0])
