"""
The bag writer: a rosbag2 bag of already serialised messages, flushed, never overwritten.

:class:`BagWriter` writes a rosbag2 bag (mcap or sqlite3, format version
:data:`musculo_ros.bag.format.BAG_VERSION`, the one Jazzy writes) of
already serialised messages with the Jazzy message definitions. It refuses
to overwrite anything, puts what it was given on the file at least every
:data:`FLUSH_PERIOD` (a killed recorder loses at most that), and on a write
failure keeps, counts and describes what reached the file. The recorder
(:mod:`musculo_ros.nodes.recorder`) writes the bytes it takes off the wire
with it, and :mod:`musculo_ros.bag.synthetic` the runs it makes from arrays.
"""

import collections
import contextlib
from dataclasses import dataclass
import datetime
import io
import os
import pathlib
import sqlite3
import time
from typing import Any, Callable, Iterable

from musculo_ros.bag.format import bag_qos, BAG_VERSION, PLUGINS, ROS_DISTRO, Storage, typestore
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.recording import Qos
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.errors import WriterError
# BagWriter reaches into rosbags' storages (pinned in requirements.txt): the mcap
# writer's close_chunk, chunks, chunk, bio and channel_stats, the sqlite3 writer's
# conn; test_writer fails if a new rosbags moves them.
from rosbags.rosbag2.storage_mcap import PendingChunk

# Longest a message waits in memory before it is written to the storage
# file (s): what a killed recorder may lose, and what closing has left to do.
FLUSH_PERIOD = 1.0


def default_output(now: datetime.datetime | None = None) -> str:
    """Return the bag name ``ros2 bag record`` would choose: ``rosbag2_YYYY_MM_DD-HH_MM_SS``."""
    now = now or datetime.datetime.now()
    return now.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


@dataclass(frozen=True)
class TopicCount:
    """How many messages of one topic a bag holds."""

    topic: str
    message_type: str
    count: int


_STORAGE_ERRORS = (OSError, WriterError, sqlite3.Error)


class BagWriter:
    """
    A rosbag2 bag being written: serialised messages with the Jazzy definitions.

    ``path`` must not exist: a bag is never overwritten, nor written into a
    directory that holds something else (:class:`InvalidParameter` naming
    ``parameter``). The bag's directory is claimed atomically (one
    ``mkdir``), so of two writers started at once on one path, one gets it
    and the other that refusal. Topics are added once, with the QoS their
    publishers offered; :meth:`close` finishes the bag (the mcap summary,
    the sqlite3 commit, ``metadata.yaml``) and may be called again.

    What was written reaches the file at the first write ``flush_period``
    seconds (on ``clock``) after the last time, and at any
    :meth:`flush_if_due` then: an mcap bag closes its chunk (rosbags would
    wait for 1 MiB of them, some 9000 joint states), a sqlite3 bag commits
    (rosbags would commit once, at the close). So a killed writer loses at
    most that period, and closing has at most that much left to do.

    A write that fails (a full disk, a file size limit) raises
    :class:`InvalidParameter`; the bag then holds what had reached the file,
    and :meth:`close` finishes it with that: the mcap file cut back to its
    last whole chunk, ``metadata.yaml`` (and the mcap summary, if there is
    room) counting what it holds. :meth:`counts` and :meth:`lost` say what
    the bag holds and what never reached it.
    """

    def __init__(self, path: str | os.PathLike[str], storage: Storage | str = Storage.MCAP,
                 parameter: str = 'output', flush_period: float = FLUSH_PERIOD,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path = pathlib.Path(path)
        self.storage = Storage(storage)
        self._parameter = parameter
        taken = InvalidParameter(parameter, f'{self.path} exists; a bag is never '
                                            'overwritten (choose another output)')
        if self.path.exists():
            raise taken
        if not self.path.parent.is_dir():
            raise InvalidParameter(parameter, f'{self.path.parent} is not a directory')
        self._typestore = typestore()
        try:
            # rosbags refuses an existing path (WriterError) here, and claims
            # the directory with one mkdir in open(): a rival that claimed it
            # since the check above gets one of those two.
            self._writer = Writer(self.path, version=BAG_VERSION,
                                  storage_plugin=PLUGINS[self.storage])
            self._writer.open()
        except WriterError:
            raise taken from None
        except OSError as error:
            raise InvalidParameter(parameter, f'cannot create the bag {self.path}: '
                                              f'{error}') from None
        if self.storage is Storage.SQLITE3:
            self._storage.cursor.execute('UPDATE schema SET ros_distro = ?', (ROS_DISTRO,))
        self._connections: dict[str, Connection] = {}
        self._counts: dict[str, int] = {}
        self._types: dict[str, str] = {}
        # What is on the file for sure: the counts, the message times, and in
        # mcap the end of the last whole chunk and how many chunks it holds.
        self._on_file: dict[str, int] = {}
        self._span = self._on_file_span = (2**63 - 1, 0)  # first and last message time
        self._good_end = self._good_chunks = 0
        self._flush_period = flush_period
        self._clock = clock
        self._flushed_at = clock()
        self.failed = False
        self.closed = False
        # False once a failed bag had no room left for the mcap summary.
        self.summary_written = True
        if self.storage is Storage.MCAP:
            self._good_end = self._flush_mcap_file()

    @property
    def _storage(self) -> Any:
        # rosbags' storage writer, whose insides (see the imports) its types do not show.
        return self._writer.storage

    def knows(self, message_type: str) -> bool:
        """Return whether the Jazzy typestore defines ``message_type`` (``pkg/msg/Name``)."""
        return message_type in self._typestore.fielddefs

    def has_topic(self, topic: str) -> bool:
        """Return whether ``topic`` has been added."""
        return topic in self._connections

    def add_topic(self, topic: str, message_type: str, offered_qos: Iterable[Qos] = ()) -> None:
        """Add ``topic`` of ``message_type``, as offered with ``offered_qos`` by its publishers."""
        if not self.knows(message_type):
            raise InvalidParameter('topics', f'{topic}: {message_type} is not a ROS 2 Jazzy '
                                             'message type this recorder knows')
        self._connections[topic] = self._writer.add_connection(
            topic, message_type, typestore=self._typestore,
            offered_qos_profiles=[bag_qos(qos) for qos in offered_qos])
        self._counts[topic] = self._on_file[topic] = 0
        self._types[topic] = message_type

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """
        Write one CDR-serialised message of ``topic``, received at ``timestamp_ns``.

        A failure to write (a full disk, a file size limit) raises
        :class:`InvalidParameter` naming ``output`` and the bag.
        """
        self._guard(lambda: self._writer.write(self._connections[topic], timestamp_ns, data))
        self._counts[topic] += 1
        self._span = (min(self._span[0], timestamp_ns), max(self._span[1], timestamp_ns))
        if (self.storage is Storage.MCAP
                and len(self._storage.chunks) != self._good_chunks):
            # rosbags closed a chunk of 1 MiB: everything written is in it.
            self._guard(self._reached_file)
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """
        Put what was written on the file if ``flush_period`` has passed since the last time.

        Raises :class:`InvalidParameter` as :meth:`write` does.
        """
        now = self._clock()
        if self.closed or self.failed or now - self._flushed_at < self._flush_period:
            return
        self._flushed_at = now
        if self._counts == self._on_file:
            return
        if self.storage is Storage.SQLITE3:
            self._guard(self._storage.conn.commit)
            self._reached_file()
        else:
            self._guard(self._storage.close_chunk)
            self._guard(self._reached_file)

    def _reached_file(self) -> None:
        if self.storage is Storage.MCAP:
            self._good_end = self._flush_mcap_file()
            self._good_chunks = len(self._storage.chunks)
        self._on_file, self._on_file_span = dict(self._counts), self._span

    def _flush_mcap_file(self) -> int:
        self._storage.bio.flush()
        return self._storage.bio.tell()

    def _guard(self, action: Callable[[], object]) -> None:
        if self.failed:
            raise InvalidParameter(self._parameter, f'the bag {self.path} failed before')
        try:
            action()
        except _STORAGE_ERRORS as error:
            self.failed = True
            raise self._failure(error) from None

    def _failure(self, error: BaseException) -> InvalidParameter:
        reason = getattr(error, 'strerror', None) or ' '.join(str(error).split())
        return InvalidParameter(self._parameter, f'cannot write the bag {self.path}: {reason}')

    def counts(self, on_file: bool = False) -> list[TopicCount]:
        """
        Return a :class:`TopicCount` for every topic added, in the order added.

        With ``on_file``, or after a failure, only what has reached the file
        (what a killed writer leaves; what a failed bag holds).
        """
        counts = self._on_file if on_file or self.failed else self._counts
        return [TopicCount(topic, self._types[topic], counts[topic]) for topic in self._counts]

    def lost(self) -> list[TopicCount]:
        """Return a :class:`TopicCount` of what was written but never reached the file."""
        if not self.failed:
            return []
        return [TopicCount(topic, self._types[topic], count - self._on_file[topic])
                for topic, count in self._counts.items() if count > self._on_file[topic]]

    def close(self) -> None:
        """
        Finish the bag so that any rosbag2 reader can open it.

        After a failed write it is finished with what reached the file. If
        finishing fails, the storage is closed as it stands (what reached
        the file stays there) and :class:`InvalidParameter` says why.
        """
        if self.closed:
            return
        self.closed = True
        failure = None
        if not self.failed:
            try:
                self._writer.close()
                self._name_the_distribution()
                return
            except _STORAGE_ERRORS as error:
                self.failed, failure = True, error
        try:
            self._finish_what_reached_the_file()
        except _STORAGE_ERRORS as error:
            failure = failure or error
        if failure is not None:
            raise self._failure(failure) from None

    def _finish_what_reached_the_file(self) -> None:
        writer, storage = self._writer, self._storage
        if self.storage is Storage.MCAP:
            with contextlib.suppress(OSError):
                storage.bio.close()  # what it still buffers was lost with the write
            # Back to the end of the last whole chunk, then the summary after it.
            os.truncate(storage.path, self._good_end)
            storage.bio = open(storage.path, 'r+b')
            storage.bio.seek(self._good_end)
            del storage.chunks[self._good_chunks:]
            storage.chunk = PendingChunk(2**63 - 1, 0, io.BytesIO(),
                                         collections.defaultdict(list))
        else:
            with contextlib.suppress(sqlite3.Error):
                storage.conn.rollback()
        by_id = {self._connections[topic].id: count for topic, count in self._on_file.items()}
        writer.counts.update(by_id)
        writer.min_timestamp, writer.max_timestamp = self._on_file_span
        if self.storage is Storage.MCAP:
            storage.channel_stats.update(by_id)
            storage.message_start_time, storage.message_end_time = self._on_file_span
        try:
            writer.close()
        except _STORAGE_ERRORS:
            if self.storage is Storage.MCAP:
                # No room for the summary: the file back at its last whole chunk, as a
                # killed recorder leaves it, and no metadata.yaml, which would promise
                # a complete file (a rosbag2 reader then refuses the bag): it reads up
                # to the cut (analyze_bag), and `ros2 bag reindex` can rebuild it.
                with contextlib.suppress(OSError):
                    storage.bio.close()
                os.truncate(storage.path, self._good_end)
                self.summary_written = False
                return
            else:
                with contextlib.suppress(sqlite3.Error):
                    storage.conn.close()
            # rosbags types its storage; ours only closes, as a finished one does.
            writer.storage = _Finished(storage.path)  # type: ignore[assignment]
            with contextlib.suppress(OSError):
                writer.close()
        self._name_the_distribution()

    def _name_the_distribution(self) -> None:
        metadata = self._writer.metapath
        if metadata.is_file():
            text = metadata.read_text()
            fixed = text.replace('\n  ros_distro: rosbags\n', f'\n  ros_distro: {ROS_DISTRO}\n')
            temporary = metadata.with_suffix('.yaml.tmp')
            temporary.write_text(fixed)
            temporary.replace(metadata)


class _Finished:
    """A storage already closed as it stands: rosbags' close then writes metadata.yaml only."""

    def __init__(self, path: pathlib.Path) -> None:
        self.path = path

    def close(self, _version: int, _metadata: object) -> None:
        """Write nothing more into the storage file."""
