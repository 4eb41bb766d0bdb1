"""
Load ``rig_view`` with 1 kHz joint states: its CPU, and the marker rate it keeps to.

    python bench/bench_rig_view.py [--duration 30] [--rate 1000] [--foxglove] [--no-floor]
                                   [--results FILE]

Run inside the install tree. The installed ``rig_view`` (default
``view_rate`` 30 Hz; with ``--foxglove`` its Foxglove server too, on a
free port) is started as ``ros2 run`` would start it; this process
publishes ``--rate`` joint states a second (paced on
``time.perf_counter``, in bursts of ten, through the wire contract),
a setpoint and a theta_d, and counts the MarkerArrays on
``/rig_markers``. Once the first array has come, the view's CPU
(utime + stime of all its threads, ``/proc/<pid>/stat``) is taken over
``--duration`` wall seconds, with the arrays received and the span of
their stamps (the view's own clock), and the CPU of every other process
of the machine meanwhile (how quiet it was). The issue asks for at most 10 % of
a core.

Unless ``--no-floor``, rclpy's floor for a callback a joint state runs
beside the view on the same joint states, in the same window: two bare
subscribers of ``/joint_states``, each a process of its own on the view's
executor (rclpy's EventsExecutor) with the wire contract's QoS and a
callback that only counts. One takes rclpy messages, as any Python node of
the package does; the other takes them serialized. Their CPU, taken as the
view's, is what rclpy and the middleware cost a node that has a callback
for each: the view has none (it takes what is queued at each drawing,
serialized), and its CPU minus the serialized subscriber's says what that
saves against what the drawing costs. Unless set,
``ROS_AUTOMATIC_DISCOVERY_RANGE`` is LOCALHOST and the domain one of this
machine's free ones. The figures are also written,
with the machine and the date, to section ``rig_view`` of the results
file (``bench/results.json``, see ``bench/results.py``); with ``--foxglove``
to section ``rig_view_foxglove``.
"""

import argparse
import math
import os
import signal
import socket
import subprocess
import sys
import time

from machine import (claim_own_domain, cpu_seconds, load_average, machine_info,
                     other_cpu_seconds, process_cpu_seconds, utc_now)
from results import check_source_tree, DEFAULT_PATH, write_section

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def _free_port():
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


# A bare subscriber of /joint_states, rclpy's floor for a callback a joint state:
# argv[1] 'message' or 'serialized' (raw). It prints how many joint states it took
# when stopped (SIGINT).
FLOOR = """
import sys
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from musculo_ros.nodes import topics
rclpy.init()
node = rclpy.create_node('bench_rig_view_floor', start_parameter_services=False)
message_type, qos = topics.contract(topics.JOINT_STATES)
taken = [0]
def count(message):
    taken[0] += 1
node.create_subscription(message_type, topics.JOINT_STATES, count, qos,
                         raw=sys.argv[1] == 'serialized')
executor = EventsExecutor()
executor.add_node(node)
try:
    while True:
        executor.spin_once(timeout_sec=0.1)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
print(taken[0], flush=True)
"""
FLOORS = ('message', 'serialized')


def start_floors():
    """Start the bare subscribers (a callback a joint state); return {kind: process}."""
    return {kind: subprocess.Popen([sys.executable, '-c', FLOOR, kind],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for kind in FLOORS}


def stop_floors(floors):
    """Stop the bare subscribers; return {kind: joint states taken, or None}."""
    taken = {}
    for kind, process in floors.items():
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
        try:
            out, _ = process.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            process.kill()
            out, _ = process.communicate()
        lines = out.split()
        taken[kind] = int(lines[-1]) if process.returncode == 0 and lines else None
    return taken


def measure(duration, rate, foxglove, floor=True):
    """Run the view under load, and unless not ``floor`` rclpy's floor beside it."""
    import rclpy
    from musculo_ros.nodes import topics
    from musculo_ros.nodes.rig_view import MARKERS_QOS, RIG_MARKERS
    from musculo_ros.tools.closed_loop import NodeProcess, ros_arguments
    from visualization_msgs.msg import MarkerArray

    options = {'foxglove': True, 'foxglove_port': _free_port()} if foxglove else {}
    view = NodeProcess('rig_view', ros_arguments(**options))
    floors = start_floors() if floor else {}
    rclpy.init()
    node = rclpy.create_node('bench_rig_view')
    arrays = []
    node.create_subscription(MarkerArray, RIG_MARKERS,
                             lambda a: arrays.append(a.markers[-1].header.stamp), MARKERS_QOS)
    joint_states = topics.publisher(node, topics.JOINT_STATES)
    refill = topics.JointStateRefill('joint1', with_effort=False)
    try:
        deadline = time.monotonic() + 60.0
        # Every subscriber matched (the view, and the floors), and the view drawing.
        starting = 0  # joint states sent before the window
        while ((not arrays or joint_states.get_subscription_count() < 1 + len(floors))
               and time.monotonic() < deadline):
            joint_states.publish(refill.fill(0.0, 0.1, 0.0))
            starting += 1
            rclpy.spin_once(node, timeout_sec=0.05)
        if not arrays:
            raise SystemExit(f'bench: error: rig_view sent no markers\n{view.output()}')
        if joint_states.get_subscription_count() < 1 + len(floors):
            raise SystemExit('bench: error: the floor subscribers did not match within 60 s')
        topics.publisher(node, topics.THETA_D).publish(topics.theta_d_message(0.2618))
        topics.publisher(node, topics.TENSION_SETPOINTS).publish(
            topics.setpoint_message((7.84, 5.0)))
        del arrays[:]
        sent, start = 0, time.perf_counter()
        cpu_start, load_start = cpu_seconds(view.process.pid), load_average()
        floors_start = {kind: cpu_seconds(p.pid) for kind, p in floors.items()}
        everyone_start = process_cpu_seconds()
        while True:
            now = time.perf_counter() - start
            if now >= duration:
                break
            due = int(now * rate)
            while sent < due:
                t = sent / rate
                joint_states.publish(refill.fill(t, 0.5 * math.sin(2.0 * t), 1.0))
                sent += 1
            rclpy.spin_once(node, timeout_sec=min(10.0 / rate, 0.01))
        cpu = cpu_seconds(view.process.pid) - cpu_start
        floors_cpu = {kind: cpu_seconds(p.pid) - floors_start[kind] for kind, p in floors.items()}
        wall = time.perf_counter() - start
        others = other_cpu_seconds(everyone_start, process_cpu_seconds(),
                                   {view.process.pid, os.getpid()}
                                   | {p.pid for p in floors.values()})
        for _ in range(20):
            rclpy.spin_once(node, timeout_sec=0.01)
        stamps = [s.sec + 1e-9 * s.nanosec for s in arrays]
    finally:
        code = view.stop(signal.SIGINT, 30.0)
        taken = stop_floors(floors)
        node.destroy_node()
        rclpy.shutdown()
    span = stamps[-1] - stamps[0] if len(stamps) > 1 else math.nan
    figures = {
        'joint_states_sent': sent,
        'joint_state_rate_hz': sent / wall,
        'marker_arrays_received': len(stamps),
        'marker_rate_by_stamps_hz': (len(stamps) - 1) / span if span > 0 else math.nan,
        'cpu_seconds': cpu,
        'wall_seconds': wall,
        'cpu_percent_of_core': 100.0 * cpu / wall,
        # Every other process of the machine meanwhile: how quiet it was.
        'cpu_others_percent_of_core': 100.0 * others / wall,
        'load_average_before': load_start,
        'load_average_after': load_average(),
        'view_exit_status': code,
    }
    if floors:
        # Taken over the whole run (the start-up's joint states too): that they
        # took them all, not a count of the window.
        figures['rclpy_floor'] = {
            kind: {'cpu_percent_of_core': 100.0 * floors_cpu[kind] / wall,
                   'joint_states_taken_in_all': taken[kind]}
            for kind in floors}
        figures['joint_states_sent_in_all'] = starting + sent
        figures['cpu_over_serialized_floor_percent_of_core'] = (
            figures['cpu_percent_of_core']
            - figures['rclpy_floor']['serialized']['cpu_percent_of_core'])
    return figures


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--duration', type=float, default=30.0,
                        help='wall seconds of load (default 30)')
    parser.add_argument('--rate', type=float, default=1000.0,
                        help='joint states a second (default 1000)')
    parser.add_argument('--foxglove', action='store_true',
                        help="also run the view's Foxglove server")
    parser.add_argument('--floor', action=argparse.BooleanOptionalAction, default=True,
                        help="run rclpy's floor beside the view: two bare subscribers of the "
                             'same joint states (default: on)')
    parser.add_argument('--results', default=DEFAULT_PATH,
                        help='results file to write (default bench/results.json)')
    args = parser.parse_args(argv)
    check_source_tree(args.results)
    domain = claim_own_domain()
    section = {'machine': machine_info(), 'date': utc_now(),
               'settings': {'duration_s': args.duration, 'joint_state_rate_hz': args.rate,
                            'view_rate_hz': 30.0, 'foxglove': args.foxglove,
                            'floor': args.floor,
                            'ros_domain_id': domain}}
    section.update(measure(args.duration, args.rate, args.foxglove, args.floor))
    for key, value in section.items():
        if key not in ('machine', 'settings'):
            print(f'{key}: {value}')
    name = 'rig_view_foxglove' if args.foxglove else 'rig_view'
    print(f'figures written to {write_section(name, section, args.results)} ({name})')


if __name__ == '__main__':
    main()
