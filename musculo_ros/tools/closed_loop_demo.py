"""
``closed_loop_demo``: the paper's four cases in closed loop, over DDS, on /clock.

    ros2 run musculo_ros closed_loop_demo [--real-time-factor 5] [--bags DIR] [CASE.yaml ...]

For each case it starts the installed ``sim_rig`` (publishing /clock,
faster than real time), ``commander`` and ``stability_monitor`` as separate
processes, waits for the verdict of that case's own monitor and prints
the final state, the settling time or the end angle, and whether
observation and theory agree. With ``--bags DIR`` the ``recorder``
records every case into the rosbag2 bag ``DIR/<case>``, and the demo ends
by analysing each bag (``analyze_bag``): a table of what was measured,
how far the model is from the recording, and the figures written into
``DIR/<case>-figures``. Unless told otherwise it keeps DDS on this
machine and in a domain of its own. Exit status: 0 when every case
behaved as the theory predicts, 1 when one did not, 2 on bad input (one
line naming it, before anything starts), 130 or 143 when stopped by
SIGINT or SIGTERM (the nodes are stopped first).
"""

import math
import os
import pathlib
import signal
import sys

from ament_index_python.packages import get_package_share_directory
from musculo_ros.core.config import config_from_file, out_of_range_text
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import SIM_RIG_PARAMETERS, SPECS
from musculo_ros.tools.arguments import OneLineParser

CASES = ('paper_sim_stable', 'paper_sim_unstable', 'paper_rig_stable', 'paper_rig_unstable')
_SPECS = {spec.name: spec for spec in SIM_RIG_PARAMETERS}
# Where rig_view serves the view by default (its foxglove_host and foxglove_port):
# the Foxglove app's default WebSocket address.
VIEW_HOST = SPECS['foxglove_host'].default
VIEW_PORT = SPECS['foxglove_port'].default


def build_parser():
    parser = OneLineParser(prog='closed_loop_demo', description=__doc__.split('\n')[1])
    parser.add_argument('cases', nargs='*', help='parameter files (default: the paper cases)')
    parser.add_argument('--real-time-factor', type=float, default=5.0,
                        help='simulated seconds per wall second (default 5)')
    parser.add_argument('--rate', type=float, default=100.0,
                        help='sim_rig joint state rate in Hz of simulated time (default 100)')
    parser.add_argument('--timeout', type=float, default=60.0,
                        help='wall-clock seconds to wait for a verdict per case (default 60)')
    parser.add_argument('--bags', metavar='DIR', default=None,
                        help='record each case into the bag DIR/<case> and analyse it '
                             '(DIR must not hold bags of those names)')
    parser.add_argument('--view', nargs='?', type=int, const=VIEW_PORT, default=None,
                        metavar='PORT',
                        help='run rig_view with each case and serve it to the Foxglove app on '
                             f'ws://{VIEW_HOST}:PORT (default {VIEW_PORT})')
    return parser


def check_arguments(args):
    """Raise :class:`InvalidParameter` naming the first bad argument or case file."""
    for option, spec_name in (('--real-time-factor', 'real_time_factor'), ('--rate', 'rate')):
        value, spec = getattr(args, option[2:].replace('-', '_')), _SPECS[spec_name]
        if not (math.isfinite(value) and spec.minimum <= value <= spec.maximum):
            raise InvalidParameter(option, f'{out_of_range_text(spec)}, got {value:g}')
    if args.view is not None and not 1 <= args.view <= 65535:
        raise InvalidParameter('--view', f'must be a TCP port in [1, 65535], got {args.view}')
    if not (math.isfinite(args.timeout) and args.timeout > 0.0):
        raise InvalidParameter('--timeout', f'must be a positive number of seconds, got '
                                            f'{args.timeout:g}')
    for case in args.cases:
        config_from_file(case)  # strict: every rig group given, no unknown name
    if args.bags is not None:
        bags = pathlib.Path(args.bags)
        if bags.exists() and not bags.is_dir():
            raise InvalidParameter('--bags', f'{bags} is not a directory')
        for case in args.cases:
            if (bags / pathlib.Path(case).stem).exists():
                raise InvalidParameter('--bags', f'{bags / pathlib.Path(case).stem} exists; '
                                                 'a bag is never overwritten')


class _StopRequest:
    """SIGINT or SIGTERM, noted so that the nodes can be stopped before exiting."""

    def __init__(self):
        self.signal = None
        for number in (signal.SIGINT, signal.SIGTERM):
            signal.signal(number, self._note)

    def _note(self, number, _frame):
        self.signal = number

    def __call__(self):
        return self.signal is not None


def main(argv=None):
    args = build_parser().parse_args(argv)
    share = pathlib.Path(get_package_share_directory('musculo_ros')) / 'config'
    args.cases = args.cases or [str(share / f'{name}.yaml') for name in CASES]
    try:
        check_arguments(args)
    except InvalidParameter as error:
        print(f'closed_loop_demo: error: {error}', file=sys.stderr)
        return 2
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if 'ROS_DOMAIN_ID' not in os.environ:
        from musculo_ros.tools.domains import claim_domain
        os.environ['ROS_DOMAIN_ID'] = str(claim_domain())
    stop = _StopRequest()
    # Imported only now: rclpy reads the DDS environment when it loads.
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from musculo_ros.tools.closed_loop import Interrupted, Observer, run_case
    print(f'closed loop over DDS: domain {os.environ["ROS_DOMAIN_ID"]}, '
          f'{os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]}, real-time factor '
          f'{args.real_time_factor:g}, joint states at {args.rate:g} Hz (simulated time)',
          flush=True)
    bags = None if args.bags is None else pathlib.Path(args.bags)
    if bags is not None:
        bags.mkdir(parents=True, exist_ok=True)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    observer = Observer()
    failures = 0
    try:
        for case in args.cases:
            if stop():
                raise Interrupted()
            record = None if bags is None else bags / pathlib.Path(case).stem
            # The view of each case draws that case's geometry: one rig_view per case.
            view = None if args.view is None else start_view(case, args.view)
            try:
                result = run_case(observer, case, args.real_time_factor, args.rate,
                                  args.timeout, interrupted=stop, record=record)
            finally:
                if view is not None and view.stop() != 0:
                    print(f'{pathlib.Path(case).stem}: rig_view ended with status '
                          f'{view.process.returncode} (log {view.log_path})', flush=True)
            print(format_result(pathlib.Path(case).stem, result), flush=True)
            failures += not passed(result)
    except Interrupted:
        print(f'stopped by {signal.Signals(stop.signal).name}; nodes stopped', file=sys.stderr)
        return 128 + stop.signal
    finally:
        observer.destroy_node()
        rclpy.try_shutdown()
    return conclude(args.cases, bags, failures)


def start_view(case, port):
    """Start ``rig_view`` on ``case`` with its Foxglove server on ``port``; return its process."""
    from musculo_ros.tools.closed_loop import NodeProcess, ros_arguments
    view = NodeProcess('rig_view', ros_arguments(case, foxglove=True, foxglove_port=port))
    print(f'{pathlib.Path(case).stem}: live view for Foxglove on ws://{VIEW_HOST}:{port} '
          f'(rig_view log {view.log_path})', flush=True)
    return view


def conclude(cases, bags, failures):
    """
    Analyse the bags (``bags``: their directory, or None), print the last line; return the status.

    ``failures``: the cases that did not behave as predicted. Every bag
    that cannot be analysed is one more (one line each, naming it), and
    any failure makes the exit status 1.
    """
    if bags is not None:
        failures += analyse_bags(cases, bags)
    print('all cases behaved as the theory predicts' if not failures
          else f'{failures} case(s) did not finish as predicted')
    return 1 if failures else 0


def analyse_bags(cases, bags):
    """
    Analyse the bag of each case as ``analyze_bag`` does; print one table; return the failures.

    The figures of case ``c`` go into ``bags/c-figures``. A bag that
    cannot be analysed is a failure of the demo: the recording is part of
    the job; so is a bag whose replay does not say what the live monitor
    said (its statuses in the same bag), or that holds no status of it.
    """
    from musculo_ros.tools.analyze_bag import analyse_bag, format_table, write_outputs
    analyses, labels, written, failures = [], [], [], 0
    for case in cases:
        name = pathlib.Path(case).stem
        try:
            analysis = analyse_bag(str(bags / name), params_file=case)
            written += write_outputs(str(bags / f'{name}-figures'), analysis)
        except (InvalidParameter, RuntimeError) as error:
            print(f'analyze_bag {bags / name}: error: {error}', flush=True)
            failures += 1
            continue
        analyses.append(analysis)
        labels.append(name)
        verdict = live_judgement(analysis)
        if verdict is not None:
            print(f'analyze_bag {bags / name}: {verdict} ({analysis.replay.joint_states} '
                  'joint states replayed)', flush=True)
        failures += not agrees_live(analysis)
    if analyses:
        print(f'\nthe recorded runs (analyze_bag {bags}/<case> --params-file <case>.yaml):')
        print(format_table(analyses, labels))
        print('figures and summaries:\n' + '\n'.join(f'  {path}' for path in written),
              flush=True)
    return failures


def agrees_live(analysis):
    """
    Return whether the replay of a bag says what its live monitor said.

    The proof by the recording. Differences that the live monitor's own
    lost joint states explain (``live_explained``: it missed samples the
    recorder kept, and only where its run is timed from and its settling
    time differ) are no disagreement; any other is, and so is a bag
    without a status of the monitor.
    """
    return analysis.live is not None and not analysis.live_differences


def live_judgement(analysis):
    """Return the line the demo prints of a bag's live verdict, None when all agree."""
    from musculo_ros.tools.analyze_bag import live_line
    if not agrees_live(analysis):
        return f'the replay of the bag and the live monitor disagree: {live_line(analysis)}'
    if analysis.live_explained:
        return ('the replay of the bag and the live monitor differ only as its lost joint states '
                f'explain: {live_line(analysis)}')
    return None


def passed(result):
    """Return whether a case reached a verdict consistent with the theory, cleanly."""
    return (result['finished'] and result.get('consistent') == 'true'
            and all(code == 0 for code in result['exit_codes']))


def format_result(name, result):
    """Return the lines printed for one case: only what its own run reported."""
    state = result.get('state', 'no status from this run')
    lines = [f'{name}:  (run {result.get("run", result["session"] + "/-")})']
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
    if result.get('bag') is not None:
        lines.append(f'  recorded     {result["bag"]}')
    if not passed(result):
        lines.append('  node logs    ' + ', '.join(result['logs'].values()))
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
