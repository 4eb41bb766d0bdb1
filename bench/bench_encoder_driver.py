"""
Load ``encoder_driver`` with a saturated CAN bus: frames lost, latency, CPU.

    python bench/bench_encoder_driver.py [--duration 60] [--rate 9000] [--floor]
                                         [--results FILE]

Run inside the install tree. A saturated 1 Mbit/s classical CAN bus
carries about 7,400 to 9,000 eight-byte frames a second; this offers the
driver the upper end, ``--rate`` CiA 406 TPDO1 frames a second (COB-ID
0x181, the position counts as a 4-byte little-endian U32, one more in
each frame) for ``--duration`` s, over python-can's ``udp_multicast``
interface on loopback (a random IPv4 group 239.74.163.x and port,
``hop_limit`` 0). Three processes:

- the installed ``encoder_driver``, started as ``ros2 run`` would
  (:class:`musculo_ros.tools.closed_loop.NodeProcess`), on that group,
  with ``encoder.nmt_start`` false and ``encoder.cyclic_period_ms`` 0, so
  that it waits for no SDO answer (it warns that the device-type check
  got none and goes on);
- the sender, ``bench/encoder_frame_sender.py`` (python-can only), which
  paces the frames on ``time.perf_counter`` and records the system-clock
  time of each send;
- this process: an rclpy node on ``/joint_states`` (through
  :func:`musculo_ros.nodes.topics.subscription`, the wire contract) and
  ``/diagnostics``, recording the arrival time (``time.time()``) and the
  counts of each joint state, and a passive python-can receiver on the
  same group that counts what the transport carried.

The driver's reader thread takes all the frames queued on its bus at
once (up to 256), decodes every one of them in order and publishes a
JointState for the newest of each batch only: under load, joint states
are fewer than frames decoded, and that is no loss. So the accounting is:

- frames sent (the sender), frames the transport carried (the passive
  receiver, its socket's drops included): lost by the transport = sent −
  transported;
- frames decoded by the driver (``/diagnostics`` ``frames_decoded``,
  read at the end, after the sender stopped and the driver drained):
  lost by the driver = transported − decoded, split into those its
  socket dropped (``/proc/net/udp``: the reader did not drain it in
  time) and those it read but did not decode;
- joint states published (``/diagnostics`` ``joint_states_published``)
  and received here, and the mean frames per joint state (decoded /
  published: the mean batch).

The counts identify a frame, so each joint state received is matched to
the send time of its frame (the newest of its batch): the latency, p50,
p99 and max over the joint states received, is send to arrival here
(and split at the joint state's stamp, the kernel's receive time of the
frame at the driver's socket). The driver's CPU (utime + stime,
``/proc/<pid>/stat``, and per thread) is taken over the sending, and,
less its idle load measured before, per decoded frame; a short
in-process run of the driver's frame path gives the share of receiving
and decoding a frame, and of building and publishing a joint state,
with batches of one frame and of 256.

With ``--floor``, its peer runs beside the driver on the same frames, in
the same window: rclpy's floor for this path, a bare relay (python-can
``recv`` on a thread of its own, the counts into a JointState refilled in
place, ``publish``, on ``/joint_states_floor``: no lifecycle, no checks,
no unwrapping or velocity), received here as the driver's joint states
are, with its latency and CPU; the driver's latency over the floor's is
what the driver adds.

Unless set, ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is LOCALHOST and
``ROS_DOMAIN_ID`` a random domain in 1..100. The figures are also written,
with the machine and the date, to a section of the results file
(``bench/results.json``, see ``bench/results.py``) named by the rate:
``encoder_driver`` at the default 9,000 frames/s (a saturated bus: none
may be lost), ``encoder_driver_<rate>`` at any other (``make bench`` also
runs ``--rate 1000 --duration 30`` into ``encoder_driver_1000``: a real
encoder on a 1 ms cyclic timer, 30,000 frames for the p99 latency and the
CPU), so that one run never replaces the other.
"""

import argparse
import json
import math
import os
import random
import socket
import subprocess
import sys
import tempfile
import threading
import time

import can
from can.interfaces.udp_multicast.utils import pack_message, unpack_message
from machine import (claim_own_domain, cpu_seconds, load_average, machine, machine_info,
                     other_cpu_seconds, process_cpu_seconds, utc_now)
from musculo_ros.can.bus import MAX_BATCH
from musculo_ros.nodes import topics
from musculo_ros.tools.closed_loop import NodeProcess, ros_arguments
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from results import check_source_tree, DEFAULT_PATH, write_section
from sensor_msgs.msg import JointState

NODE_ID = 1
COB_ID = 0x180 + NODE_ID
COUNTS_PER_REVOLUTION = 16384
FIRST_COUNTS = 1
SENDER = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'encoder_frame_sender.py')
START_TIMEOUT = 60.0  # s for the driver to come up active and be discovered
SETTLE = 1.0  # s after discovery, so that the writer has matched this reader too
SAMPLE_PERIOD = 0.25  # s between CPU samples of the driver
STEADY_SKIP = 1.0  # s of the sending left out of the steady CPU figure
PASSIVE_BUFFER = 4 * 1024 * 1024  # bytes asked for the passive receiver's socket
MICRO_FRAMES = 20000  # frames through the driver's frame path in-process
RECV_FRAMES = 3000  # frames queued for the timing of the driver bus's recv
BATCH = MAX_BATCH  # frames per batch of the in-process timing of full batches
FLOOR_TOPIC = 'joint_states_floor'  # the bare relay's joint states (--floor)
DEFAULT_RATE = 9000.0  # frames/s offered by default: a saturated 1 Mbit/s bus
SECTION = 'encoder_driver'  # the results file's section of the default rate


class Receiver(Node):
    """Records every joint state (arrival, counts, stamp, sequence) and the driver's status."""

    def __init__(self, floor=False):
        super().__init__('bench_encoder_driver', start_parameter_services=False)
        self.arrivals = []  # (time.time(), position rad, stamp ns, publication sequence)
        self.floor_arrivals = []  # the same, of the bare relay (floor)
        self.status = None
        self.status_arrival = None
        self.statuses = 0
        self.joint_states = topics.subscription(self, topics.JOINT_STATES, self._on_joint_state)
        self.floor_states = (self.create_subscription(
            JointState, FLOOR_TOPIC, self._on_floor_state, topics.JOINT_STATES_QOS)
            if floor else None)
        topics.subscription(self, topics.DIAGNOSTICS, self._on_diagnostics)
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)

    def _on_joint_state(self, message, info):
        self._take_all(message, info, self.joint_states, self.arrivals)

    def _on_floor_state(self, message, info):
        self._take_all(message, info, self.floor_states, self.floor_arrivals)

    @staticmethod
    def _take_all(message, info, subscription, arrivals):
        # Then take what else is waiting, without an executor wait per message: at
        # 9,000 joint states a second one rclpy wait each would make this the bottleneck.
        record, wall = arrivals.append, time.time
        while True:
            stamp = message.header.stamp
            record((wall(), message.position[0], stamp.sec * 1_000_000_000 + stamp.nanosec,
                    info['publication_sequence_number']))
            with subscription.handle:
                taken = subscription.handle.take_message(JointState, subscription.raw)
            if taken is None:
                return
            message, info = taken

    def _on_diagnostics(self, message):
        for _, _, values in topics.parse_statuses(message, name=topics.ENCODER_STATUS_NAME):
            self.status, self.status_arrival = values, time.monotonic()
            self.statuses += 1

    def spin_for(self, seconds, alive, every=None):
        """Spin ``seconds``; call ``every()`` each SAMPLE_PERIOD; raise if ``alive()`` fails."""
        self.spin_until(lambda: False, seconds, alive, every)

    def spin_until(self, predicate, timeout, alive, every=None):
        """Spin until ``predicate()`` or ``timeout`` s; return it; raise if ``alive()`` fails."""
        deadline = time.monotonic() + timeout
        next_sample = time.monotonic()
        while not predicate():
            now = time.monotonic()
            if now >= deadline:
                return False
            problem = alive()
            if problem:
                raise RuntimeError(problem)
            if every is not None and now >= next_sample:
                every()
                next_sample = now + SAMPLE_PERIOD
            self.executor_.spin_once(timeout_sec=min(deadline - now, 0.01))
        return True

    def shutdown(self):
        self.executor_.remove_node(self)
        self.executor_.shutdown()
        self.destroy_node()


class PassiveReceiver:
    """A python-can bus on the group, on a thread: counts what the transport carried."""

    def __init__(self, channel, port):
        self.bus = can.Bus(interface='udp_multicast', channel=channel, port=port, hop_limit=0,
                           fd=False)
        sock = self.bus._multicast._socket
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, PASSIVE_BUFFER)
        self.buffer_bytes = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self.inode = os.fstat(sock.fileno()).st_ino
        self.frames = self.decodable = 0
        self.last_counts = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='passive-can', daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            message = self.bus.recv(0.1)
            if message is None:
                continue
            self.frames += 1
            if (message.arbitration_id == COB_ID and not message.is_extended_id
                    and not message.is_remote_frame and not message.is_error_frame
                    and 4 <= len(message.data) <= 8):
                self.decodable += 1
                self.last_counts = int.from_bytes(message.data[:4], 'little')

    def stop(self):
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()


def udp_socket_drops(inodes):
    """Return ``{inode: drops}`` of the IPv4 UDP sockets ``inodes`` (``/proc/net/udp``)."""
    drops = {}
    with open('/proc/net/udp') as table:
        next(table)
        for line in table:
            fields = line.split()
            if int(fields[9]) in inodes:
                drops[int(fields[9])] = int(fields[-1])
    return drops


def udp_socket_inodes(pid, port):
    """Return the inodes of the UDP sockets of process ``pid`` bound to ``port``."""
    owned = set()
    for fd in os.listdir(f'/proc/{pid}/fd'):
        try:
            target = os.readlink(f'/proc/{pid}/fd/{fd}')
        except OSError:
            continue
        if target.startswith('socket:['):
            owned.add(int(target[8:-1]))
    found = set()
    with open('/proc/net/udp') as table:
        next(table)
        for line in table:
            fields = line.split()
            if int(fields[1].split(':')[1], 16) == port and int(fields[9]) in owned:
                found.add(int(fields[9]))
    return found


def thread_cpu_seconds(pid):
    """Return ``{tid: (name, CPU seconds)}`` of the threads of process ``pid``."""
    tick = os.sysconf('SC_CLK_TCK')
    threads = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{tid}/stat') as stat:
                text = stat.read()
        except OSError:
            continue
        name = text[text.index('(') + 1:text.rindex(')')]
        fields = text.rsplit(')', 1)[1].split()
        threads[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / tick)
    return threads


def spread(values, scale=1.0):
    """Return ``{p50, p99, max}`` of ``values`` times ``scale`` (NaN when empty)."""
    if len(values) == 0:
        return {'p50': math.nan, 'p99': math.nan, 'max': math.nan}
    values = np.asarray(values, dtype=float) * scale
    return {'p50': float(np.percentile(values, 50)), 'p99': float(np.percentile(values, 99)),
            'max': float(values.max())}


def recv_path_cost(frames=RECV_FRAMES, repeats=5):
    """
    Return the CPU µs one ``recv`` of the driver's bus takes for a frame already queued.

    A bus opened as the driver opens it (:func:`musculo_ros.can.bus.open_bus`,
    udp_multicast with the protocol's receive filters, on a group and port of
    its own) is sent ``frames`` frames, then read: select, recvmsg, python-can's
    unpacking and its filters in Python. p50 of ``repeats``.
    """
    from musculo_ros.can.bus import open_bus
    from musculo_ros.can.protocols import Cia406Protocol
    chance = random.SystemRandom()
    channel, port = f'239.74.163.{chance.randint(3, 254)}', chance.randint(20000, 60000)
    bus = open_bus('udp_multicast', channel, 0, {'port': port, 'hop_limit': 0},
                   Cia406Protocol(NODE_ID).can_ids())
    bus._multicast._socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, PASSIVE_BUFFER)
    sender = can.Bus(interface='udp_multicast', channel=channel, port=port, hop_limit=0,
                     fd=False)
    results = []
    try:
        for _ in range(repeats):
            for k in range(frames):
                sender.send(can.Message(arbitration_id=COB_ID, is_extended_id=False,
                                        data=(k + 1).to_bytes(4, 'little')))
            time.sleep(0.05)
            start, got = time.thread_time(), 0
            while got < frames and bus.recv(0.1) is not None:
                got += 1
            if got:
                results.append((time.thread_time() - start) / got * 1e6)
    finally:
        sender.shutdown()
        bus.shutdown()
    return float(np.median(results)) if results else math.nan


SINK = """
import sys, time
import rclpy
from musculo_ros.nodes import topics
rclpy.init()
node = rclpy.create_node('bench_encoder_driver_sink')
topics.subscription(node, topics.JOINT_STATES, lambda message: None)
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
"""


FLOOR = """
import math, sys, threading
import can, rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from musculo_ros.nodes import topics
channel, port, cob_id = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
per_count = float(sys.argv[4])  # rad a count
rclpy.init()
node = rclpy.create_node('bench_encoder_floor', start_parameter_services=False)
publisher = node.create_publisher(JointState, sys.argv[5], topics.JOINT_STATES_QOS)
refill = topics.JointStateRefill('joint1', with_effort=False)
bus = can.Bus(interface='udp_multicast', channel=channel, port=port, hop_limit=0, fd=False,
              can_filters=[{'can_id': cob_id, 'can_mask': 0x7FF, 'extended': False}])
def relay():
    while rclpy.ok():
        message = bus.recv(0.1)
        if message is not None:
            counts = int.from_bytes(message.data[:4], 'little')
            publisher.publish(refill.fill(message.timestamp, counts * per_count, 0.0))
threading.Thread(target=relay, name='floor-relay', daemon=True).start()
executor = SingleThreadedExecutor()
executor.add_node(node)
try:
    executor.spin()
except KeyboardInterrupt:
    pass
"""


def start_floor(channel, port):
    """Start the bare relay (rclpy's floor for the driver's path); return its process."""
    return subprocess.Popen([sys.executable, '-c', FLOOR, channel, str(port), str(COB_ID),
                             repr(2.0 * math.pi / COUNTS_PER_REVOLUTION), FLOOR_TOPIC],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def frame_path_costs(frames=MICRO_FRAMES, repeats=5):
    """
    Time the driver's frame path in this process: CPU µs of the calling thread per frame.

    A driver (:class:`EncoderDriver`) on a python-can virtual bus, in an
    rclpy context of its own on another domain, is handed frames as its
    reader thread hands them, p50 of ``repeats`` runs of ``frames``: the
    recv of a queued frame on a udp_multicast bus opened as the driver opens
    it (:func:`recv_path_cost`), python-can's unpacking of the datagram
    alone, decoding one frame (``_on_frame``: decode, unwrap, scale,
    velocity, counters), building the JointState, publishing it with no
    reader and with one reader in another process (this process's CPU, DDS
    threads included, too), and the reader thread's whole callback
    (``_on_frames``), active, with that reader, per frame: for batches of
    one frame (one joint state each) and of :data:`BATCH` frames (one
    joint state for them all).
    """
    from musculo_ros.nodes.encoder_driver import EncoderDriver
    domain = (int(os.environ.get('ROS_DOMAIN_ID', '0')) + 50) % 200 + 1
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    channel = f'bench-encoder-{os.getpid()}'
    driver = EncoderDriver(
        bus_factory=lambda *args: can.Bus(interface='virtual', channel=channel),
        context=context,
        parameter_overrides=[Parameter('encoder.nmt_start', value=False),
                             Parameter('encoder.cyclic_period_ms', value=0),
                             Parameter('can.interface', value='virtual')])
    sink = None
    try:
        template = can.Message(arbitration_id=COB_ID, is_extended_id=False,
                               data=(1).to_bytes(4, 'little'), timestamp=time.time())
        datagram = pack_message(template)
        messages = [can.Message(arbitration_id=COB_ID, is_extended_id=False,
                                data=(k + 1).to_bytes(4, 'little'),
                                timestamp=time.time() + k * 1e-4) for k in range(frames)]
        state = topics.joint_state_message(time.time(), 'joint1', 0.1, 0.2)

        def per_frame(step, clock=time.thread_time):
            runs = []
            for _ in range(repeats):
                driver._link._velocity.reset()  # the frames' times start again
                start = clock()
                for k in range(frames):
                    step(k)
                runs.append((clock() - start) / frames * 1e6)
            return float(np.median(runs))

        def per_frame_in_batches(size, clock=time.thread_time):
            batches = [messages[k:k + size] for k in range(0, frames, size)]
            runs = []
            for _ in range(repeats):
                driver._link._velocity.reset()
                start = clock()
                for batch in batches:
                    driver._link._on_frames(batch)
                runs.append((clock() - start) / frames * 1e6)
            return float(np.median(runs))

        def publish(k):
            driver._joint_states.publish(state)

        costs = {'bus_recv_queued_frame_us': recv_path_cost(),
                 'udp_multicast_unpack_us': per_frame(
                     lambda k: unpack_message(datagram, replace={'timestamp': 1.0},
                                              check=True))}
        driver._active = False  # _on_frame publishes nothing either way
        decode = driver._link._on_frame  # the reader thread's per-frame work
        costs['decode_unwrap_velocity_us'] = per_frame(lambda k: decode(messages[k]))
        costs['joint_state_build_us'] = per_frame(  # the driver's: refilled in place
            lambda k: driver._joint_state.fill(1.0 + k, 0.1, 0.2))
        costs['publish_no_reader_us'] = per_frame(publish)
        sink = subprocess.Popen([sys.executable, '-c', SINK, '120'],
                                env={**os.environ, 'ROS_DOMAIN_ID': str(domain)},
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + START_TIMEOUT
        while driver._joint_states.get_subscription_count() == 0:
            if time.monotonic() > deadline or sink.poll() is not None:
                return costs
            time.sleep(0.05)
        time.sleep(SETTLE)
        costs['publish_one_reader_us'] = per_frame(publish)
        costs['publish_one_reader_process_cpu_us'] = per_frame(publish, time.process_time)
        driver._active = True
        costs['frames_callback_batch_1_one_reader_us'] = per_frame_in_batches(1)
        costs[f'frames_callback_batch_{BATCH}_one_reader_us'] = per_frame_in_batches(BATCH)
    finally:
        if sink is not None:
            sink.terminate()
            sink.wait()
        driver.destroy_node()
        rclpy.try_shutdown(context=context)
    return costs


def driver_arguments(channel, port):
    """Return the driver's ``--ros-args``."""
    return ros_arguments(can__interface='udp_multicast', can__channel=channel,
                         can__options=f'port={port},hop_limit=0', can__bitrate=0,
                         encoder__protocol='cia406', encoder__node_id=NODE_ID,
                         encoder__nmt_start=False, encoder__cyclic_period_ms=0,
                         encoder__counts_per_revolution=COUNTS_PER_REVOLUTION,
                         encoder__direction=1, encoder__zero_offset=0.0,
                         encoder__range_counts=0)


def measure(args, channel, port, workdir):
    """Run the driver, the sender and the receivers; return the raw observations."""
    passive = PassiveReceiver(channel, port)
    launched = time.monotonic()
    driver = NodeProcess('encoder_driver', driver_arguments(channel, port), log_dir=workdir)
    pid = driver.process.pid
    sender = None
    receiver = None
    floor = start_floor(channel, port) if args.floor else None
    observed = {'driver_log': str(driver.log_path), 'passive_buffer_bytes': passive.buffer_bytes}

    def alive():
        if driver.process.poll() is not None:
            return (f'encoder_driver exited with status {driver.process.returncode}:\n'
                    + '\n'.join(driver.output().splitlines()[-15:]))
        if floor is not None and floor.poll() is not None:
            return f'the floor relay exited with status {floor.returncode}'
        return None

    try:
        rclpy.init()
        receiver = Receiver(floor=floor is not None)
        ready = receiver.spin_until(
            lambda: receiver.status is not None and receiver.status.get('active') == 'true'
            and receiver.joint_states.get_publisher_count() > 0
            and (floor is None or receiver.floor_states.get_publisher_count() > 0),
            START_TIMEOUT, alive)
        if not ready:
            raise TimeoutError(f'encoder_driver not active and discovered within '
                               f'{START_TIMEOUT:g} s:\n{driver.output()}')
        observed['driver_ready_after_start_s'] = time.monotonic() - launched
        receiver.spin_for(SETTLE, alive)
        # The driver's idle load: its timers and the reader's 0.1 s receive timeouts.
        idle_start, idle_cpu = time.monotonic(), cpu_seconds(pid)
        receiver.spin_for(args.idle, alive)
        observed['idle_cpu_percent_of_core'] = (100.0 * (cpu_seconds(pid) - idle_cpu)
                                                / (time.monotonic() - idle_start))
        driver_sockets = udp_socket_inodes(pid, port)
        sockets = driver_sockets | {passive.inode}
        drops_before = udp_socket_drops(sockets)
        status_before = dict(receiver.status)
        samples = []  # (time.time(), driver CPU s)

        def sample():
            samples.append((time.time(), cpu_seconds(pid)))

        times_path = os.path.join(workdir, 'send_times.npy')
        ours = {os.getpid(), pid} | ({floor.pid} if floor is not None else set())
        snapshot, threads_before = process_cpu_seconds(), thread_cpu_seconds(pid)
        floor_start = cpu_seconds(floor.pid) if floor is not None else 0.0
        floor_threads_before = thread_cpu_seconds(floor.pid) if floor is not None else {}
        window_start, cpu_start = time.monotonic(), cpu_seconds(pid)
        bench_start = time.process_time()
        sample()
        sender = subprocess.Popen(
            [sys.executable, SENDER, '--channel', channel, '--port', str(port),
             '--rate', repr(args.rate), '--duration', repr(args.duration),
             '--node-id', str(NODE_ID), '--first-counts', str(FIRST_COUNTS),
             '--times', times_path], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ours.add(sender.pid)
        finished = receiver.spin_until(lambda: sender.poll() is not None,
                                       args.duration + 30.0, alive, sample)
        sample()
        observed['load_average_end_of_sending'] = load_average()
        window = time.monotonic() - window_start
        cpu_window = cpu_seconds(pid) - cpu_start
        bench_cpu = time.process_time() - bench_start
        threads_after = thread_cpu_seconds(pid)
        if floor is not None:
            observed['floor_cpu_window_s'] = cpu_seconds(floor.pid) - floor_start
            observed['floor_threads'] = {
                tid: (name, cpu - floor_threads_before.get(tid, (name, 0.0))[1])
                for tid, (name, cpu) in thread_cpu_seconds(floor.pid).items()}
        others = other_cpu_seconds(snapshot, process_cpu_seconds(), ours)
        if not finished:
            sender.kill()
            raise TimeoutError('the sender did not finish')
        out, err = sender.communicate()
        if sender.returncode != 0:
            raise RuntimeError(f'the sender failed ({sender.returncode}):\n{err}')
        observed['sender'] = json.loads(out.strip().splitlines()[-1])
        # Drain: the last joint states and the passive receiver's backlog, then statuses
        # written after all of them, until frames_decoded stands still between two.
        counts = None
        while counts != (len(receiver.arrivals), passive.frames):
            counts = (len(receiver.arrivals), passive.frames)
            receiver.spin_for(args.drain, alive)
        drained = time.monotonic()
        receiver.spin_until(lambda: receiver.status_arrival > drained + 0.1, 5.0, alive)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            decoded, seen = receiver.status.get('frames_decoded'), receiver.statuses
            receiver.spin_until(lambda: receiver.statuses > seen, 5.0, alive)
            if receiver.status.get('frames_decoded') == decoded:
                break
        observed['drain_s'] = time.monotonic() - drained
        drops_after = udp_socket_drops(sockets)
        observed.update({
            'send_times': np.load(times_path),
            'arrivals': list(receiver.arrivals),
            'floor_arrivals': list(receiver.floor_arrivals),
            'status_before': status_before,
            'status_after': dict(receiver.status),
            'driver_socket_drops': sum(drops_after.get(i, 0) - drops_before.get(i, 0)
                                       for i in driver_sockets),
            'driver_sockets': len(driver_sockets),
            'passive_socket_drops': drops_after.get(passive.inode, 0)
            - drops_before.get(passive.inode, 0),
            'window_s': window,
            'cpu_window_s': cpu_window,
            'cpu_samples': samples,
            'threads': {tid: (name, cpu - threads_before.get(tid, (name, 0.0))[1])
                        for tid, (name, cpu) in threads_after.items()},
            'driver_pid': pid,
            'bench_cpu_percent_of_core': 100.0 * bench_cpu / window,
            'others_cpu_percent_of_core': 100.0 * others / window,
        })
    finally:
        if sender is not None and sender.poll() is None:
            sender.kill()
            sender.wait()
        passive.stop()
        if floor is not None:
            floor.terminate()
            floor.communicate(timeout=10.0)
        if receiver is not None:
            receiver.shutdown()
        rclpy.try_shutdown()
        observed['driver_exit_status'] = driver.stop()
        observed['driver_hung'] = driver.hung
    observed['passive_frames'] = passive.frames
    observed['passive_decodable'] = passive.decodable
    observed['device_type_warning'] = next(
        (line.strip() for line in driver.output().splitlines() if 'device type' in line), None)
    return observed


def matched_arrivals(arrivals, send_times):
    """
    Return each joint state's frame: ``(table, known, matched, latency ms)``.

    ``table`` holds arrival (s), position (rad) and stamp (ns) a row;
    ``known`` which rows carry the counts of a frame sent, ``matched``
    that frame's number, ``latency`` from its send to the arrival here.
    """
    table = np.array([row[:3] for row in arrivals], dtype=float).reshape(-1, 3)
    counts = np.rint(table[:, 1] * COUNTS_PER_REVOLUTION / (2.0 * math.pi)).astype(np.int64)
    index = counts - FIRST_COUNTS
    known = (index >= 0) & (index < len(send_times))
    matched = index[known]
    latency = (table[known, 0] - send_times[matched]) * 1e3
    return table, known, matched, latency


def floor_figures(observed):
    """Return the bare relay's figures (``--floor``): rclpy's floor beside the driver."""
    send_times, window = observed['send_times'], observed['window_s']
    _, known, matched, latency = matched_arrivals(observed['floor_arrivals'], send_times)
    threads = sorted(observed['floor_threads'].items(), key=lambda item: -item[1][1])
    return {
        'what': ('bare relay: python-can recv on its own thread, a JointState refilled in '
                 'place, publish; no lifecycle, decoding or velocity'),
        'joint_states_received': len(observed['floor_arrivals']),
        'joint_states_matched': int(known.sum()),
        'joint_states_distinct_frames': len(np.unique(matched)),
        'latency_send_to_joint_state_ms': spread(latency),
        'cpu_percent_of_core': 100.0 * observed['floor_cpu_window_s'] / window,
        'cpu_per_frame_us': 1e6 * observed['floor_cpu_window_s'] / len(send_times),
        'cpu_threads_percent_of_core': [
            {'tid': tid, 'name': name, 'percent': 100.0 * cpu / window}
            for tid, (name, cpu) in threads[:3]],
    }


def figures_of(observed):
    """Return the figures of a run for the results file (units at the end of the keys)."""
    send_times = observed['send_times']
    sent = len(send_times)
    sequences = np.array([row[3] for row in observed['arrivals']], dtype=np.int64)
    table, known, matched, latency = matched_arrivals(observed['arrivals'], send_times)
    arrival, stamp = table[known, 0], table[known, 2] * 1e-9
    sent_at = send_times[matched]
    to_driver = (stamp - sent_at) * 1e3
    driver_to_here = (arrival - stamp) * 1e3
    distinct = len(np.unique(matched))
    order = np.diff(matched)
    before, after = observed['status_before'], observed['status_after']
    decoded = int(after['frames_decoded']) - int(before['frames_decoded'])
    published = (int(after['joint_states_published'])
                 - int(before['joint_states_published']))
    unexpected = int(after['unexpected_frames']) - int(before['unexpected_frames'])
    malformed = int(after['malformed_frames']) - int(before['malformed_frames'])
    drops_driver, drops_passive = observed['driver_socket_drops'], observed['passive_socket_drops']
    transported = observed['passive_decodable'] + drops_passive
    received, matched_count = len(observed['arrivals']), int(known.sum())
    published_span = int(sequences.max() - sequences.min() + 1) if len(sequences) else 0
    # Steady CPU: the samples inside the sending, less its first second.
    first_send, last_send = float(send_times[0]), float(send_times[-1])
    samples = [(t, c) for t, c in observed['cpu_samples']
               if first_send + STEADY_SKIP <= t <= last_send]
    steady = (100.0 * (samples[-1][1] - samples[0][1]) / (samples[-1][0] - samples[0][0])
              if len(samples) >= 2 and samples[-1][0] > samples[0][0] else math.nan)
    idle = observed['idle_cpu_percent_of_core']
    window = observed['window_s']
    net_cpu = observed['cpu_window_s'] - idle / 100.0 * window
    threads = sorted(observed['threads'].items(), key=lambda item: -item[1][1])
    sender = observed['sender']
    return {
        'frames_sent': sent,
        'send_rate_hz': sender['rate_hz'],
        'send_lateness_us': {'p50': sender['lateness_p50_us'], 'p99': sender['lateness_p99_us'],
                             'max': sender['lateness_max_us']},
        'frames_transported': transported,
        'frames_lost_by_transport': sent - transported,
        'passive_receiver': {'frames_read': observed['passive_frames'],
                             'decodable': observed['passive_decodable'],
                             'socket_drops': drops_passive,
                             'socket_buffer_bytes': observed['passive_buffer_bytes']},
        'frames_decoded_by_driver': decoded,
        'frames_decoded_per_s': decoded / sender['span_s'],
        'driver_unexpected_frames': unexpected,
        'driver_malformed_frames': malformed,
        'frames_lost_by_driver': transported - decoded,
        'lost_by_driver_split': {
            'driver_socket_drops': drops_driver,
            'read_not_decoded': transported - drops_driver - decoded,
        },
        'joint_states_published': published,
        'joint_states_received': received,
        'joint_states_lost_in_dds': published - received,
        'frames_per_joint_state': decoded / published if published else math.nan,
        'joint_states_matched': matched_count,
        'joint_states_distinct_frames': distinct,
        'joint_states_out_of_order': int(np.sum(order <= 0)),
        'joint_states_unmatched': int((~known).sum()),
        'publication_sequence_span': published_span,
        'lost_in_dds_by_sequence': published_span - len(sequences),
        'latency_send_to_joint_state_ms': spread(latency),
        'latency_send_to_driver_socket_ms': spread(to_driver),
        'latency_driver_socket_to_joint_state_ms': spread(driver_to_here),
        'cpu_driver_percent_of_core': 100.0 * observed['cpu_window_s'] / window,
        'cpu_driver_steady_percent_of_core': steady,
        'cpu_driver_idle_percent_of_core': idle,
        'cpu_driver_per_decoded_frame_us': (1e6 * net_cpu / decoded if decoded
                                            else math.nan),
        'cpu_driver_threads_percent_of_core': [
            {'tid': tid, 'name': name, 'percent': 100.0 * cpu / window}
            for tid, (name, cpu) in threads[:4]],
        'cpu_driver_main_thread_percent_of_core': 100.0 * observed['threads'].get(
            observed['driver_pid'], ('', 0.0))[1] / window,
        'cpu_sender_percent_of_core': sender['cpu_percent_of_core'],
        'cpu_bench_percent_of_core': observed['bench_cpu_percent_of_core'],
        'cpu_others_percent_of_core': observed['others_cpu_percent_of_core'],
        'window_s': window,
        'drain_s': observed['drain_s'],
        'load_average_end_of_sending': observed['load_average_end_of_sending'],
        'driver_ready_after_start_s': observed['driver_ready_after_start_s'],
        'driver_device_type_warning': observed['device_type_warning'],
        'driver_exit_status': observed['driver_exit_status'],
        'driver_hung': observed['driver_hung'],
        **({'rclpy_floor': floor_figures(observed)} if 'floor_arrivals' in observed
           and 'floor_threads' in observed else {}),
    }


def limit_of(figures, costs):
    """Return, in words, what bounds the frame rate the driver keeps up with, and that rate."""
    per_frame = figures['cpu_driver_per_decoded_frame_us']
    ceiling = 1e6 / per_frame if per_frame and math.isfinite(per_frame) else math.nan
    split = figures['lost_by_driver_split']
    batch = figures['frames_per_joint_state']
    receive = costs.get('bus_recv_queued_frame_us', math.nan)
    decode = costs.get('decode_unwrap_velocity_us', math.nan)
    build = costs.get('joint_state_build_us', math.nan)
    publish = costs.get('publish_one_reader_us', math.nan)
    full = costs.get(f'frames_callback_batch_{BATCH}_one_reader_us', math.nan)
    per_state = build + publish
    modelled = receive + decode + (per_state / batch if batch else math.nan)
    full_ceiling = 1e6 / (receive + full) if receive + full > 0 else math.nan
    lost = figures['frames_lost_by_driver']
    if lost > 0:
        words = (f'the driver lost {lost} frames ({split["driver_socket_drops"]} dropped by '
                 f'its socket, {split["read_not_decoded"]} read but not decoded): it decoded '
                 f'{figures["frames_decoded_per_s"]:,.0f} frames/s; ')
    else:
        words = (f'the driver kept up: it decoded every frame the transport carried '
                 f'({figures["frames_decoded_per_s"]:,.0f} frames/s), none lost; ')
    words += (f'its CPU is {per_frame:.1f} us per decoded frame (net of idle) at '
              f'{batch:.1f} frames per joint state, where in-process the reader thread spends '
              f'per frame python-can recv {receive:.1f} us (select, recvmsg, msgpack unpack, '
              f'filters) + decode {decode:.1f} us (decode, unwrap, velocity), and per joint '
              f'state build {build:.1f} + publish to one reader {publish:.1f} us shared by the '
              f'batch ({modelled:.1f} us per frame modelled; the rest is waking per batch, DDS '
              f'and executor threads, the GIL); one whole core would carry about '
              f'{ceiling:,.0f} frames/s at this batching, and about {full_ceiling:,.0f} '
              f'frames/s with full batches of {BATCH} (recv + {full:.1f} us callback per '
              'frame): the per-frame Python cost of recv and decode, no longer the '
              'publishing, is what bounds it')
    if lost == 0:
        words += (f'; at {figures["send_rate_hz"]:,.0f} frames/s offered, this run is '
                  'bounded by what it offers, not by the driver')
    return words, ceiling


def print_summary(figures, costs, settings, limit):
    """Print the figures on one screen."""
    f = figures
    split = f['lost_by_driver_split']
    print(f'machine: {machine()}')
    print(f'encoder_driver, CiA 406 TPDO1 0x{COB_ID:03X} at {settings["rate_hz"]:g} frames/s '
          f'for {settings["duration_s"]:g} s over udp_multicast {settings["channel"]}:'
          f'{settings["port"]} (loopback); driver ready {f["driver_ready_after_start_s"]:.1f} s '
          'after start')
    print(f'  frames: sent {f["frames_sent"]} ({f["send_rate_hz"]:.1f} /s; lateness p50 '
          f'{f["send_lateness_us"]["p50"]:.0f} us, p99 {f["send_lateness_us"]["p99"]:.0f} us), '
          f'transported {f["frames_transported"]}, decoded by the driver '
          f'{f["frames_decoded_by_driver"]} ({f["frames_decoded_per_s"]:.0f} /s)')
    print(f'  lost by the driver {f["frames_lost_by_driver"]} (socket drops '
          f'{split["driver_socket_drops"]}, read not decoded {split["read_not_decoded"]}); '
          f'lost by the transport {f["frames_lost_by_transport"]}')
    print(f'  joint states: published {f["joint_states_published"]}, received here '
          f'{f["joint_states_received"]} ({f["joint_states_matched"]} matched to a frame, '
          f'{f["joint_states_out_of_order"]} out of order; DDS sequence gaps '
          f'{f["lost_in_dds_by_sequence"]}); {f["frames_per_joint_state"]:.2f} frames per '
          'joint state')
    print(f'  {"latency (ms)":<36}{"p50":>8}{"p99":>8}{"max":>9}')
    for title, key in (('send -> joint state here', 'latency_send_to_joint_state_ms'),
                       ('send -> driver socket (stamp)', 'latency_send_to_driver_socket_ms'),
                       ('driver socket -> joint state here',
                        'latency_driver_socket_to_joint_state_ms')):
        s = f[key]
        print(f'  {title:<36}{s["p50"]:8.3f}{s["p99"]:8.3f}{s["max"]:9.3f}')
    threads = ', '.join(f'{t["name"]}[{t["tid"]}] {t["percent"]:.0f}'
                        for t in f['cpu_driver_threads_percent_of_core'])
    print(f'  CPU, % of one core: driver {f["cpu_driver_percent_of_core"]:.1f} (steady '
          f'{f["cpu_driver_steady_percent_of_core"]:.1f}, idle '
          f'{f["cpu_driver_idle_percent_of_core"]:.1f}), sender '
          f'{f["cpu_sender_percent_of_core"]:.0f}, bench {f["cpu_bench_percent_of_core"]:.0f}, '
          f'other processes {f["cpu_others_percent_of_core"]:.0f}')
    print(f'  driver threads (% of one core): {threads}')
    print(f'  driver CPU per decoded frame {f["cpu_driver_per_decoded_frame_us"]:.1f} us; '
          'in-process frame path (us/frame): '
          + ', '.join(f'{k[:-3]} {v:.1f}' for k, v in costs.items()))
    print(f'  load average (1, 5, 15 min) at the end of the sending: '
          f'{", ".join(f"{v:.2f}" for v in f["load_average_end_of_sending"])}')
    if 'rclpy_floor' in f:
        floor = f['rclpy_floor']
        s = floor['latency_send_to_joint_state_ms']
        threads = ', '.join(f'{t["name"]} {t["percent"]:.0f}'
                            for t in floor['cpu_threads_percent_of_core'])
        print(f'  rclpy floor beside it ({floor["what"]}): send -> joint state here p50 '
              f'{s["p50"]:.3f}, p99 {s["p99"]:.3f}, max {s["max"]:.3f} ms; '
              f'{floor["joint_states_matched"]} matched; CPU {floor["cpu_percent_of_core"]:.1f} '
              f'% of one core ({floor["cpu_per_frame_us"]:.1f} us a frame; threads: {threads})')
    print(f'  limit: {limit}')
    print(f'  driver stopped with SIGINT, exit status {f["driver_exit_status"]}'
          + (' (hung)' if f['driver_hung'] else ''))


def section_name(rate):
    """Return the results file's section of a run at ``rate`` frames/s (see above)."""
    return SECTION if rate == DEFAULT_RATE else f'{SECTION}_{rate:g}'


def main(argv=None):
    """Run the benchmark, print its figures and write them; return the exit status."""
    claim_own_domain()  # before any node starts: they inherit it
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--duration', type=float, default=60.0,
                        help='seconds of frames to send (default 60)')
    parser.add_argument('--rate', type=float, default=DEFAULT_RATE,
                        help=f'frames per second offered (default {DEFAULT_RATE:g}; another '
                             f'rate writes section {SECTION}_<rate>)')
    parser.add_argument('--idle', type=float, default=2.0,
                        help='seconds of the driver idle, for its base load (default 2)')
    parser.add_argument('--drain', type=float, default=1.0,
                        help='seconds without a new joint state that end the run (default 1)')
    parser.add_argument('--floor', action='store_true',
                        help="run rclpy's floor beside the driver: a bare relay of the same "
                             'frames (see above)')
    parser.add_argument('--results', default=DEFAULT_PATH,
                        help='results file to update (default bench/results.json)')
    args = parser.parse_args(argv)
    check_source_tree(args.results)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 100)))
    chance = random.SystemRandom()
    channel = f'239.74.163.{chance.randint(3, 254)}'
    port = chance.randint(20000, 60000)
    settings = {'duration_s': args.duration, 'rate_hz': args.rate, 'floor': args.floor,
                'cob_id': COB_ID,
                'payload': '4-byte little-endian U32 counts, +1 per frame',
                'interface': 'udp_multicast', 'channel': channel, 'port': port,
                'hop_limit': 0, 'transport': 'loopback, three processes',
                'driver_parameters': 'encoder.nmt_start false, encoder.cyclic_period_ms 0',
                'ros_domain_id': int(os.environ['ROS_DOMAIN_ID']),
                'discovery_range': os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}
    section = {'machine': machine_info(), 'date': utc_now(),
               'load_average_at_start': load_average(), 'settings': settings}
    print(f'encoder_driver under {args.rate:g} frames/s for {args.duration:g} s: '
          f'udp_multicast {channel}:{port}, ROS domain {os.environ["ROS_DOMAIN_ID"]}, '
          f'{os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]}', flush=True)
    with tempfile.TemporaryDirectory(prefix='bench_encoder_driver-') as workdir:
        try:
            observed = measure(args, channel, port, workdir)
        except (RuntimeError, TimeoutError) as error:
            print(f'bench_encoder_driver: error: {error}', file=sys.stderr)
            return 1
    figures = figures_of(observed)
    costs = frame_path_costs()
    limit, ceiling = limit_of(figures, costs)
    print_summary(figures, costs, settings, limit)
    section.update(figures)
    section.update({'frame_path_in_process_us': costs, 'frames_per_s_one_core': ceiling,
                    'limit': limit})
    name = section_name(args.rate)
    print(f'figures written to {write_section(name, section, args.results)} ({name})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
