"""
``closed_loop_demo``: the paper's four cases in closed loop, over DDS, on /clock.

    ros2 run musculo_ros closed_loop_demo [--real-time-factor 10] [CASE.yaml ...]

For each case it starts the installed ``sim_rig`` (publishing /clock,
faster than real time), ``commander`` and ``stability_monitor`` as separate
processes, waits for the monitor's verdict and prints the final state,
the settling time or the end angle, and whether observation and theory
agree. Unless told otherwise it keeps DDS on this machine and in a
domain of its own.
"""

import argparse
import math
import os
import pathlib
import random
import sys

from ament_index_python.packages import get_package_share_directory

CASES = ('paper_sim_stable', 'paper_sim_unstable', 'paper_rig_stable', 'paper_rig_unstable')


def build_parser():
    parser = argparse.ArgumentParser(prog='closed_loop_demo', description=__doc__.split('\n')[1])
    parser.add_argument('cases', nargs='*', help='parameter files (default: the paper cases)')
    parser.add_argument('--real-time-factor', type=float, default=10.0)
    parser.add_argument('--rate', type=float, default=100.0,
                        help='sim_rig joint state rate in Hz of simulated time')
    parser.add_argument('--timeout', type=float, default=60.0,
                        help='wall-clock seconds to wait for a verdict per case')
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 100)))
    # Imported only now: rclpy reads the DDS environment when it loads.
    import rclpy
    from musculo_ros.closed_loop import Observer, run_case
    share = pathlib.Path(get_package_share_directory('musculo_ros')) / 'config'
    cases = args.cases or [str(share / f'{name}.yaml') for name in CASES]
    print(f'closed loop over DDS: domain {os.environ["ROS_DOMAIN_ID"]}, '
          f'{os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]}, real-time factor '
          f'{args.real_time_factor:g}, joint states at {args.rate:g} Hz (simulated time)')
    rclpy.init()
    observer = Observer()
    failures = 0
    try:
        for case in cases:
            result = run_case(observer, case, args.real_time_factor, args.rate, args.timeout)
            print(format_result(pathlib.Path(case).stem, result))
            failures += not result['finished'] or result.get('consistent') != 'true' \
                or any(code != 0 for code in result['exit_codes'])
    except KeyboardInterrupt:
        return 130
    finally:
        observer.destroy_node()
        rclpy.try_shutdown()
    print('all cases behaved as the theory predicts' if not failures
          else f'{failures} case(s) did not finish as predicted')
    return 1 if failures else 0


def format_result(name, result):
    """Return the lines printed for one case."""
    state = result.get('state', 'no diagnostics')
    lines = [f'{name}:']
    if state == 'converged':
        outcome = (f'converged to theta_d = {float(result["theta_d"]):.6f} rad after '
                   f'{float(result["settling_time"]):.3f} s (simulated, from the '
                   f'{result.get("settling_from", "?")})')
    else:
        outcome = f'{state}, ending at theta = {float(result.get("theta", "nan")):+.6f} rad' \
            + (f' ({result["resting_place"]})' if result.get('resting_place', 'none') != 'none'
               else '')
    lines.append(f'  monitor      {outcome}')
    lines.append(f'  theory       thm:sc holds: {result.get("theorem_holds", "?")}; exact: '
                 f'{result.get("exact_verdict", "?")} (P\'\' = {result.get("stiffness", "?")} '
                 'N m/rad)')
    lines.append(f'  consistent   {result.get("consistent", "?")}'
                 + ('' if result['finished'] else '  (no verdict before the timeout)'))
    sim = result.get('sim_time')
    lines.append(f'  took         {result["wall_time"]:.1f} s wall'
                 + ('' if sim is None or math.isnan(sim) else f', {sim:.1f} s simulated')
                 + f'; node exit codes {result["exit_codes"]}')
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
