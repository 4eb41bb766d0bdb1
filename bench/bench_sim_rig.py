"""
Time ``sim_rig`` over DDS: publish rate, period jitter, clock accuracy, latency.

    python bench/bench_sim_rig.py [--duration 30] [--rate 1000] [--wake-rates 1000 100]
                                  [--setpoints 50] [--no-floor] [--results FILE]

Run inside the install tree. Starts the installed ``sim_rig`` as its own
process (``real_time_factor`` 1, stamps on the wall clock), once for each
``wake_rate`` (1000 Hz: one sample a wake-up; 100 Hz: bursts of ten), and listens to
``/joint_states`` from this one, recording for every message the receipt
time (steady and system clock), the header stamp and what the middleware
reports (write and receive times, publication sequence number).

The rig's effort is the muscle torque -<J(theta), F>: it changes with every
sample while the joint moves, so a joint state reflects a new setpoint when
its effort differs from the torque the previous setpoint gives at that
sample's angle, not merely from the previous sample's effort. The latency
from a setpoint's publish to the first joint state that reflects it is
split at that joint state's DDS write in sim_rig (its source timestamp):
what sim_rig takes to answer, and what the way back to this process adds.

The floor (unless ``--no-floor``): the same setpoints, timed the same way,
against a bare echo in place of sim_rig: a node of its own process on
rclpy's EventsExecutor (as sim_rig's) with sim_rig's QoS, that answers each
setpoint at once with one joint state reflecting it. That round trip
(rclpy and DDS both ways, and this process's executor) is what any answer
costs here; sim_rig's latency over it is the wait for the sample grid and
the samples owed before the answer.

The figures are also written, with the machine and the date, to section
``sim_rig`` of the results file (``bench/results.json``, see
``bench/results.py``).
"""

import argparse
import os
import random
import signal
import subprocess
import sys
import time

from machine import (claim_own_domain, cpu_seconds, load_average, machine, machine_info,
                     other_cpu_seconds, process_cpu_seconds, utc_now)
from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.model import potential_slope
from musculo_ros.core.sim_schedule import wake_plan
from musculo_ros.nodes.topics import setpoint_message
from musculo_ros.tools.closed_loop import NodeProcess, ros_arguments
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from results import check_source_tree, DEFAULT_PATH, write_section
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

SETPOINTS = ([7.84, 7.03], [7.84, 6.5])
SETPOINT_COUNT = 50
SETPOINT_SPACING = 0.1  # s between setpoints, plus up to SETPOINT_PHASE
# A whole number of wake periods apart, the setpoints would all fall at one phase
# of sim_rig's wake-ups, and the latency would be that phase's: a spread over
# more than the longest wake period (10 ms at the default wake_rate) samples all.
SETPOINT_PHASE = 0.02  # s
SETPOINT_TIMEOUT = 2.0  # s to wait for a setpoint to show before calling it missed
EFFORT_TOLERANCE = 1e-12  # N m
DISCOVERY_TIMEOUT = 30.0  # s
DISCOVERY_MESSAGES = 10
# s the floor's two processes idle once matched, before its first setpoint: long
# enough for discovery's last exchanges (the first setpoint took 100 ms without it).
FLOOR_SETTLE = 2.0

# Columns of Recorder.records.
MONO, WALL, STAMP, SOURCE, RECEIVED, SEQUENCE, POSITION, EFFORT = range(8)
# The intervals reported: key in the results file, column; title in the table.
INTERVALS = (('header_stamps', STAMP), ('dds_write', SOURCE), ('dds_receive', RECEIVED),
             ('callback_receipt', MONO))
INTERVAL_TITLES = {'header_stamps': 'header stamps', 'dds_write': 'DDS write (source)',
                   'dds_receive': 'DDS receive', 'callback_receipt': 'callback receipt'}


class Recorder(Node):
    """Records every joint state with its receipt times; publishes setpoints."""

    def __init__(self):
        super().__init__('bench_sim_rig')
        self.records = []
        # Deep enough that a slow spin here never drops a sample before the callback.
        self.joint_states = self.create_subscription(JointState, 'joint_states',
                                                     self._on_joint_state, 1000)
        self.setpoints = self.create_publisher(Float64MultiArray, 'tension_setpoints', 10)
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)

    def _on_joint_state(self, message, info):
        mono, wall = time.monotonic_ns(), time.time_ns()
        stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        self.records.append((mono, wall, stamp, info['source_timestamp'],
                             info['received_timestamp'], info['publication_sequence_number'],
                             message.position[0], message.effort[0]))

    def spin_until(self, predicate, timeout, process):
        """Spin until ``predicate()`` holds; raise if ``timeout`` passes or ``process`` ends."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if process.process.poll() is not None:
                raise RuntimeError(f'{process.name} exited with status '
                                   f'{process.process.returncode}:\n{process.output()}')
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                raise TimeoutError(f'gave up after {timeout:g} s waiting for {process.name}')
            self.executor_.spin_once(timeout_sec=min(remaining, 0.01))

    def shutdown(self):
        """Destroy the executor and the node."""
        self.executor_.remove_node(self)
        self.executor_.shutdown()
        self.destroy_node()


def spread(values, scale):
    """Return ``(p50, p99, max)`` of ``values`` times ``scale``."""
    if len(values) == 0:
        return (float('nan'),) * 3
    values = np.asarray(values, dtype=float) * scale
    return float(np.percentile(values, 50)), float(np.percentile(values, 99)), float(values.max())


def timing(records, period):
    """Return the rate, jitter and clock figures of a run of consecutive records."""
    table = np.array([row[:SEQUENCE + 1] for row in records], dtype=np.int64)
    # Relative times in seconds, as floats only after subtracting the first value.
    rel = {column: (table[:, column] - table[0, column]) * 1e-9
           for column in (MONO, WALL, STAMP, SOURCE, RECEIVED)}
    count = len(records)
    stamp_span, mono_span = rel[STAMP][-1], rel[MONO][-1]
    intervals = {column: np.diff(rel[column]) for column in rel}
    # Offset of the stamp from the wall clock on receipt, in ms; median of a second each end.
    offset = (table[:, STAMP] - table[:, WALL]) * 1e-6
    source_offset = (table[:, STAMP] - table[:, SOURCE]) * 1e-6
    edge = max(1, min(count // 4, int(round(1.0 / period))))
    minutes = mono_span / 60.0
    sequence = table[:, SEQUENCE]
    return {
        'count': count,
        'published': int(sequence[-1] - sequence[0] + 1),
        'rate_stamps': (count - 1) / stamp_span,
        'rate_receipt': (count - 1) / mono_span,
        'intervals': intervals,
        'gaps': {column: int(np.sum(values > 2.0 * period))
                 for column, values in intervals.items()},
        'longest': {column: float(values.max()) for column, values in intervals.items()},
        'rtf': stamp_span / mono_span,
        'rtf_wall': stamp_span / rel[WALL][-1],
        'offset': (float(np.median(offset[:edge])), float(np.median(offset[-edge:]))),
        'source_offset': (float(np.median(source_offset[:edge])),
                          float(np.median(source_offset[-edge:]))),
        'minutes': minutes,
        'span': mono_span,
    }


def torque(geometry, theta, tensions):
    """Return the joint torque -<J(theta), F> the rig reports as effort, in N m."""
    return -float(potential_slope(geometry, theta, np.asarray(tensions, dtype=float)))


def reflects(geometry, record, tensions):
    """Return whether a record's effort matches the torque of ``tensions`` at its angle."""
    return abs(record[EFFORT] - torque(geometry, record[POSITION], tensions)) <= EFFORT_TOLERANCE


def measure_latency(recorder, process, geometry, count=SETPOINT_COUNT):
    """
    Publish the alternating setpoints and time each one until it shows.

    Returns one dict per setpoint: publish times and the first record that
    reflects it (its effort differs from the previous setpoint's torque at
    its angle), or ``None`` when none did within SETPOINT_TIMEOUT.
    """
    results = []
    previous = [0.0, 0.0]  # the rig is limp until first commanded
    phase = random.Random(19)  # the same spacings in every run
    for index in range(count):
        tensions = SETPOINTS[index % 2]
        first = len(recorder.records)
        mono, wall = time.monotonic_ns(), time.time_ns()
        recorder.setpoints.publish(setpoint_message(tensions))
        found = {'record': None, 'checked': first}

        def shown(previous=previous, found=found):
            records = recorder.records
            while found['record'] is None and found['checked'] < len(records):
                record = records[found['checked']]
                found['checked'] += 1
                if not reflects(geometry, record, previous):
                    found['record'] = record
            return found['record'] is not None

        try:
            recorder.spin_until(shown, SETPOINT_TIMEOUT, process)
        except TimeoutError:
            pass
        results.append({'mono': mono, 'wall': wall, 'first': first, 'tensions': tensions,
                        'previous': previous, 'record': found['record']})
        spacing_end = mono * 1e-9 + SETPOINT_SPACING + phase.uniform(0.0, SETPOINT_PHASE)
        recorder.spin_until(lambda: time.monotonic() >= spacing_end, SETPOINT_TIMEOUT, process)
        previous = tensions
    return results


def latency_figures(records, results, geometry):
    """
    Return latencies in s (callback, middleware, DDS write, naive) and a consistency count.

    DDS write: from the publish of a setpoint to sim_rig's write of the first
    joint state that reflects it (both on the system clock).
    """
    callback, middleware, written, naive = [], [], [], []
    for result in results:
        record = result['record']
        if record is not None:
            callback.append((record[MONO] - result['mono']) * 1e-9)
            middleware.append((record[RECEIVED] - result['wall']) * 1e-9)
            written.append((record[SOURCE] - result['wall']) * 1e-9)
        # The naive test: the first sample whose effort differs from the sample before.
        start = result['first']
        for k in range(max(start, 1), len(records)):
            if abs(records[k][EFFORT] - records[k - 1][EFFORT]) > EFFORT_TOLERANCE:
                naive.append((records[k][MONO] - result['mono']) * 1e-9)
                break
    # Every sample of the phase must carry the torque of the setpoint in force or the one
    # before: otherwise the effort model used above does not match the rig's.
    bounds = [r['first'] for r in results] + [len(records)]
    unexplained = 0
    for result, start, stop in zip(results, bounds, bounds[1:]):
        for record in records[start:stop]:
            if not (reflects(geometry, record, result['tensions'])
                    or reflects(geometry, record, result['previous'])):
                unexplained += 1
    return callback, middleware, written, naive, unexplained


def print_timing(title, figures, period, cpu):
    """Print the rate, jitter and clock figures of one phase."""
    expected = figures['span'] / period + 1
    print(f'{title}: {figures["count"]} joint states in {figures["span"]:.3f} s '
          f'(expected {expected:.0f}), publisher sequence span {figures["published"]}, '
          f'lost in transport {figures["published"] - figures["count"]}; '
          f'CPU in % of one core: sim_rig {100 * cpu[0]:.0f}, bench {100 * cpu[1]:.0f}')
    print(f'  rate by stamps       {figures["rate_stamps"]:10.2f} Hz')
    print(f'  rate by receipt      {figures["rate_receipt"]:10.2f} Hz')
    print(f'  {"interval (us)":<22}{"p50":>9}{"p99":>9}{"max":>10}'
          f'{"gaps>2T":>9}')
    for name, column in INTERVALS:
        p50, p99, top = spread(figures['intervals'][column], 1e6)
        name = INTERVAL_TITLES[name]
        print(f'  {name:<22}{p50:9.1f}{p99:9.1f}{top:10.1f}{figures["gaps"][column]:9d}')
    start, end = figures['offset']
    per_minute = (end - start) / figures['minutes']
    print(f'  real-time factor     {figures["rtf"]:.6f} (stamp span / steady receipt span), '
          f'{figures["rtf_wall"]:.6f} (/ system-clock receipt span)')
    print(f'  stamp - receipt      start {start:+.3f} ms, end {end:+.3f} ms, '
          f'drift {per_minute:+.4f} ms/min')
    start, end = figures['source_offset']
    print(f'  stamp - DDS write    start {start:+.3f} ms, end {end:+.3f} ms, '
          f'drift {(end - start) / figures["minutes"]:+.4f} ms/min')


def timing_section(figures, period, cpu):
    """
    Return the figures of one phase for the results file, units in the key names.

    ``cpu`` is the load of sim_rig, of this process and of all others, in
    cores.
    """
    intervals = {}
    for name, column in INTERVALS:
        p50, p99, top = spread(figures['intervals'][column], 1e6)
        intervals[name] = {'p50_us': p50, 'p99_us': p99, 'max_us': top,
                           'gaps_over_2_periods': figures['gaps'][column]}
    stamp_intervals = figures['intervals'][STAMP]
    start, end = figures['offset']
    source_start, source_end = figures['source_offset']
    return {
        'span_s': figures['span'],
        'joint_states_received': figures['count'],
        'joint_states_expected': int(round(figures['span'] / period)) + 1,
        'publisher_sequence_span': figures['published'],
        'lost_in_transport': figures['published'] - figures['count'],
        'rate_by_stamps_hz': figures['rate_stamps'],
        'rate_by_receipt_hz': figures['rate_receipt'],
        'stamp_interval_max_deviation_us': (
            float(np.max(np.abs(stamp_intervals - period))) * 1e6
            if len(stamp_intervals) else None),
        'intervals': intervals,
        'real_time_factor_steady_clock': figures['rtf'],
        'real_time_factor_system_clock': figures['rtf_wall'],
        'stamp_minus_receipt_start_ms': start,
        'stamp_minus_receipt_end_ms': end,
        'stamp_minus_receipt_drift_ms_per_min': (end - start) / figures['minutes'],
        'stamp_minus_dds_write_start_ms': source_start,
        'stamp_minus_dds_write_end_ms': source_end,
        'stamp_minus_dds_write_drift_ms_per_min': (source_end - source_start)
        / figures['minutes'],
        'cpu_sim_rig_percent_of_core': 100 * cpu[0],
        'cpu_bench_percent_of_core': 100 * cpu[1],
        # CPU time of the other processes meanwhile: was the machine quiet?
        'cpu_others_percent_of_core': 100 * cpu[2],
    }


def latency_section(results, callback, middleware, written, naive, unexplained):
    """Return the end-to-end latency figures for the results file."""
    section = {
        'setpoints': len(results),
        'setpoint_spacing_ms': SETPOINT_SPACING * 1e3,
        'setpoint_spacing_spread_ms': SETPOINT_PHASE * 1e3,
        'not_shown_within_timeout': sum(r['record'] is None for r in results),
        'timeout_s': SETPOINT_TIMEOUT,
        'samples_matching_neither_setpoint': unexplained,
    }
    for name, values in (('publish_to_callback', callback),
                         ('publish_to_dds_receive', middleware),
                         ('publish_to_dds_write', written),
                         ('naive_effort_change', naive)):
        p50, p99, top = spread(values, 1e3)
        section[name] = {'p50_ms': p50, 'p99_ms': p99, 'max_ms': top}
    return section


def print_latency(results, callback, middleware, written, naive, unexplained,
                  responder='sim_rig'):
    """Print the end-to-end latency figures; ``responder``: the node that answered."""
    missed = sum(r['record'] is None for r in results)
    print(f'end-to-end latency, {len(results)} setpoints {SETPOINTS[0]} <-> {SETPOINTS[1]} '
          f'every {SETPOINT_SPACING * 1e3:.0f} to {(SETPOINT_SPACING + SETPOINT_PHASE) * 1e3:.0f} '
          f'ms: {missed} not shown within '
          f'{SETPOINT_TIMEOUT:g} s; {unexplained} samples matching neither setpoint')
    print(f'  {"latency (ms)":<44}{"p50":>8}{"p99":>8}{"max":>8}')
    for name, values in (('publish -> callback of first reflecting', callback),
                         ('publish -> DDS receive of it (system clock)', middleware),
                         (f'publish -> its DDS write in {responder}', written),
                         ('naive: effort != previous sample (theta moves)', naive)):
        p50, p99, top = spread(values, 1e3)
        print(f'  {name:<44}{p50:8.3f}{p99:8.3f}{top:8.3f}')


# The bare echo: each setpoint answered at once, in its callback, by one joint state
# at angle 0 whose effort is the torque of the setpoint's tensions there (given
# by the bench, so that the echo computes nothing).
ECHO = """
import signal, sys
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions
from musculo_ros.nodes import topics
torques = {}
for item in sys.argv[1:]:
    first, second, torque = (float(value) for value in item.split(','))
    torques[(first, second)] = torque
stop = []
signal.signal(signal.SIGINT, lambda number, frame: stop.append(number))
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node('bench_sim_rig_echo', start_parameter_services=False)
publisher = topics.publisher(node, topics.JOINT_STATES)
refill = topics.JointStateRefill('joint1')
clock = node.get_clock()
def answer(message):
    now = clock.now().nanoseconds * 1e-9
    publisher.publish(refill.fill(now, 0.0, 0.0, torques[tuple(message.data)]))
topics.subscription(node, topics.TENSION_SETPOINTS, answer)
executor = EventsExecutor()
executor.add_node(node)
while not stop:
    executor.spin_once(timeout_sec=0.1)
executor.shutdown()
node.destroy_node()
rclpy.shutdown()
"""


class EchoProcess:
    """The bare echo as its own process, with what ``Recorder.spin_until`` asks of one."""

    name = 'the bare echo'

    def __init__(self, geometry):
        arguments = [f'{first!r},{second!r},{torque(geometry, 0.0, (first, second))!r}'
                     for first, second in SETPOINTS]
        self.process = subprocess.Popen([sys.executable, '-c', ECHO, *arguments],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                        text=True)

    def output(self):
        """Return what the echo printed to stderr (once it has exited)."""
        return self.process.stderr.read() if self.process.poll() is not None else ''

    def stop(self):
        """Stop the echo with SIGINT; return its exit status."""
        self.process.send_signal(signal.SIGINT)
        try:
            return self.process.wait(10.0)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()


def percentile_with_grid_wait(latencies, period, quantile=0.99):
    """
    Return the ``quantile`` of ``latencies`` each plus a wait uniform on [0, ``period``].

    What the floor's answers would take had each waited, as sim_rig's must, for
    the next sample of a grid of that period, the setpoint arriving at any
    phase of it: the quantile of the mixture, found by bisection.
    """
    values = np.asarray(latencies, dtype=float)

    def exceeding(x):  # P(latency + wait > x)
        return float(np.mean(np.clip(1.0 - (x - values) / period, 0.0, 1.0)))
    low, high = float(values.min()), float(values.max()) + period
    for _ in range(100):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if exceeding(middle) > 1.0 - quantile else (low, middle)
    return high


def run_floor(setpoints=SETPOINT_COUNT, period=None):
    """
    Time the setpoints against the bare echo; return the latency figures.

    With ``period`` (s, sim_rig's sample period), also the p99 the echo's
    answers would have had waiting for that grid.
    """
    geometry = config_from_parameters({}).geometry
    echo = EchoProcess(geometry)
    recorder = None
    try:
        rclpy.init()
        recorder = Recorder()
        # Both ways matched before the first setpoint: discovery loses what comes before.
        recorder.spin_until(lambda: recorder.setpoints.get_subscription_count() > 0
                            and recorder.joint_states.get_publisher_count() > 0,
                            DISCOVERY_TIMEOUT, echo)
        settled = time.monotonic() + FLOOR_SETTLE
        recorder.spin_until(lambda: time.monotonic() >= settled, FLOOR_SETTLE + 1.0, echo)
        ours = {os.getpid(), echo.process.pid}
        cpu_start, phase_start = cpu_seconds(echo.process.pid), time.monotonic()
        bench_start, snapshot = time.process_time(), process_cpu_seconds()
        results = measure_latency(recorder, echo, geometry, setpoints)
        phase = time.monotonic() - phase_start
        cpu = ((cpu_seconds(echo.process.pid) - cpu_start) / phase,
               (time.process_time() - bench_start) / phase,
               other_cpu_seconds(snapshot, process_cpu_seconds(), ours) / phase)
        figures = latency_figures(recorder.records, results, geometry)
    finally:
        if recorder is not None:
            recorder.shutdown()
        rclpy.try_shutdown()
        status = echo.stop()
    print("floor: a bare echo on rclpy's EventsExecutor answering each setpoint at once")
    print_latency(results, *figures, responder='the echo')
    section = latency_section(results, *figures)
    if period is not None and figures[0]:
        on_grid = percentile_with_grid_wait(figures[0], period)
        section['publish_to_callback_with_grid_wait_p99_ms'] = on_grid * 1e3
        print(f'  the same, each answer waiting for a {period * 1e3:g} ms grid: p99 '
              f'{on_grid * 1e3:.3f} ms')
    section.update({'cpu_echo_percent_of_core': 100 * cpu[0],
                    'cpu_bench_percent_of_core': 100 * cpu[1],
                    'cpu_others_percent_of_core': 100 * cpu[2],
                    'echo_exit_status': status})
    return section


def run_once(rate, wake_rate, duration, setpoints=SETPOINT_COUNT):
    """
    Start sim_rig at ``rate`` Hz waking ``wake_rate`` times a second; return its figures.

    Raises RuntimeError or TimeoutError when the node fails or stays silent.
    """
    period = 1.0 / rate
    geometry = config_from_parameters({}).geometry  # sim_rig runs on the defaults
    launched = time.monotonic_ns()
    process = NodeProcess('sim_rig', ros_arguments(rate=rate, real_time_factor=1.0,
                                                   wake_rate=wake_rate))
    recorder = None
    try:
        rclpy.init()
        recorder = Recorder()
        records = recorder.records
        recorder.spin_until(lambda: len(records) >= DISCOVERY_MESSAGES, DISCOVERY_TIMEOUT,
                            process)
        discovery = (records[0][MONO] - launched) * 1e-9
        ours = {os.getpid(), process.process.pid}
        start, cpu_start = len(records), cpu_seconds(process.process.pid)
        bench_start, snapshot = time.process_time(), process_cpu_seconds()
        end_time = time.monotonic() + duration
        recorder.spin_until(lambda: time.monotonic() >= end_time, duration + 10.0, process)
        steady = records[start:]
        cpu_steady = ((cpu_seconds(process.process.pid) - cpu_start) / duration,
                      (time.process_time() - bench_start) / duration,
                      other_cpu_seconds(snapshot, process_cpu_seconds(), ours) / duration)
        recorder.spin_until(lambda: recorder.setpoints.get_subscription_count() > 0,
                            DISCOVERY_TIMEOUT, process)
        start, cpu_start = len(records), cpu_seconds(process.process.pid)
        phase_start, bench_start = time.monotonic(), time.process_time()
        snapshot = process_cpu_seconds()
        results = measure_latency(recorder, process, geometry, setpoints)
        moving = records[start:]
        phase = time.monotonic() - phase_start
        cpu_moving = ((cpu_seconds(process.process.pid) - cpu_start) / phase,
                      (time.process_time() - bench_start) / phase,
                      other_cpu_seconds(snapshot, process_cpu_seconds(), ours) / phase)
        for result in results:
            result['first'] -= start
        figures = latency_figures(moving, results, geometry)
    finally:
        if recorder is not None:
            recorder.shutdown()
        rclpy.try_shutdown()
        status = process.stop()
    print(f'sim_rig at {rate:g} Hz, wake_rate {wake_rate:g} Hz, real-time factor 1, stamps '
          f'on the wall clock; first joint state {discovery:.2f} s after start')
    steady_figures, moving_figures = timing(steady, period), timing(moving, period)
    print_timing('steady (rig limp at rest)', steady_figures, period, cpu_steady)
    print_timing('while moving (latency phase)', moving_figures, period, cpu_moving)
    print_latency(results, *figures)
    print(f'sim_rig stopped with SIGINT, exit status {status}')
    return {
        'wake_rate_hz': wake_rate,
        'samples_per_wake_up': wake_plan(rate, 1.0, wake_rate)[0],
        'first_joint_state_after_start_s': discovery,
        'steady': timing_section(steady_figures, period, cpu_steady),
        'moving': timing_section(moving_figures, period, cpu_moving),
        'latency': latency_section(results, *figures),
        'sim_rig_exit_status': status,
    }


def main(argv=None):
    """Run the benchmark and print its figures; return the exit status."""
    claim_own_domain()  # before any node starts: they inherit it
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--duration', type=float, default=30.0,
                        help='seconds of joint states to record in each run (default 30)')
    parser.add_argument('--rate', type=float, default=1000.0,
                        help='sim_rig publish rate in Hz (default 1000)')
    parser.add_argument('--wake-rates', type=float, nargs='+', default=[1000.0, 100.0],
                        metavar='HZ', help="sim_rig's wake_rate of each run in Hz, one run "
                                           'each (default 1000 100)')
    parser.add_argument('--setpoints', type=int, default=SETPOINT_COUNT,
                        help=f'setpoints of the latency phase, {SETPOINT_SPACING * 1e3:g} to '
                             f'{(SETPOINT_SPACING + SETPOINT_PHASE) * 1e3:g} ms apart (default '
                             f'{SETPOINT_COUNT})')
    parser.add_argument('--no-floor', dest='floor', action='store_false',
                        help='skip the floor: the same setpoints against a bare echo')
    parser.add_argument('--results', default=DEFAULT_PATH,
                        help='results file to update (default bench/results.json)')
    args = parser.parse_args(argv)
    check_source_tree(args.results)
    section = {'machine': machine_info(), 'date': utc_now(),
               'load_average_at_start': load_average(),
               'settings': {'duration_s': args.duration, 'rate_hz': args.rate,
                            'wake_rates_hz': args.wake_rates, 'setpoints': args.setpoints,
                            'real_time_factor': 1.0, 'stamps': 'wall clock',
                            'subscribers': 1, 'transport': 'loopback DDS, another process',
                            'bench_executor': 'SingleThreadedExecutor',
                            'floor_executor': 'EventsExecutor'},
               'runs': {}}
    print(f'machine: {machine()}')
    for wake_rate in args.wake_rates:
        try:
            section['runs'][f'{wake_rate:g}'] = run_once(args.rate, wake_rate, args.duration,
                                                         args.setpoints)
        except (RuntimeError, TimeoutError) as error:
            print(f'bench_sim_rig: error: {error}', file=sys.stderr)
            return 1
    if args.floor:
        try:
            section['floor'] = run_floor(args.setpoints, 1.0 / args.rate)
        except (RuntimeError, TimeoutError) as error:
            print(f'bench_sim_rig: error: {error}', file=sys.stderr)
            return 1
    print(f'figures written to {write_section("sim_rig", section, args.results)} (sim_rig)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
