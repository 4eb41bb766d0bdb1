"""Taking what a subscription has queued, without a callback each (node_support)."""

from musculo_ros.nodes.node_support import PolledSubscription, take_queued
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from std_msgs.msg import Int32

QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


def _polled(in_process, topic='counts'):
    """Return a probe's publisher and a PolledSubscription of another node, matched."""
    publisher = in_process.probe('sender').create_publisher(Int32, topic, QOS)
    taker = in_process.probe('taker')
    queue = PolledSubscription(taker, Int32, topic, QOS)
    assert in_process.spin_until(lambda: publisher.get_subscription_count() == 1)
    return publisher, taker, queue


def test_a_polled_subscription_yields_every_queued_message_in_order_then_stops(in_process):
    publisher, taker, queue = _polled(in_process)
    for value in range(50):
        publisher.publish(Int32(data=value))
    taken = []
    # The middleware delivers on its own threads; no executor takes these.
    assert in_process.spin_until(lambda: taken.extend(
        deserialize_message(data, Int32).data for data in queue.take_all()) or len(taken) >= 50)
    assert taken == list(range(50))
    assert list(queue.take_all()) == []
    queue.destroy()


def test_the_node_of_a_polled_subscription_shows_as_subscribed_under_its_resolved_name(
        in_process):
    _publisher, taker, queue = _polled(in_process, topic='counts_here')
    (info,) = taker.get_subscriptions_info_by_topic('/counts_here')
    assert info.node_name == 'taker'
    queue.destroy()


def test_an_executor_does_not_take_from_a_polled_subscription(in_process):
    publisher, _taker, queue = _polled(in_process)
    publisher.publish(Int32(data=7))
    # Spinning the executor that holds its node a while leaves the message queued:
    # taken by the executor, it would be gone.
    in_process.spin_until(lambda: False, timeout=0.5)
    taken = []
    assert in_process.spin_until(lambda: taken.extend(
        deserialize_message(data, Int32).data for data in queue.take_all()) or taken)
    assert taken == [7]
    queue.destroy()


def test_take_queued_takes_at_most_its_limit_and_leaves_the_rest(in_process):
    publisher, _taker, queue = _polled(in_process)
    for value in range(10):
        publisher.publish(Int32(data=value))
    handle = queue._handle
    first = []
    assert in_process.spin_until(lambda: first.extend(
        take_queued(handle, Int32, raw=False, limit=4 - len(first))) or len(first) == 4)
    assert [message.data for message in first] == [0, 1, 2, 3]
    rest = []
    assert in_process.spin_until(lambda: rest.extend(
        message.data for message in take_queued(handle, Int32, raw=False)) or len(rest) == 6)
    assert rest == list(range(4, 10))
    queue.destroy()
