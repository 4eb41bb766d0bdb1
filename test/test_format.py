"""The bag format: version, storages, message types, and the QoS as rosbags writes it."""

from musculo_ros.bag import format as bag_format
from musculo_ros.bag.format import bag_qos, INFINITE, qos_of_bag, qos_time, Storage
from musculo_ros.core import recording, wire
from musculo_ros.core.recording import Durability, History, Liveliness, Qos, Reliability
import pytest
from rosbags import interfaces

ENUMS = [(History, interfaces.QosHistory), (Reliability, interfaces.QosReliability),
         (Durability, interfaces.QosDurability), (Liveliness, interfaces.QosLiveliness)]


def test_durations_convert_with_jazzys_infinity():
    assert qos_time(1_500_000_000) == (1, 500_000_000)
    assert qos_time(0) == (0, 0)
    # What Jazzy's rmw reports for a duration never set, and rosbag2 writes.
    assert qos_time(2**63 - 1) == INFINITE == (9223372036, 854775807)
    assert qos_time(2**64) == INFINITE  # longer than rmw can say is infinite


@pytest.mark.parametrize('ours,theirs', ENUMS)
def test_the_qos_enumerations_carry_the_numbers_rosbags_writes(ours, theirs):
    assert {m.name: m.value for m in ours} == {m.name: m.value for m in theirs}


@pytest.mark.parametrize('reliability', list(Reliability))
@pytest.mark.parametrize('durability', list(Durability))
def test_a_qos_goes_into_the_bag_and_comes_back_as_it_was(reliability, durability):
    qos = Qos(History.KEEP_ALL, 7, reliability, durability, 1_500_000_000, 3,
              Liveliness.MANUAL_BY_TOPIC, recording.INFINITE_NS, True)
    written = bag_qos(qos)
    assert written == interfaces.Qos(
        interfaces.QosHistory.KEEP_ALL, 7, interfaces.QosReliability[reliability.name],
        interfaces.QosDurability[durability.name], interfaces.QosTime(1, 500_000_000),
        interfaces.QosTime(0, 3), interfaces.QosLiveliness.MANUAL_BY_TOPIC, INFINITE, True)
    assert qos_of_bag(written) == qos


def test_the_storages_are_rosbag2s_plugins_by_name():
    assert [str(s) for s in Storage] == ['mcap', 'sqlite3']
    assert {s: p.name.lower() for s, p in bag_format.PLUGINS.items()} == {
        Storage.MCAP: 'mcap', Storage.SQLITE3: 'sqlite3'}


def test_the_wire_topics_have_jazzy_message_types():
    assert sorted(bag_format.MESSAGE_TYPES) == sorted(
        f'/{topic}' for topic in (wire.JOINT_STATES, wire.TENSION_SETPOINTS, wire.THETA_D,
                                  wire.DIAGNOSTICS))
    for message_type in bag_format.MESSAGE_TYPES.values():
        assert message_type in bag_format.typestore().fielddefs
    assert bag_format.BAG_VERSION == 9 and bag_format.ROS_DISTRO == 'jazzy'
