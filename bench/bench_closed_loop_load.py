"""
Measure the CPU load the closed loop puts on this machine, per process.

    python bench/bench_closed_loop_load.py [--duration 15] [--settle 3]
                                           [--config a b c] [--results FILE]

Run inside the install tree (``make bench`` does). For each configuration
it starts, as separate processes and as the demo does (see
:func:`musculo_ros.tools.closed_loop.run_case`), the installed ``sim_rig``
(``publish_clock`` true, real-time factor R, ``rate`` H Hz of simulated
time), ``stability_monitor`` and, once the monitor watches the limp rig,
``commander`` (both on ``use_sim_time``), all with the demo's geometry
``config/paper_rig_stable.yaml``. After ``--settle`` wall seconds it
reads each process's CPU time (utime + stime in ``/proc/<pid>/stat``) at
the start and end of a window of ``--duration`` wall seconds, and gives
the load in % of one core per node and in total, and that of all other
processes over the same window (was the machine quiet?). This process
plays the demo's observer (the same :class:`Observer`, subscribed to the
same topics); its load is given too, apart from the nodes'. It counts the
joint states and /clock messages that arrived per wall second in the
window and checks that their stamps lie on the grid k / H of simulated
time with none missing. The nodes are stopped with SIGINT and their exit
statuses given.

Configurations:

a. R 5, H 100, ``clock_rate`` at its default (100 Hz): the demo now,
   500 joint states and at most 100 /clock a wall second;
b. R 10, H 100, ``clock_rate`` 1000: close to the old demo, 1000 joint
   states and up to 1000 /clock a wall second;
c. R 5, H 200, ``clock_rate`` 1000: what the old tests used.

Unless set, ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is LOCALHOST and
``ROS_DOMAIN_ID`` a random domain in 1..100. The figures are also written,
with the machine and the date, to section ``closed_loop_load`` of the
results file (``bench/results.json``, see ``bench/results.py``).
"""

import argparse
import math
import os
import random
import re
import sys
import time

from ament_index_python.packages import get_package_share_directory
from machine import (claim_own_domain, cpu_seconds, load_average, machine, machine_info,
                     other_cpu_seconds, process_cpu_seconds, utc_now)
from musculo_ros.core.node_parameters import JOINT_NAME, SIM_RIG_PARAMETERS
from musculo_ros.tools.closed_loop import (Interrupted, new_session, NodeProcess, Observer,
                                           ros_arguments)
import rclpy
from results import check_source_tree, DEFAULT_PATH, write_section

# label: (what it is, real-time factor, rate Hz, clock_rate Hz or None for the default)
CONFIGURATIONS = {
    'a': ('the demo now', 5.0, 100.0, None),
    'b': ('close to the old demo', 10.0, 100.0, 1000.0),
    'c': ('the old tests', 5.0, 200.0, 1000.0),
}
NODES = ('sim_rig', 'stability_monitor', 'commander')
CASE = 'paper_rig_stable'
START_TIMEOUT = 60.0  # wall s for the monitor to watch the rig
DRAIN = 0.5  # wall s spent taking in what is left after the nodes stop
GRID_TOLERANCE = 1e-6  # periods a stamp may lie off the grid k / H (ns rounding)
_HELD_BACK = re.compile(r'held back by ([0-9.]+) s so far')
_CLOCK_RATE = next(spec.default for spec in SIM_RIG_PARAMETERS if spec.name == 'clock_rate')


class CountingObserver(Observer):
    """The demo's observer, also counting the /clock messages it receives."""

    def reset(self, session=None, joint_name=JOINT_NAME.default):
        """Forget what was seen, the /clock count included (see :meth:`Observer.reset`)."""
        super().reset(session, joint_name)
        self.clocks = 0

    def _on_clock(self, message):
        self.clocks += 1
        super()._on_clock(message)


def stamp_check(stamps, rate):
    """
    Return how the stamps ``stamps`` (s) keep to the grid k / ``rate`` of simulated time.

    ``gaps`` counts the places where samples are missing between two
    consecutive stamps (``missing`` how many in all), ``out_of_order`` the
    stamps not after the one before, ``off_grid`` those not on the grid.
    """
    result = {'stamps': len(stamps), 'gaps': 0, 'missing': 0, 'out_of_order': 0,
              'off_grid': 0}
    previous = None
    for stamp in stamps:
        position = stamp * rate
        index = round(position)
        if abs(position - index) > GRID_TOLERANCE:
            result['off_grid'] += 1
        if previous is not None:
            step = index - previous
            if step > 1:
                result['gaps'] += 1
                result['missing'] += step - 1
            elif step < 1:
                result['out_of_order'] += 1
        previous = index
    return result


def _number(text):
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def processes_ended(processes):
    """Return a test that holds once any of ``processes`` has exited."""
    return lambda: any(p.process.poll() is not None for p in processes)


def describe_exit(processes):
    """Return a message naming the processes that exited, with the end of their logs."""
    lines = []
    for process in processes:
        if process.process.poll() is not None:
            tail = '\n'.join(process.output().splitlines()[-10:])
            lines.append(f'{process.name} exited with status {process.process.returncode}:'
                         f'\n{tail}')
    return '\n'.join(lines) or 'a node exited'


def description(label):
    """Return what configuration ``label`` is, as the start of its figures."""
    title, rtf, rate, clock_rate = CONFIGURATIONS[label]
    return {
        'configuration': title, 'real_time_factor': rtf, 'rate_hz': rate,
        'clock_rate_hz': _CLOCK_RATE if clock_rate is None else clock_rate,
        'clock_rate_set': clock_rate is not None,
        'joint_states_expected_per_wall_s': rtf * rate,
    }


def measure(observer, params_file, label, duration, settle):
    """Run configuration ``label`` of the closed loop and return its figures."""
    _, rtf, rate, clock_rate = CONFIGURATIONS[label]
    session = new_session(f'load-{label}')
    observer.reset(session)
    sim_parameters = {'publish_clock': True, 'real_time_factor': rtf, 'rate': rate}
    if clock_rate is not None:
        sim_parameters['clock_rate'] = clock_rate
    figures = description(label)
    processes = [
        NodeProcess('sim_rig', ros_arguments(params_file, **sim_parameters)),
        NodeProcess('stability_monitor', ros_arguments(params_file, use_sim_time=True,
                                                       session=session)),
    ]
    ended = processes_ended(processes)
    try:
        watching = observer.spin_until(lambda: observer.status is not None
                                       and observer.status['theta'] != 'nan',
                                       START_TIMEOUT, ended)
        if not watching:
            raise TimeoutError(f'the monitor did not watch the rig within {START_TIMEOUT:g} s')
        processes.append(NodeProcess('commander', ros_arguments(params_file,
                                                                use_sim_time=True)))
        observer.spin_until(lambda: False, settle, ended)
        # The window: CPU time of every process, and what arrived here, at both ends.
        pids = {p.name: p.process.pid for p in processes}
        pids['observer'] = os.getpid()
        first = len(observer.trajectory)
        counts = (observer.joint_states, observer.clocks, observer.setpoints)
        cpu = {name: cpu_seconds(pid) for name, pid in pids.items()}
        snapshot, start = process_cpu_seconds(), time.monotonic()
        observer.spin_until(lambda: False, duration, ended)
        cpu = {name: cpu_seconds(pid) - cpu[name] for name, pid in pids.items()}
        span = time.monotonic() - start
        others = other_cpu_seconds(snapshot, process_cpu_seconds(), set(pids.values()))
        counts = [end - begin for begin, end in
                  zip(counts, (observer.joint_states, observer.clocks, observer.setpoints))]
        last = len(observer.trajectory)
        publishers = observer.count_publishers('/joint_states')
    except Interrupted:
        raise RuntimeError(describe_exit(processes)) from None
    finally:
        exit_codes = {p.name: p.stop() for p in processes}
        hung = [p.name for p in processes if p.hung]
        observer.spin_until(lambda: False, DRAIN)
    held_back = _HELD_BACK.findall(processes[0].output())
    status = observer.status or {}
    # The sample received just before the window too, so that a gap at its start shows.
    stamps = [sample[0] for sample in observer.trajectory[max(first - 1, 0):last]]
    load = {name: 100.0 * seconds / span for name, seconds in cpu.items()}
    nodes_total = sum(load[name] for name in NODES)
    simulated = (stamps[-1] - stamps[0]) / span if len(stamps) > 1 else math.nan
    figures.update({
        'window_s': span,
        'cpu_percent_of_core': {**{name: load[name] for name in NODES},
                                'nodes_total': nodes_total,
                                'observer': load['observer'],
                                'total_with_observer': nodes_total + load['observer'],
                                'other_processes': 100.0 * others / span},
        'percent_of_machine': {
            'nodes_total': nodes_total / len(os.sched_getaffinity(0)),
            'total_with_observer': (nodes_total + load['observer'])
            / len(os.sched_getaffinity(0))},
        'joint_states_per_wall_s': counts[0] / span,
        'clock_per_wall_s': counts[1] / span,
        'setpoints_per_wall_s': counts[2] / span,
        'simulated_s_per_wall_s': simulated,
        'joint_state_publishers': publishers,
        'stamps': stamp_check(stamps, rate),
        'malformed_messages': observer.malformed,
        'monitor_state_at_end': observer.state(),
        'monitor_settling_time_s': _number(status.get('settling_time')),
        'monitor_settling_from': status.get('settling_from'),
        # sim_rig logs how far it fell behind at most every 5 s: the last figure it gave.
        'sim_rig_held_back_s': float(held_back[-1]) if held_back else 0.0,
        'exit_codes': exit_codes,
        'hung': hung,
    })
    return figures


def print_table(runs, duration, settle, params_file):
    """Print the figures of every configuration as a table."""
    print(f'machine: {machine()}')
    print(f'closed loop of {os.path.basename(params_file)} on /clock, CPU over {duration:g} '
          f'wall s after {settle:g} s settle-in, in % of one core')
    print(f'  {"config":<31}{"js/s":>7}{"clk/s":>7}{"sim_rig":>8}{"monitor":>8}'
          f'{"cmdr":>6}{"nodes":>7}{"observer":>9}{"others":>7}  stamps')
    for label, run in runs.items():
        name = (f'{label} R {run["real_time_factor"]:g}, H {run["rate_hz"]:g}, '
                f'/clock<={run["clock_rate_hz"]:g}')
        if 'error' in run:
            print(f'  {name:<31}failed: {run["error"].splitlines()[0]}')
            continue
        load, stamps = run['cpu_percent_of_core'], run['stamps']
        grid = ('on the grid, none missing' if not (stamps['gaps'] or stamps['out_of_order']
                                                    or stamps['off_grid'])
                else f'{stamps["gaps"]} gaps ({stamps["missing"]} missing), '
                     f'{stamps["out_of_order"]} out of order, {stamps["off_grid"]} off grid')
        print(f'  {name:<31}{run["joint_states_per_wall_s"]:7.1f}{run["clock_per_wall_s"]:7.1f}'
              f'{load["sim_rig"]:8.1f}{load["stability_monitor"]:8.1f}'
              f'{load["commander"]:6.1f}{load["nodes_total"]:7.1f}{load["observer"]:9.1f}'
              f'{load["other_processes"]:7.1f}  {grid}')
    for label, run in runs.items():
        if 'error' in run:
            continue
        codes = ', '.join(f'{name} {code}' for name, code in run['exit_codes'].items())
        print(f'  {label}: {run["simulated_s_per_wall_s"]:.3f} simulated s per wall s, '
              f'sim_rig held back {run["sim_rig_held_back_s"]:g} s, '
              f'{run["setpoints_per_wall_s"]:.0f} setpoints/s, monitor '
              f'{run["monitor_state_at_end"]} (settling {run["monitor_settling_time_s"]} s from '
              f'{run["monitor_settling_from"]}), {run["joint_state_publishers"]} joint state '
              f'publisher(s); stopped with SIGINT: {codes}'
              + (f'; hung: {", ".join(run["hung"])}' if run['hung'] else ''))


def main(argv=None):
    """Run the benchmark, print its figures and write them; return the exit status."""
    claim_own_domain()  # before any node starts: they inherit it
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--duration', type=float, default=15.0,
                        help='wall seconds of the measurement window (default 15)')
    parser.add_argument('--settle', type=float, default=3.0,
                        help='wall seconds from the commander start to the window (default 3)')
    parser.add_argument('--config', nargs='+', choices=sorted(CONFIGURATIONS),
                        default=sorted(CONFIGURATIONS),
                        help='configurations to run (default: all)')
    parser.add_argument('--results', default=DEFAULT_PATH,
                        help='results file to update (default bench/results.json)')
    args = parser.parse_args(argv)
    check_source_tree(args.results)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 100)))
    params_file = os.path.join(get_package_share_directory('musculo_ros'), 'config',
                               f'{CASE}.yaml')
    section = {'machine': machine_info(), 'date': utc_now(),
               'load_average_at_start': load_average(),
               'settings': {'duration_s': args.duration, 'settle_s': args.settle,
                            'params_file': f'config/{CASE}.yaml',
                            'ros_domain_id': int(os.environ['ROS_DOMAIN_ID']),
                            'discovery_range': os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']},
               'configurations': {}}
    print(f'closed loop over DDS: domain {os.environ["ROS_DOMAIN_ID"]}, '
          f'{os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]}', flush=True)
    runs = section['configurations']
    failed = False
    rclpy.init()
    observer = CountingObserver()
    try:
        for label in args.config:
            try:
                runs[label] = measure(observer, params_file, label, args.duration, args.settle)
            except (RuntimeError, TimeoutError) as error:
                print(f'bench_closed_loop_load: configuration {label}: error: {error}',
                      file=sys.stderr)
                runs[label] = {**description(label), 'error': str(error)}
                failed = True
    finally:
        observer.destroy_node()
        rclpy.try_shutdown()
    print_table(runs, args.duration, args.settle, params_file)
    print(f'figures written to {write_section("closed_loop_load", section, args.results)} '
          '(closed_loop_load)')
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
