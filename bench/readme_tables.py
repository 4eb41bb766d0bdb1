"""
Print the speed tables, in Markdown, from the benchmarks' results file.

    python bench/readme_tables.py [bench/results.json]

Each section of the file (written by ``bench/bench_model.py``,
``bench/bench_sim_rig.py``, ``bench/bench_closed_loop_load.py``,
``bench/bench_encoder_driver.py``, at 9,000 and at 1,000 frames/s, and the
other ``bench/bench_*.py``) gives one table, under a line naming the
benchmark, the machine and the date of the measurement. A section that is
missing is left out with a note on stderr, as is a warning for a run
shorter than the benchmark's default or on a machine where other processes
were busy meanwhile. Needs no ROS: it only reads the file.
``scripts/gen_docs.py`` puts the same tables (:func:`tables`) into
``docs/performance.md``, with the prose around them.
"""

import argparse
import math
import sys

from machine import ALLOW_UNCOMMITTED
from results import DEFAULT_PATH, read_results

# Settings below which a run is only a check, not a figure to publish.
FULL_RUNS = {'sim_rig': ('duration_s', 30.0), 'closed_loop_load': ('duration_s', 15.0),
             'encoder_driver': ('duration_s', 60.0), 'encoder_driver_1000': ('duration_s', 30.0),
             'rig_view': ('duration_s', 30.0), 'rig_view_foxglove': ('duration_s', 30.0),
             'design_sweep': ('designs', 48)}
# A 1 Mbit/s classical CAN bus carries about 7,400 to 9,000 eight-byte frames a second.
SATURATED_BUS_HZ = 7400.0
# Other processes busy more than this (% of one core) while a benchmark ran: not quiet.
BUSY_OTHERS = 10.0
CONFIGURATION_TITLES = {
    'a': 'the demo now',
    'b': 'close to the old demo',
    'c': 'the old tests',
}


def number(value, digits=3):
    """Return ``value`` with ``digits`` significant digits (at least its integer part)."""
    if value is None:
        return 'n/a'
    if abs(value) >= 10 ** digits:
        return f'{value:.0f}'
    return f'{value:#.{digits}g}'.rstrip('.')


def spread_ms(figures, scale=1e-3, key='us'):
    """Return 'p50 x ms, p99 y ms, max z ms' of a ``{p50_<key>, p99_<key>, max_<key>}`` dict."""
    return ', '.join(f'{name} {number(figures[f"{name}_{key}"] * scale)} ms'
                     for name in ('p50', 'p99', 'max'))


def machine_line(section):
    """
    Return the machine, software, date and source tree of a section, in words.

    The machine is the CPU model and ``nproc`` (the cores the benchmark
    could run on); rclpy is named by the pinned wheel ``ros-jazzy-rclpy``
    that requirements.txt installs (with the version of the rclpy inside
    it), and the source by its commit, with a warning when the tree had
    uncommitted changes.
    """
    info = section['machine']
    software = [f'Python {info["python"]}']
    rmw = info.get('rmw')
    if info.get('rclpy_wheel'):
        inside = [f'rclpy {info["rclpy"]} inside'] if info.get('rclpy') else []
        details = ', '.join(inside + ([rmw] if rmw else []))
        software.append(f'rclpy from the pinned wheel ros-jazzy-rclpy {info["rclpy_wheel"]}'
                        + (f' ({details})' if details else ''))
    elif info.get('rclpy'):
        software.append(f'rclpy {info["rclpy"]}' + (f' ({rmw})' if rmw else ''))
    software += [f'{name} {info[name]}' for name in ('numpy', 'scipy') if info.get(name)]
    date = section['date'].replace('T', ' ').replace('+00:00', ' UTC')
    return (f'{info["cpu_model"]}, {info["nproc"]} cores (nproc), {", ".join(software)}; '
            f'measured {date}, {source_line(info)}')


def source_line(info):
    """Return the commit the figures come from, and say so when the tree had changes."""
    commit = info.get('commit')
    if not commit:
        return 'commit unknown (no git)'
    changed = info.get('uncommitted_changes')
    if not changed:
        return f'commit {commit[:7]}'
    files = f': {", ".join(changed)}' if isinstance(changed, list) else ''
    allowed = (f', written with {ALLOW_UNCOMMITTED}=1' if info.get('uncommitted_changes_allowed')
               else '')
    return (f'commit {commit[:7]} **with uncommitted changes** (tracked files differed from '
            f'it{files}{allowed}; the figures belong to no commit)')


def warn(name, section):
    """Print to stderr why the figures of ``section`` should not be published."""
    settings = section.get('settings', {})
    if name in FULL_RUNS:
        key, full = FULL_RUNS[name]
        if settings.get(key, full) < full:
            print(f'readme_tables: {name}: a short run ({key} {settings[key]:g}, '
                  f'default {full:g}): a check, not figures to publish', file=sys.stderr)
    others = [value for value in _others(name, section) if value is not None]
    if others and max(others) > BUSY_OTHERS:
        print(f'readme_tables: {name}: other processes used up to {max(others):.0f} % of one '
              'core meanwhile: the machine was not quiet', file=sys.stderr)


def _others(name, section):
    if name == 'closed_loop_load':
        return [run['cpu_percent_of_core'].get('other_processes')
                for run in section['configurations'].values() if 'error' not in run]
    if name == 'sim_rig':
        return [run[phase].get('cpu_others_percent_of_core')
                for run in section['runs'].values() for phase in ('steady', 'moving')]
    return [section.get('cpu_others_percent_of_core')]


def model_table(section):
    """Return the lines of the model table."""
    settings = section['settings']
    return [
        f'`make bench` (`bench/bench_model.py`, best of {settings["repeats"]}, `analyse()` '
        f'best of {settings["analyse_repeats"]}) on {machine_line(section)}:',
        '',
        '| what | time |',
        '|---|---|',
        f'| `J(θ)` on 10⁶ angles | {number(section["jacobian_1e6_ms"])} ms |',
        f"| `P''(θ)` on 10⁶ angles | {number(section['stiffness_1e6_ms'])} ms |",
        f'| `q`, `dq`, `d²q` (4 segments) on 10⁶ angles | '
        f'{number(section["segment_length_derivatives_1e6_ms"])} ms |',
        f'| `analyse()` of one case, with the exact stable set | '
        f'{number(section["analyse_one_case_ms"], 2)} ms |',
        f'| `stability_report` process, start-up included | '
        f'{number(section["stability_report_process_ms"] * 1e-3, 2)} s |',
    ] + ([f"| `design_map()`, 400 x 400 cells (`stability_map`'s default) | "
          f'{number(section["design_map_400x400_ms"])} ms |']
         if 'design_map_400x400_ms' in section else []) + [
        f'| {what} on 10⁶ angles, one angle at a time (timed on '
        f'{settings["scalar_angles"]}, scaled) | {number(section[key] * 1e-3)} s: '
        f'{number(section[key] / section[vectorised])}x the vectorised |'
        for what, key, vectorised in (
            ('`J(θ)`', 'jacobian_scalar_loop_1e6_ms_scaled', 'jacobian_1e6_ms'),
            ("`P''(θ)`", 'stiffness_scalar_loop_1e6_ms_scaled', 'stiffness_1e6_ms'))
        if key in section]


def sim_rig_table(section):
    """Return the lines of the sim_rig table: one column per wake_rate."""
    settings = section['settings']
    rate = settings['rate_hz']
    runs = section['runs']
    columns = list(runs.values())

    def row(title, cell):
        return f'| {title} | ' + ' | '.join(cell(run) for run in columns) + ' |'

    def achieved(run):
        steady = run['steady']
        lost = steady['lost_in_transport']
        return (f'{steady["rate_by_stamps_hz"]:.2f} Hz by stamps, '
                f'{steady["rate_by_receipt_hz"]:.2f} Hz by receipt: '
                f'{steady["joint_states_received"]} of {steady["publisher_sequence_span"]} '
                'published, ' + ('none lost' if lost == 0 else f'{lost} lost'))

    def grid(run):
        stamps = run['steady']['intervals']['header_stamps']
        deviation = run['steady']['stamp_interval_max_deviation_us']
        if stamps['gaps_over_2_periods'] == 0 and deviation is not None and deviation < 1.0:
            return (f'on the {1e3 / rate:g} ms grid, every interval within '
                    f'{number(deviation * 1e3)} ns of the period')
        return (f'{stamps["gaps_over_2_periods"]} gaps over two periods; intervals '
                f'{spread_ms(stamps)}')

    def latency(run):
        figures = run['latency']
        missed = figures['not_shown_within_timeout']
        missed = '' if missed == 0 else f'; {missed} not shown within {figures["timeout_s"]:g} s'
        return (f'{spread_ms(figures["publish_to_callback"], 1.0, "ms")} '
                f'({figures["setpoints"]} setpoints{missed})')

    def rtf(run):
        steady = run['steady']
        return (f'{steady["real_time_factor_steady_clock"]:.6f}; stamp − write time drifts '
                f'{number(steady["stamp_minus_dds_write_drift_ms_per_min"], 2)} ms/min')

    def cpu(run):
        return (f'**{run["steady"]["cpu_sim_rig_percent_of_core"]:.0f} %** at rest, '
                f'{run["moving"]["cpu_sim_rig_percent_of_core"]:.0f} % while moving')

    return [
        f'`bench/bench_sim_rig.py` (sim_rig at {rate:g} Hz, real-time factor '
        f'{settings["real_time_factor"]:g}, {settings["duration_s"]:g} s a run, one subscriber '
        f'in another process over loopback DDS) on {machine_line(section)}:',
        '',
        '| what | ' + ' | '.join(
            f'wake_rate {run["wake_rate_hz"]:g} Hz ({run["samples_per_wake_up"]} a wake-up)'
            for run in columns) + ' |',
        '|---|' + '---|' * len(columns),
        row('CPU of sim_rig (% of one core)', cpu),
        row('achieved rate', achieved),
        row('sample stamps', grid),
        row('write period (sim_rig → DDS)',
            lambda run: spread_ms(run['steady']['intervals']['dds_write'])),
        row('receive period (subscriber callback)',
            lambda run: spread_ms(run['steady']['intervals']['callback_receipt'])),
        row('real-time factor (stamp span / wall span)', rtf),
        row('setpoint publish → first joint state reflecting it', latency),
    ]


def load_table(section):
    """Return the lines of the closed-loop load table."""
    settings = section['settings']
    lines = [
        f'`bench/bench_closed_loop_load.py` (`sim_rig`, `stability_monitor` and `commander` '
        f'as separate processes on /clock with `{settings["params_file"]}`, the bench as the '
        f'demo\'s observer; CPU time over {settings["duration_s"]:g} wall s after a '
        f'{settings["settle_s"]:g} s settle-in, in % of one core) on '
        f'{machine_line(section)}:',
        '',
        '| configuration | joint states / wall s | /clock / wall s | setpoints / wall s | '
        'sim_rig | stability_monitor | commander | three nodes | observer | '
        'nodes and observer | stamps |',
        '|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    for label, run in section['configurations'].items():
        name = (f'{CONFIGURATION_TITLES.get(label, label)}: R {run["real_time_factor"]:g}, '
                f'{run["rate_hz"]:g} Hz, /clock ≤ {run["clock_rate_hz"]:g} Hz')
        if 'error' in run:
            lines.append(f'| {name} | failed: {run["error"].splitlines()[0]} |'
                         + ' |' * 9)
            continue
        load, stamps = run['cpu_percent_of_core'], run['stamps']
        if stamps['gaps'] or stamps['out_of_order'] or stamps['off_grid']:
            grid = (f'{stamps["missing"]} missing in {stamps["gaps"]} gaps, '
                    f'{stamps["out_of_order"]} out of order, {stamps["off_grid"]} off grid')
        else:
            grid = 'on the grid, none missing'
        machine = run['percent_of_machine']
        lines.append(
            f'| {name} | {run["joint_states_per_wall_s"]:.0f} of '
            f'{run["joint_states_expected_per_wall_s"]:g} | {run["clock_per_wall_s"]:.0f} | '
            f'{run["setpoints_per_wall_s"]:.0f} | '
            f'{load["sim_rig"]:.0f} % | {load["stability_monitor"]:.0f} % | '
            f'{load["commander"]:.0f} % | {load["nodes_total"]:.0f} % '
            f'({machine["nodes_total"]:.0f} % of the machine) | {load["observer"]:.0f} % | '
            f'{load["total_with_observer"]:.0f} % ({machine["total_with_observer"]:.0f} % of '
            f'the machine) | {grid} |')
    return lines


def encoder_table(section):
    """Return the lines of the encoder driver table."""
    settings, split = section['settings'], section['lost_by_driver_split']
    transported, decoded = section['frames_transported'], section['frames_decoded_by_driver']
    lost = section['frames_lost_by_driver']
    share = f' ({100.0 * lost / transported:.1f} %)' if transported and lost else ''
    latency = section['latency_send_to_joint_state_ms']
    path = section['frame_path_in_process_us']
    saturated = ', a saturated 1 Mbit/s bus,' if settings['rate_hz'] >= SATURATED_BUS_HZ else ''
    return [
        f'`bench/bench_encoder_driver.py` (`encoder_driver` offered {settings["rate_hz"]:g} '
        f'CiA 406 TPDO1 frames/s{saturated} for {settings["duration_s"]:g} s over python-can '
        f'`udp_multicast` on loopback, sender and `/joint_states` receiver in other processes; '
        'the driver decodes every frame and publishes a joint state only for the newest of '
        'each batch it reads at once. Columns: frames sent; frames the transport delivered '
        '(counted by a passive receiver); frames the driver decoded (its `/diagnostics`, '
        'after it drained); frames lost by the driver, delivered but not decoded (dropped by '
        'its socket because it read too slowly / read but not decoded); frames lost by the '
        'transport, sent but not delivered; joint states the driver published / this bench '
        "received; frames decoded per joint state published; time from a frame's send to the "
        "arrival of its joint state; the driver's CPU in % of one core, and in µs per frame "
        'decoded less its idle load) '
        f'on {machine_line(section)}:',
        '',
        '| sent | delivered | decoded | lost by the driver (socket / not decoded) | '
        'lost by the transport | joint states published / received | frames per joint state | '
        'frame sent → joint state received | driver CPU |',
        '|---|---|---|---|---|---|---|---|---|',
        f'| {section["frames_sent"]} | {transported} | {decoded} | {lost}{share} '
        f'({split["driver_socket_drops"]} / {split["read_not_decoded"]}) | '
        f'{section["frames_lost_by_transport"]} | {section["joint_states_published"]} / '
        f'{section["joint_states_received"]} | {number(section["frames_per_joint_state"])} | '
        + ', '.join(f'{name} {number(latency[name], 2)} ms' for name in ('p50', 'p99', 'max'))
        + f' | {section["cpu_driver_percent_of_core"]:.0f} % of one core, '
        f'{number(section["cpu_driver_per_decoded_frame_us"])} µs per frame |',
        '',
        f'In the driver, timed in-process (CPU µs): receiving a frame '
        f'{number(path["bus_recv_queued_frame_us"])} and decoding it '
        f'{number(path["decode_unwrap_velocity_us"])}; building a joint state '
        f'{number(path["joint_state_build_us"])} and publishing it to one reader '
        f'{number(path.get("publish_one_reader_us"))}. One core would carry about '
        f'{number(section["frames_per_s_one_core"])} frames/s at the batching above.',
    ]


def rig_view_table(section):
    """Return the lines of the rig_view table (with or without its Foxglove server)."""
    settings = section['settings']
    server = ' and its Foxglove WebSocket server, no client connected' if settings['foxglove'] \
        else ''
    floor = section.get('rclpy_floor')
    header = '| joint states/s | MarkerArrays/s | rig_view CPU |'
    row = (f'| {number(section["joint_state_rate_hz"])} | '
           f'{number(section["marker_rate_by_stamps_hz"])} | '
           f'{section["cpu_percent_of_core"]:.1f} % of one core |')
    if floor:
        header += (' bare subscriber CPU, a callback a joint state: rclpy messages / serialized '
                   '| rig_view minus the latter |')
        row += (f' {floor["message"]["cpu_percent_of_core"]:.1f} % / '
                f'{floor["serialized"]["cpu_percent_of_core"]:.1f} % | '
                f'{section["cpu_over_serialized_floor_percent_of_core"]:+.1f} % |')
    lines = [
        f'`bench/bench_rig_view.py` (the installed `rig_view`{server}, `view_rate` '
        f'{settings["view_rate_hz"]:g} Hz, fed {settings["joint_state_rate_hz"]:g} joint '
        f'states/s from another process for {settings["duration_s"]:g} s; the marker rate '
        "counted over the arrays' stamps, the view's own clock; the CPU of all its threads, "
        'utime + stime'
        + ('; beside it, on the same joint states in the same window, two bare subscribers '
           "on the view's executor with a callback for each joint state, one taking rclpy "
           'messages, one taking them serialized' if floor else '')
        + f') on {machine_line(section)}:',
        '',
        header,
        '|' + '---|' * header.count(' |'),
        row,
    ]
    if floor:
        taken = ' and '.join(
            f'{floor[kind]["joint_states_taken_in_all"]} ({what})'
            for kind, what in (('message', 'messages'), ('serialized', 'serialized')))
        lines += ['', f'Of the {section["joint_states_sent_in_all"]} joint states sent in all '
                      f'({section["joint_states_sent"]} in the window), the bare subscribers '
                      f'took {taken}.']
    return lines


def batch_table(section):
    """Return the lines of the batch-integration table."""
    settings = section['settings']
    rows = [
        f'`bench/bench_batch.py` (basin_map\'s workload: {settings["grid"]} x '
        f'{settings["grid"]} initial states of `{settings["case"]}`, θ over the joint range '
        f'and ω in ±{settings["omega_max_rad_s"]:g} rad/s, {settings["t_end_s"]:g} s each; '
        f'every method at the loosest tolerance whose end states stay within '
        f'{settings["accuracy_rad"]:g} rad of the reference on a random sample of '
        f'{settings["sample"]}'
        + (', the batch along the way too' if 'compiled_along_max_error_rad' in section else '')
        + f', scipy timed on that sample and scaled to the grid) on '
        f'{machine_line(section)}:',
        '',
        '| method | rtol | grid time | evaluations per trajectory (median) | max error |',
        '|---|---|---|---|---|',
        f'| `integrate_many` (NumPy, vectorised DOPRI5) | {section["batch_rtol"]:g} | '
        f'{number(section["batch_seconds"])} s | '
        f'{number(section["batch_evaluations_median"])} | '
        f'{section["batch_max_error_rad"]:.1e} rad |',
    ]
    if 'compiled_seconds' in section:
        # Results of older benchmarks carry no error of their own for the compiled engine.
        own = section.get('compiled_max_error_rad')
        same = ((f'{own:.1e} rad; ' if own is not None else '')
                + f'{section["compiled_max_difference_rad"]:.1e} rad from NumPy')
        rows.append(f'| `integrate_many` compiled (numba {section["compiled_numba"]}, '
                    f'{section["compiled_threads"]} threads) | {section["batch_rtol"]:g} | '
                    f'{number(section["compiled_seconds"])} s '
                    f'({number(section["compiled_first_call_seconds"])} s with the '
                    'compilation'
                    + (f', CPU {number(section["compiled_first_call_cpu_seconds"])} s; '
                       f'{number(section["compiled_first_call_cached_seconds"])} s from '
                       f"numba's cache, CPU "
                       f'{number(section["compiled_first_call_cached_cpu_seconds"])} s'
                       if 'compiled_first_call_cached_seconds' in section else '')
                    + f'; CPU {number(section.get("compiled_cpu_seconds"))} s of '
                    f'all threads, NumPy {number(section.get("batch_cpu_seconds"))} s) | '
                    f'{number(section["batch_evaluations_median"])} | {same} |')
    for method, row in section['scipy'].items():
        rows.append(f'| scipy `solve_ivp` {method}, one trajectory at a time | {row["rtol"]:g} | '
                    f'{number(row["grid_seconds_scaled"])} s (scaled) | '
                    f'{number(row["evaluations_median"])} | {row["max_error_rad"]:.1e} rad |')
    best_scipy = section['speedup_against_best_scipy'] * section['batch_seconds']
    compiled = ('' if 'compiled_seconds' not in section else
                f'; compiled {number(best_scipy / section["compiled_seconds"])}x '
                f'({number(best_scipy / section["compiled_first_call_seconds"])}x with its '
                'compilation)')
    rows += ['', f'Speed-up against the best scipy loop: NumPy '
                 f'{number(section["speedup_against_best_scipy"])}x{compiled}.']
    if 'compiled_floor_seconds' in section:
        rows += ['', "The compiled engine's floor: "
                 f'{section["compiled_evaluations_total"]:.3g} '
                 f'evaluations x {number(section["compiled_evaluation_cpu_ns"])} ns of CPU '
                 f'each / {section["compiled_threads"]} threads = '
                 f'{number(section["compiled_floor_seconds"], 2)} s; it takes '
                 f'{number(section["compiled_seconds"] / section["compiled_floor_seconds"], 2)}x'
                 f' that (in CPU time {number(section["compiled_cpu_over_floor"], 2)}x).'
                 ' Along the way (at '
                 + ', '.join(f'{t:g}' for t in section['along_times_s'])
                 + f' s) within {section["compiled_along_max_error_rad"]:.1e} rad and '
                 f'{section["compiled_along_max_error_rad_s"]:.1e} rad/s of the reference '
                 f'(NumPy {section["batch_along_max_error_rad"]:.1e} rad); the reference within '
                 f'{section["reference_radau_max_difference_rad"]:.1e} rad of '
                 "scipy's Radau at rtol 1e-10."]
    return rows


def mujoco_table(section):
    """Return the lines of the MuJoCo and one-trajectory table."""
    settings, batch = section['settings'], section['integrate_many']
    times = ', '.join(f'{t:g}' for t in settings['checkpoints_s'])
    criteria = {'end_state': f'end state at {settings["t_end_s"]:g} s',
                'checkpoints': f'states at {times} s'}
    rows = [
        f'`bench/bench_mujoco.py` (bench_batch\'s grid, {settings["trajectories"]} initial '
        f'states of `{settings["case"]}`, {settings["t_end_s"]:g} s each, against MuJoCo '
        f'{settings["mujoco"]} (`peers/mujoco_rig.py`) run with `mujoco.rollout` on '
        f'{settings["threads"]} threads; each method at its loosest step or tolerance whose '
        f'states stay within {settings["accuracy_rad"]:g} rad of the reference '
        f'({settings["reference"]}) on {settings["sample"]} trajectories (the grid\'s four '
        f'corners and {settings["sample_random"]} at random), '
        'by two criteria; MuJoCo timed on that sample and scaled to the grid, '
        f'`integrate_many` timed on the whole grid, once) on {machine_line(section)}:',
        '',
        '| criterion | method | step or rtol | grid time | max error (end / checkpoints) |',
        '|---|---|---|---|---|',
    ]
    for criterion, title in criteria.items():
        if criterion in batch:
            row = batch[criterion]
            rows.append(f'| {title} | `integrate_many` | rtol {row["rtol"]:g} | '
                        f'{number(row["grid_seconds"])} s ({number(row["grid_cpu_seconds"])} '
                        f'CPU s) | {row["end_error_rad"]:.1e} / '
                        f'{row["checkpoint_error_rad"]:.1e} rad |')
        for integrator, found in section['mujoco'].items():
            row = found[criterion]
            if row is None:
                rows.append(f'| {title} | MuJoCo {integrator} | none of the steps tried | | |')
                continue
            rows.append(f'| {title} | MuJoCo {integrator} | {row["step_s"]:g} s | '
                        f'{number(row["grid_seconds_scaled"])} s '
                        f'({number(row["grid_cpu_seconds_scaled"])} CPU s), scaled | '
                        f'{row["end_error_rad"]:.1e} / {row["checkpoint_error_rad"]:.1e} rad |')
    rows.append('')
    cpu_ratios = section.get('speedup_against_best_mujoco_cpu_time', {})
    rows += [f'`integrate_many` against the faster MuJoCo integrator, {criteria[name]}: '
             f'{number(ratio)}x faster in wall time, '
             f'{number(cpu_ratios.get(name))}x in CPU time.' for name, ratio in
             section['speedup_against_best_mujoco'].items()]
    default = section['default_equality']
    rows += ['', "The soft equality φ = θ/2: with MuJoCo's default settings (solref 0.02 s, "
                 f'solimp 0.9 0.95) at {default["step_s"]:g} s, RK4, |φ − θ/2| reaches '
                 f'{default["equality_violation_rad"]:.1e} rad and θ is off by '
                 f'{default["checkpoint_error_rad"]:.1e} rad; with the model'
                 + "'s (time constant "
                 'two steps, impedance 0.9999) at the same step, |φ − θ/2| stays below '
                 + ', '.join(f'{row["equality_violation_rad"] or math.inf:.1e} rad ({name})'
                             for name, row in _steps_of(section, default['step_s']))
                 + '.']
    single = section['one_trajectory']
    rows += ['', 'One trajectory (fig:sim1, θ(0) = π/18 at rest, 10 s), at the loosest rtol '
                 f'whose states at the checkpoints are within {settings["accuracy_rad"]:g} rad, '
                 'best of 5:', '',
             '| method | rtol | time | max error at the checkpoints |', '|---|---|---|---|']
    fastest = min(row['seconds'] for row in single.values()) if single else None
    for name, row in single.items():
        rows.append(f'| {name} | {row["rtol"]:g} | {number(row["seconds"] * 1e3)} ms '
                    f'({number(row["seconds"] / fastest)}x the fastest) | '
                    f'{row["checkpoint_error_rad"]:.1e} rad |')
    return rows


def _steps_of(section, step):
    """Yield (integrator, tried row) of every MuJoCo integrator tried at ``step``."""
    for integrator, found in section['mujoco'].items():
        for row in found['tried']:
            if row['step_s'] == step:
                yield integrator, row


def design_sweep_table(section):
    """Return the lines of the design_sweep tables: 1 and 2 workers, and the projection."""
    settings, best = section['settings'], section['best']
    rows = [
        f'`bench/bench_design_sweep.py` (the first {settings["designs"]} Sobol designs of '
        f'the default design space on `{settings["case"]}`, {settings["robustness"]} '
        f'perturbed rigs each, {settings["t_end_s"]:g} s; the tool\'s default chunk of '
        f'{settings["chunk"]} designs, {settings["tasks"]} tasks; an embedded '
        '`LocalCluster(processes=True)`, one thread a worker, on started workers; best of '
        f'{settings["repeats"]}) on {machine_line(section)}:',
        '',
        '| workers | wall | designs/s | trajectories/s | Dask overhead (idle at the end) '
        '| overhead a task otherwise | worker CPU a design |',
        '|---|---|---|---|---|---|---|',
    ]
    for workers, run in best.items():
        rows.append(f'| {workers} | {number(run["wall_s"])} s | {number(run["designs_per_s"])} '
                    f'| {number(run["trajectories_per_s"])} | '
                    f'{run["dask_overhead_percent"]:.1f} % ({run["idle_tail_percent"]:.1f} %) | '
                    f'{number(run["overhead_per_task_s"] * 1e3)} ms | '
                    f'{number(run["worker_cpu_per_design_s"])} s |')
    goals = section['goals']
    start = section['cluster_start_s']
    rows += [
        '',
        f'The second worker: {number(section["speedup_second_worker"])}x (goal '
        f'{goals["speedup_second_worker"]:g}x); Dask overhead at 2 workers '
        f'{section["dask_overhead_percent_two_workers"]:.1f} % of the wall time (goal under '
        f'{goals["dask_overhead_percent"]:g} %). An empty task\'s round trip '
        f'{number(section["empty_task_round_trip_s"] * 1e3)} ms; the scheduler '
        f'{number(section["empty_tasks_per_s"])} empty tasks/s; a chunk\'s result '
        f'{number(section["part_bytes_per_design"] / 1e3)} kB a design, its Parquet part '
        f'written in {number(section["part_write_s"] * 1e3)} ms. Paid once a sweep: the '
        f'cluster\'s start ({", ".join(f"{number(t)} s at {w}" for w, t in start.items())} '
        'worker(s); a spawned worker imports the main module, and with it the work) and what '
        "was left of the workers' first imports ("
        + ', '.join(f'{number(t)} s at {w}'
                    for w, t in section['worker_first_imports_s'].items()) + ').',
        '',
        '| workers | designs/s, **projected** | limited by |',
        '|---|---|---|',
    ]
    limits = {'workers': 'the workers (linear)', 'scheduler': 'the scheduler',
              'client_writes': "the client's part writes"}
    rows += [f'| {row["workers"]} | {number(row["designs_per_s"])} | '
             f'{limits[row["limited_by"]]} |' for row in section['projection']]
    return rows


TABLES = (('model', model_table), ('sim_rig', sim_rig_table),
          ('closed_loop_load', load_table), ('encoder_driver', encoder_table),
          ('encoder_driver_1000', encoder_table),
          ('batch', batch_table), ('mujoco', mujoco_table), ('rig_view', rig_view_table),
          ('rig_view_foxglove', rig_view_table), ('design_sweep', design_sweep_table))


def tables(results, warnings=True):
    """
    Return ``{section name: Markdown block}`` of every section found in ``results``.

    A missing section is left out, with a note on stderr when ``warnings``,
    as are the warnings of :func:`warn`.
    """
    blocks = {}
    for name, table in TABLES:
        if name not in results:
            if warnings:
                print(f'readme_tables: no section {name!r}', file=sys.stderr)
            continue
        if warnings:
            warn(name, results[name])
        blocks[name] = '\n'.join(table(results[name]))
    return blocks


def main(argv=None):
    """Print the tables of every section found; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('results', nargs='?', default=DEFAULT_PATH,
                        help='results file (default bench/results.json)')
    args = parser.parse_args(argv)
    blocks = tables(read_results(args.results))
    if not blocks:
        return 1
    print('## Speed\n')
    print('\n\n'.join(blocks.values()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
