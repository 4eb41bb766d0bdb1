"""
The recorder's decisions and its bag: which QoS to ask for, and a rosbag2 writer.

What ``ros2 bag record`` decides, without rclpy, so that it can be tested
in process:

- which QoS a recorder asks of a topic, given what its publishers offer
  (:func:`requested_qos`): reliable only if every publisher is reliable,
  transient local only if every publisher is (so that a latched
  ``/theta_d`` is received, and a best-effort sensor is not refused);
- when a subscription made before the publishers appeared must be made
  again (:func:`refuses`): when some publisher cannot serve it;
- and :class:`BagWriter`, a rosbag2 bag (mcap or sqlite3, format version
  9, the one Jazzy writes) of already serialised messages with the Jazzy
  message definitions, which refuses to overwrite anything, and which
  commits a sqlite3 bag every :data:`FLUSH_PERIOD`.

QoS values are those of :mod:`rosbags.interfaces`, whose enumerations carry
rmw's numbers, so that the recorded ``offered_qos_profiles`` are what
``ros2 bag play`` reads back.
"""

from dataclasses import dataclass
import datetime
import enum
import pathlib
import sqlite3
import time

from musculo_ros.core.errors import InvalidParameter
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError
from rosbags.typesys import get_typestore, Stores

# The rosbag2 bag format version of ROS 2 Jazzy.
BAG_VERSION = 9
# An infinite duration (a deadline, lifespan or lease never set) as Jazzy's rmw
# reports it and rosbag2 writes it: the largest int64 of nanoseconds.
_INFINITE_NS = 2**63 - 1
INFINITE = QosTime(*divmod(_INFINITE_NS, 10**9))
# Longest a message waits in memory before it is written to the storage
# file (s): what a killed recorder may lose, and what closing has left to do.
FLUSH_PERIOD = 1.0


class Storage(str, enum.Enum):
    """A rosbag2 storage plugin."""

    MCAP = 'mcap'  # Jazzy's default
    SQLITE3 = 'sqlite3'

    def __str__(self):
        return self.value


_PLUGINS = {Storage.MCAP: StoragePlugin.MCAP, Storage.SQLITE3: StoragePlugin.SQLITE3}


def default_output(now=None):
    """Return the bag name ``ros2 bag record`` would choose: ``rosbag2_YYYY_MM_DD-HH_MM_SS``."""
    now = now or datetime.datetime.now()
    return now.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


def qos_time(nanoseconds):
    """Return a duration in ns as a rosbag2 QoS time, rmw's infinity where it is one."""
    return QosTime(*divmod(min(nanoseconds, _INFINITE_NS), 10**9))


def requested_qos(offers, depth):
    """
    Return the QoS to subscribe with to a topic whose publishers offer ``offers``.

    rosbag2's rule: the strongest reliability and durability that every
    offer can serve. ``offers`` empty (no publisher seen yet) asks for
    reliable and volatile, which any reliable publisher serves.
    """
    reliable = all(offer.reliability == QosReliability.RELIABLE for offer in offers)
    latched = bool(offers) and all(
        offer.durability == QosDurability.TRANSIENT_LOCAL for offer in offers)
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               INFINITE, INFINITE, QosLiveliness.AUTOMATIC, INFINITE, False)


def refuses(offer, request):
    """
    Return whether a publisher offering ``offer`` cannot serve ``request``.

    DDS matches a reliable reader only with reliable writers, and a
    transient-local reader only with transient-local writers.
    """
    return ((request.reliability == QosReliability.RELIABLE
             and offer.reliability != QosReliability.RELIABLE)
            or (request.durability == QosDurability.TRANSIENT_LOCAL
                and offer.durability != QosDurability.TRANSIENT_LOCAL))


@dataclass(frozen=True)
class TopicCount:
    """How many messages of one topic a bag holds."""

    topic: str
    message_type: str
    count: int


class BagWriter:
    """
    A rosbag2 bag being written: serialised messages with the Jazzy definitions.

    ``path`` must not exist: a bag is never overwritten, nor written into a
    directory that holds something else (:class:`InvalidParameter` naming
    ``parameter``). Topics are added once, with the QoS their publishers
    offered; :meth:`close` finishes the bag (the mcap summary, the sqlite3
    commit, ``metadata.yaml``) and may be called again.

    A sqlite3 bag is committed at the first write ``flush_period`` seconds
    (on ``clock``) after the last commit, and at every :meth:`flush_if_due`
    then: without it, rosbags writes the whole bag in one transaction, which
    a killed recorder loses and whose commit at the close grows with the bag.
    """

    def __init__(self, path, storage=Storage.MCAP, parameter='output',
                 flush_period=FLUSH_PERIOD, clock=time.monotonic):
        self.path = pathlib.Path(path)
        self.storage = Storage(storage)
        self._parameter = parameter
        if self.path.exists():
            raise InvalidParameter(parameter, f'{self.path} exists; a bag is never '
                                              'overwritten (choose another output)')
        if not self.path.parent.is_dir():
            raise InvalidParameter(parameter, f'{self.path.parent} is not a directory')
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._writer = Writer(self.path, version=BAG_VERSION,
                              storage_plugin=_PLUGINS[self.storage])
        try:
            self._writer.open()
        except (OSError, WriterError) as error:
            raise InvalidParameter(parameter, f'cannot create the bag {self.path}: '
                                              f'{error}') from None
        self._connections = {}
        self._counts = {}
        self._types = {}
        self._flush_period = flush_period
        self._clock = clock
        self._flushed_at = clock()
        self.closed = False

    def knows(self, message_type):
        """Return whether the Jazzy typestore defines ``message_type`` (``pkg/msg/Name``)."""
        return message_type in self._typestore.fielddefs

    def has_topic(self, topic):
        """Return whether ``topic`` has been added."""
        return topic in self._connections

    def add_topic(self, topic, message_type, offered_qos=()):
        """Add ``topic`` of ``message_type``, as offered with ``offered_qos`` by its publishers."""
        if not self.knows(message_type):
            raise InvalidParameter('topics', f'{topic}: {message_type} is not a ROS 2 Jazzy '
                                             'message type this recorder knows')
        self._connections[topic] = self._writer.add_connection(
            topic, message_type, typestore=self._typestore,
            offered_qos_profiles=list(offered_qos))
        self._counts[topic] = 0
        self._types[topic] = message_type

    def write(self, topic, timestamp_ns, data):
        """
        Write one CDR-serialised message of ``topic``, received at ``timestamp_ns``.

        A failure to write (a full disk, a file size limit) raises
        :class:`InvalidParameter` naming ``output`` and the bag.
        """
        try:
            self._writer.write(self._connections[topic], timestamp_ns, data)
        except (OSError, WriterError, sqlite3.Error) as error:
            raise self._failure(error) from None
        self._counts[topic] += 1
        self.flush_if_due()

    def flush_if_due(self):
        """
        Put what was written on the file if ``flush_period`` has passed since the last time.

        Raises :class:`InvalidParameter` as :meth:`write` does.
        """
        now = self._clock()
        if self.closed or now - self._flushed_at < self._flush_period:
            return
        self._flushed_at = now
        try:
            if self.storage is Storage.SQLITE3:
                self._writer.storage.conn.commit()
        except (OSError, sqlite3.Error) as error:
            raise self._failure(error) from None

    def _failure(self, error):
        reason = getattr(error, 'strerror', None) or ' '.join(str(error).split())
        return InvalidParameter(self._parameter, f'cannot write the bag {self.path}: {reason}')

    def counts(self):
        """Return a :class:`TopicCount` for every topic added, in the order added."""
        return [TopicCount(topic, self._types[topic], count)
                for topic, count in self._counts.items()]

    def close(self):
        """
        Finish the bag so that any rosbag2 reader can open it.

        If that fails, the storage is closed as it stands (what reached the
        file stays there) and :class:`InvalidParameter` says why.
        """
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.close()
        except (OSError, WriterError, sqlite3.Error) as error:
            try:
                self._writer.abort()
            except (OSError, WriterError, sqlite3.Error):
                pass  # the first failure is the one worth reporting
            raise self._failure(error) from None
