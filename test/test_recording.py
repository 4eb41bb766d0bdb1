"""The recorder's QoS rule, without ROS or a bag: what to ask of a topic's publishers."""

from musculo_ros.core.recording import Durability, History, INFINITE_NS, Liveliness, Qos
from musculo_ros.core.recording import refuses, Reliability, requested_qos
import pytest


def _offer(reliability, durability):
    return Qos(History.KEEP_LAST, 10, reliability, durability)


RELIABLE_VOLATILE = _offer(Reliability.RELIABLE, Durability.VOLATILE)
RELIABLE_LATCHED = _offer(Reliability.RELIABLE, Durability.TRANSIENT_LOCAL)
BEST_EFFORT = _offer(Reliability.BEST_EFFORT, Durability.VOLATILE)


@pytest.mark.parametrize('offers,reliability,durability', [
    ([RELIABLE_VOLATILE], Reliability.RELIABLE, Durability.VOLATILE),
    ([RELIABLE_LATCHED], Reliability.RELIABLE, Durability.TRANSIENT_LOCAL),
    ([RELIABLE_LATCHED, RELIABLE_VOLATILE], Reliability.RELIABLE, Durability.VOLATILE),
    ([BEST_EFFORT, RELIABLE_LATCHED], Reliability.BEST_EFFORT, Durability.VOLATILE),
    ([], Reliability.RELIABLE, Durability.VOLATILE),
])
def test_the_request_is_the_strongest_every_publisher_serves(offers, reliability, durability):
    request = requested_qos(offers, 1000)
    assert (request.reliability, request.durability, request.depth) == (
        reliability, durability, 1000)
    assert not any(refuses(offer, request) for offer in offers)


def test_a_publisher_refuses_what_it_cannot_serve():
    latched_request = requested_qos([RELIABLE_LATCHED], 10)
    assert refuses(RELIABLE_VOLATILE, latched_request)
    assert refuses(BEST_EFFORT, requested_qos([RELIABLE_VOLATILE], 10))
    assert not refuses(RELIABLE_LATCHED, requested_qos([RELIABLE_VOLATILE], 10))
    assert not refuses(RELIABLE_VOLATILE, requested_qos([BEST_EFFORT], 10))


def test_a_request_keeps_the_last_messages_and_sets_no_duration():
    request = requested_qos([RELIABLE_VOLATILE], 10)
    assert request.history is History.KEEP_LAST
    assert request.liveliness is Liveliness.AUTOMATIC
    # Jazzy's rmw's infinity: the largest int64 of nanoseconds.
    assert request.deadline == request.lifespan == request.liveliness_lease_duration == \
        INFINITE_NS == 2**63 - 1
    assert request.avoid_ros_namespace_conventions is False
