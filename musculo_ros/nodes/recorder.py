"""
``recorder``: the rig's topics into a rosbag2 bag, as ``ros2 bag record`` would.

    ros2 run musculo_ros recorder --ros-args -p output:=run1 -p storage:=mcap

Subscribes raw (already serialised) to each of ``topics`` and writes the
bytes as they came off the wire, stamped with their receive time on the
node's clock, into a bag in ``output`` (mcap, Jazzy's default, or sqlite3),
with the Jazzy message definitions: ``ros2 bag info`` and ``ros2 bag play``
on a ROS machine take it, and ``analyze_bag`` reads it.

The package's own topics are subscribed at once, with the QoS of the wire
contract, so that whatever a publisher sends once DDS has matched it to the
recorder (about a second after either starts) reaches the bag; any other
topic when a publisher of it appears. Every subscription follows
rosbag2's rule for its publishers' QoS (:mod:`musculo_ros.core.recording`):
latched ``/theta_d`` is taken transient local, a best-effort publisher is
served best effort. The QoS each publisher offered goes into the bag.

Its status ``musculo_ros/recorder`` on ``/diagnostics`` (every
1 / ``diagnostic_rate`` s of wall time) names the bag and counts the messages
recorded per topic (``messages /joint_states``), and those that have
reached the file (``on file /joint_states``, at most
:data:`musculo_ros.bag.writer.FLUSH_PERIOD` behind: what a SIGKILL
leaves): that a recording has started, and what it holds so far, is
visible to the experimenter and to a harness that must not begin a run
before the recorder hears it.

A bag that cannot be written (a full disk, a file size limit) ends the
recorder by itself, with one error line and exit status 1; the bag is
finished with what had reached the file, and the last line counts what it
holds and what was lost.

An existing ``output`` is refused (exit status 2). On SIGINT or SIGTERM
the recorder first takes what is still queued for it (at most
:data:`DRAIN_TIME`), then closes the bag and logs how many messages it
holds per topic: all within the forced-exit grace every node keeps
(:data:`musculo_ros.nodes.shutdown.GRACE`). Closing takes little time
whatever the length of the bag: an mcap bag writes its last chunk and its
summary, a sqlite3 bag commits what came since its last commit, one
:data:`musculo_ros.bag.writer.FLUSH_PERIOD` at most.
"""

import importlib
import sys
import time

from musculo_ros.bag.format import Storage
from musculo_ros.bag.writer import BagWriter, default_output, FLUSH_PERIOD
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import RECORDER_PARAMETERS
from musculo_ros.core.recording import Durability, History, Liveliness, Qos, refuses
from musculo_ros.core.recording import Reliability, requested_qos
from musculo_ros.core.vocabulary import Level
from musculo_ros.nodes import topics
from musculo_ros.nodes.node_support import declare_parameters, run, take_queued
from rclpy.clock import Clock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Queue depth of every subscription: a stalled recorder keeps up to this many
# (the middleware's threads go on receiving). 10 s of a 1 kHz rig, ten times the
# publishers' depth, so that the recorder's own queue is never the first to fill;
# a publisher's history still drops what a starved recorder has not acknowledged.
RECORD_DEPTH = 10000
# On a stop: keep taking messages until none came for QUIET_TIME, at most
# DRAIN_TIME, so that the drain, the close and the teardown fit in the
# forced-exit grace of shutdown.GRACE (1.5 s) even while publishers still send.
DRAIN_TIME = 0.5
QUIET_TIME = 0.1


def offered_qos(profile):
    """Return an rclpy QoS profile (of a discovered publisher) as the recorder's QoS."""
    # rclpy's policies carry rmw's numbers, as the core's enumerations do.
    return Qos(History(int(profile.history)), profile.depth,
               Reliability(int(profile.reliability)), Durability(int(profile.durability)),
               profile.deadline.nanoseconds, profile.lifespan.nanoseconds,
               Liveliness(int(profile.liveliness)),
               profile.liveliness_lease_duration.nanoseconds,
               profile.avoid_ros_namespace_conventions)


def subscription_profile(request):
    """Return the recorder's QoS request as the rclpy profile to subscribe with."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=request.depth,
                      reliability=ReliabilityPolicy(int(request.reliability)),
                      durability=DurabilityPolicy(int(request.durability)))


def type_name(message_class):
    """Return ``pkg/msg/Name`` of a generated rclpy message class."""
    package, interface = message_class.__module__.split('.')[:2]
    return f'{package}/{interface}/{message_class.__name__}'


def message_class(name):
    """Return the rclpy message class of ``pkg/msg/Name``, or None if it is not installed."""
    try:
        package, interface, message = name.split('/')
        return getattr(importlib.import_module(f'{package}.{interface}'), message)
    except (ValueError, ImportError, AttributeError):
        return None


class _Recorded:
    """One topic being recorded: its type and its current subscription."""

    def __init__(self, message_class_, request):
        self.message_class = message_class_
        self.request = request
        self.subscription = None


class Recorder(Node):
    """Writes what it receives on ``topics`` into a rosbag2 bag."""

    executable = 'recorder'

    def __init__(self, **options):
        super().__init__('recorder', **options)
        values = declare_parameters(self, RECORDER_PARAMETERS)
        self._wanted = [self._resolve(topic) for topic in values['topics']]
        self._recorded = {}
        self._warned = set()
        self._unrecordable = set()
        self.received = 0
        # A bag that cannot be written ends the node: exit status 1.
        self.stop_requested = False
        self.exit_status = 0
        # Last, so that a refused parameter leaves no empty bag behind.
        self._bag = BagWriter(values['output'] or default_output(), Storage(values['storage']))
        for topic in self._wanted:
            known = topics.contract(topic)
            if known is not None:
                # Our publishers offer the contract's QoS: ask for what it serves.
                message_type, qos = known
                expected = [offered_qos(qos)]
                self._subscribe(topic, message_type, requested_qos(expected, RECORD_DEPTH))
        self._diagnostics = topics.publisher(self, topics.DIAGNOSTICS)
        # Wall time: on use_sim_time the graph must be searched before /clock runs.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(values['discovery_period'], self._discover, clock=steady)
        self._status_timer = self.create_timer(1.0 / values['diagnostic_rate'],
                                               self._publish_status, clock=steady)
        # What came before a quiet spell reaches the file too.
        self.create_timer(FLUSH_PERIOD, self._flush, clock=steady)
        self.get_logger().info(f'recording {", ".join(self._wanted)} into {self._bag.path} '
                               f'({self._bag.storage})')

    def _resolve(self, topic):
        try:
            return self.resolve_topic_name(topic)
        except _rclpy.RCLError as error:
            reason = str(error).split(', at ')[0].replace('failed to resolve name: ', '')
            raise InvalidParameter('topics', f'{topic!r}: {reason}') from None

    def _subscribe(self, topic, message_class_, request):
        recorded = self._recorded.get(topic)
        if recorded is not None:
            # What the old subscription holds goes into the bag first.
            self._take_queued(topic)
            self.destroy_subscription(recorded.subscription)
        recorded = self._recorded[topic] = _Recorded(message_class_, request)
        recorded.subscription = self.create_subscription(
            message_class_, topic, lambda data: self._on_message(topic, data),
            subscription_profile(request), raw=True)

    def _discover(self):
        for topic in self._wanted:
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            offers = [offered_qos(info.qos_profile) for info in publishers]
            recorded = self._recorded.get(topic)
            if recorded is None:
                self._start_recording(topic, publishers, offers)
            elif any(refuses(offer, recorded.request) for offer in offers):
                request = requested_qos(offers, RECORD_DEPTH)
                self.get_logger().warning(
                    f'{topic}: a publisher offers {_describe(offers)}; subscribing again '
                    f'{_describe([request])} (what is sent meanwhile may be lost)')
                self._subscribe(topic, recorded.message_class, request)

    def _start_recording(self, topic, publishers, offers):
        names = sorted({info.topic_type for info in publishers})
        name = names[0]
        if len(names) > 1:
            self._warn_once(f'{topic} types', f'{topic}: publishers of {", ".join(names)}; '
                                              f'recording {name} only')
        found = message_class(name) if self._bag.knows(name) else None
        if found is None:
            self._unrecordable.add(topic)
            self._warn_once(topic, f'{topic}: cannot record {name}: not a message type of '
                                   'ROS 2 Jazzy installed here')
            return
        self._subscribe(topic, found, requested_qos(offers, RECORD_DEPTH))

    def _on_message(self, topic, data):
        self._record(topic, data)
        # Take what else is queued now: the executor spends ~30 times longer
        # per message (a wait set each) than writing it does, and a recorder
        # at 1 kHz would fall behind on a loaded machine and lose messages.
        self._take_queued(topic)

    def _take_queued(self, topic):
        subscription = self._recorded[topic].subscription
        for data in take_queued(subscription.handle, subscription.msg_type, limit=RECORD_DEPTH):
            self._record(topic, data)

    def _record(self, topic, data):
        if self.stop_requested:
            return
        stamp = self.get_clock().now().nanoseconds
        if not self._bag.has_topic(topic):
            # The offers as they stand when the first message comes are what
            # `ros2 bag play` will offer again.
            offers = [offered_qos(info.qos_profile)
                      for info in self.get_publishers_info_by_topic(topic)]
            self._bag.add_topic(topic, type_name(self._recorded[topic].message_class), offers)
        try:
            self._bag.write(topic, stamp, data)
        except InvalidParameter as error:
            self._fail(error)
            return
        self.received += 1

    def _flush(self):
        if self.stop_requested or self._bag.closed:
            return
        try:
            self._bag.flush_if_due()
        except InvalidParameter as error:
            self._fail(error)

    def _fail(self, error):
        # The one error line: the node ends itself, with exit status 1.
        self.get_logger().error(f'{error}; stopping, the bag keeps what was written')
        self.stop_requested, self.exit_status = True, 1

    def _publish_status(self):
        values = {'output': str(self._bag.path), 'storage': str(self._bag.storage)}
        counts = {item.topic: item.count for item in self._bag.counts()}
        on_file = {item.topic: item.count for item in self._bag.counts(on_file=True)}
        values.update({f'messages {topic}': str(counts.get(topic, 0)) for topic in self._wanted})
        values.update({f'on file {topic}': str(on_file.get(topic, 0)) for topic in self._wanted})
        total = sum(counts.values())
        missed = ('; cannot record ' + ', '.join(sorted(self._unrecordable))
                  if self._unrecordable else '')
        self._diagnostics.publish(topics.diagnostics_message(
            self.get_clock().now().to_msg(), Level.WARN if self._unrecordable else Level.OK,
            f'recording: {total} messages into {self._bag.path}{missed}', values,
            name=topics.RECORDER_STATUS_NAME))

    def _warn_once(self, key, text):
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    def drain(self, executor):
        """Take the messages still queued for this node: a stop loses nothing received."""
        # Its own statuses would keep the quiet from coming.
        self._status_timer.cancel()
        quiet_since = started = time.monotonic()
        count = self.received
        while time.monotonic() - started < DRAIN_TIME:
            executor.spin_once(timeout_sec=QUIET_TIME / 4)
            now = time.monotonic()
            if self.received != count:
                count, quiet_since = self.received, now
            elif now - quiet_since >= QUIET_TIME:
                break

    def close(self):
        """Close the bag and log what it holds; return the per-topic counts."""
        if self._bag.closed:
            return self._bag.counts()
        try:
            self._bag.close()
        except InvalidParameter as error:
            if self.exit_status == 0:
                self.get_logger().error(str(error))
                self.exit_status = 1
            # else: the write that failed has been reported, and the close fails with it.
        counts = self._bag.counts()
        total = sum(item.count for item in counts)
        silent = [topic for topic in self._wanted if not self._bag.has_topic(topic)]
        none = f'; none on {", ".join(silent)}' if silent else ''
        lost = self._bag.lost()
        # After a write failure: what the bag holds, and what never reached it.
        lost_text = (f'; lost, received but not on the file: {_per_topic(lost)}'
                     if lost else '')
        if not self._bag.summary_written:
            lost_text += ('; no room for the mcap summary: the bag reads as cut short '
                          '(no metadata.yaml)')
        self.get_logger().info(f'recorded {total} messages into {self._bag.path}: '
                               f'{_per_topic(counts) or "nothing"}{none}{lost_text}')
        return counts

    def destroy_node(self):
        """Close the bag, then leave the graph."""
        self.close()
        super().destroy_node()


def _per_topic(counts):
    return ', '.join(f'{item.topic} {item.count}' for item in counts)


def _describe(qos_list):
    return ' and '.join(f'{qos.reliability.name.lower()} {qos.durability.name.lower()}'
                        for qos in qos_list)


def main(args=None):
    return run(Recorder, args)


if __name__ == '__main__':
    sys.exit(main())
