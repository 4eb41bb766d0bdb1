"""
Time the vectorised model and the stability report; print the figures.

    python bench/bench_model.py [--results bench/results.json]

Run inside the install tree (``make bench`` does). Figures are the best of
several repetitions, in wall-clock time, on this machine. They are also
written, with the machine and the date, to section ``model`` of the
results file (see ``bench/results.py``).
"""

import argparse
import os
import subprocess
import sys
import time

from machine import (load_average, machine, machine_info, other_cpu_seconds,
                     process_cpu_seconds, utc_now)
from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.design_map import design_map, joint_range_angles
from musculo_ros.core.model import internal_force, stiffness
from musculo_ros.core.stability import analyse
from musculo_ros.tools.closed_loop import executable_path
import numpy as np
from results import check_source_tree, DEFAULT_PATH, write_section

REPEATS = 5  # best of, for every figure but analyse()
ANALYSE_REPEATS = 20
ANGLES = 1_000_000
MAP_GRID = (400, 400)  # stability_map's default: theta_d by swept values
# The scalar baseline: the same functions called one angle at a time (the path
# PenalisedRig takes), on this many of the angles, scaled to ANGLES.
SCALAR_ANGLES = 10_000


def best_of(repeats, function):
    """Return the shortest of ``repeats`` timings of ``function()`` in seconds."""
    timings = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        timings.append(time.perf_counter() - start)
    return min(timings)


def main(argv=None):
    """Run the benchmark, print its figures and write them; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--results', default=DEFAULT_PATH,
                        help='results file to update (default bench/results.json)')
    args = parser.parse_args(argv)
    check_source_tree(args.results)
    section = {'machine': machine_info(), 'date': utc_now(),
               'load_average_at_start': load_average(),
               'settings': {'repeats': REPEATS, 'analyse_repeats': ANALYSE_REPEATS,
                            'angles': ANGLES, 'scalar_angles': SCALAR_ANGLES,
                            'case': 'the parameter defaults',
                            'stability_report_params_file': 'config/paper_rig_stable.yaml',
                            'design_map': 'd1,d2 over [0.005, 0.4] m', 'map_grid': MAP_GRID}}
    wall, snapshot = time.monotonic(), process_cpu_seconds()
    config = config_from_parameters({})
    theta = np.linspace(-np.pi / 4, np.pi, ANGLES)
    forces = internal_force(config.geometry, config.theta_d, 7.84)
    jac = best_of(REPEATS, lambda: config.geometry.moment_arms(theta))
    curvature = best_of(REPEATS, lambda: stiffness(config.geometry, theta, forces))
    both = best_of(REPEATS, lambda: config.geometry.segment_length_derivatives(theta))
    scale = ANGLES / SCALAR_ANGLES
    few = [float(angle) for angle in theta[::ANGLES // SCALAR_ANGLES]]
    jac_scalar = scale * best_of(
        REPEATS, lambda: [config.geometry.moment_arms(angle) for angle in few])
    curvature_scalar = scale * best_of(
        REPEATS, lambda: [stiffness(config.geometry, angle, forces) for angle in few])
    analysis = best_of(ANALYSE_REPEATS, lambda: analyse(config))
    map_values = np.linspace(0.005, 0.4, MAP_GRID[1])
    map_angles = joint_range_angles(config.dynamics, MAP_GRID[0])
    stability_map = best_of(REPEATS, lambda: design_map(config, ('d1', 'd2'), map_values,
                                                        map_angles))
    params = os.path.join(os.path.dirname(__file__), '..', 'config', 'paper_rig_stable.yaml')
    report = best_of(REPEATS, lambda: subprocess.run(
        [executable_path('stability_report'), '--params-file', params, '--json'],
        check=True, capture_output=True))
    wall = time.monotonic() - wall
    others = other_cpu_seconds(snapshot, process_cpu_seconds(), {os.getpid()})
    print(f'machine: {machine()}')
    print(f'J(theta) on 10^6 angles            {jac * 1e3:8.1f} ms')
    print(f"P''(theta) on 10^6 angles          {curvature * 1e3:8.1f} ms")
    print(f'q, dq, d2q (4 segments) on 10^6     {both * 1e3:8.1f} ms')
    print(f'J(theta), one angle at a time, scaled {jac_scalar * 1e3:8.0f} ms '
          f'({jac_scalar / jac:.0f}x the vectorised)')
    print(f"P''(theta), one angle at a time, scaled {curvature_scalar * 1e3:6.0f} ms "
          f'({curvature_scalar / curvature:.0f}x the vectorised)')
    print(f'analyse() one case, with stable set {analysis * 1e3:8.1f} ms')
    print(f'stability_report process, end to end {report * 1e3:7.1f} ms')
    print(f'design_map() 400 x 400 (d1,d2)      {stability_map * 1e3:8.1f} ms')
    section.update({
        'jacobian_1e6_ms': jac * 1e3,
        'stiffness_1e6_ms': curvature * 1e3,
        'segment_length_derivatives_1e6_ms': both * 1e3,
        'jacobian_scalar_loop_1e6_ms_scaled': jac_scalar * 1e3,
        'stiffness_scalar_loop_1e6_ms_scaled': curvature_scalar * 1e3,
        'analyse_one_case_ms': analysis * 1e3,
        'stability_report_process_ms': report * 1e3,
        'design_map_400x400_ms': stability_map * 1e3,
        # CPU time of the other processes meanwhile: was the machine quiet?
        'cpu_others_percent_of_core': 100 * others / wall,
    })
    print(f'figures written to {write_section("model", section, args.results)} (model)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
