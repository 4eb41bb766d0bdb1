"""
The batch integrator of eq:peq against a loop over scipy's solve_ivp, at equal accuracy.

    python bench/bench_batch.py [--grid 200] [--sample 60] [--results bench/results.json]

Run inside the install tree. The workload is basin_map's: an N x N grid
of initial states (theta over the joint range, omega in [-5, 5] rad/s)
of the stable simulation case (``config/paper_sim_stable.yaml``), 10 s of
simulated time each, under the commanded tensions.

- **Batch**: :func:`musculo_ros.core.batch.integrate_many` on the whole
  grid, best of two runs, at the loosest of rtol 1e-5 ... 1e-9 (atol 100x
  smaller) that keeps the end states within 1e-5 rad of the reference
  on the sample; on each engine (NumPy; compiled, whose first call in a
  process, compilation included, is timed too).
- **scipy loop**: ``solve_ivp`` one trajectory at a time, LSODA and
  Radau, each at the loosest of rtol 1e-6, 1e-7, 1e-8, 1e-9 (atol 100x
  smaller) whose end states stay within 1e-5 rad of the reference on a
  random sample of the grid; timed on that sample and scaled to the
  grid (said so in the output).
- **Reference**: :class:`musculo_ros.core.dynamics.PenalisedRig`, DOP853 at
  rtol 1e-10, restarted at every joint-limit crossing; the batch's error
  against it is measured on the same sample.

Writes section ``batch`` of the results file, with the machine and the date.
"""

import argparse
import pathlib
import time

from ament_index_python.packages import get_package_share_directory
from machine import load_average, machine_info, utc_now
from musculo_ros.core.batch import Engine, integrate_many
from musculo_ros.core.config import config_from_file
from musculo_ros.core.dynamics import acceleration, PenalisedRig
from musculo_ros.core.stability import analyse
import numba
import numpy as np
from results import check_source_tree, DEFAULT_PATH, write_section
from scipy.integrate import solve_ivp

T_END = 10.0
OMEGA_MAX = 5.0
ACCURACY = 1e-5  # rad, end-state agreement with the reference
RTOLS = (1e-6, 1e-7, 1e-8, 1e-9)
BATCH_RTOLS = (1e-5, 1e-6, 1e-7, 1e-8, 1e-9)


def _case():
    share = pathlib.Path(get_package_share_directory('musculo_ros'))
    config = config_from_file(share / 'config' / 'paper_sim_stable.yaml')
    return config, analyse(config, with_stable_set=False)


def _scipy_end(config, tensions, theta0, omega0, method, rtol):
    def rhs(_t, y):
        return (y[1], float(acceleration(config.geometry, config.dynamics, tensions, y[0],
                                         y[1])))
    solution = solve_ivp(rhs, (0.0, T_END), (theta0, omega0), method=method, rtol=rtol,
                         atol=rtol * 1e-2)
    return solution.y[:, -1], solution.nfev


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--grid', type=int, default=200, help='N of the N x N grid')
    parser.add_argument('--sample', type=int, default=60,
                        help='trajectories of the grid timed with scipy and checked')
    parser.add_argument('--results', default=DEFAULT_PATH)
    args = parser.parse_args(argv)
    check_source_tree(args.results)
    config, analysis = _case()
    tensions = np.array(analysis.tensions)
    dynamics = config.dynamics
    theta, omega = np.meshgrid(np.linspace(dynamics.theta_min, dynamics.theta_max, args.grid),
                               np.linspace(-OMEGA_MAX, OMEGA_MAX, args.grid))
    theta, omega = theta.ravel(), omega.ravel()
    load = load_average()
    rng = np.random.default_rng(11)
    sample = rng.choice(theta.size, args.sample, replace=False)
    reference = []
    for index in sample:
        rig = PenalisedRig(config.geometry, dynamics, theta[index], omega[index])
        rig.set_tensions(tensions)
        reference.append(rig.advance(T_END))
    reference = np.array(reference)
    # The batch too at the loosest tolerance that keeps the accuracy on the sample.
    batch_rtol = RTOLS[-1]
    for rtol in BATCH_RTOLS:
        trial = integrate_many(config.geometry, dynamics, tensions, theta[sample],
                               omega[sample], T_END, rtol=rtol, atol=rtol * 1e-2,
                               engine=Engine.NUMPY)
        if np.abs(trial.theta - reference[:, 0]).max() <= ACCURACY:
            batch_rtol = rtol
            break
    timings, cpu_seconds, ends = {}, {}, {}
    for engine in (Engine.COMPILED, Engine.NUMPY):
        timings[engine] = []
        for _ in range(3 if engine is Engine.COMPILED else 2):
            start, cpu = time.perf_counter(), time.process_time()
            batch = integrate_many(config.geometry, dynamics, tensions, theta, omega, T_END,
                                   rtol=batch_rtol, atol=batch_rtol * 1e-2, engine=engine)
            timings[engine].append(time.perf_counter() - start)
            cpu_seconds[engine] = time.process_time() - cpu  # of every thread, the last run
        ends[engine] = batch
    batch_seconds = min(timings[Engine.NUMPY])
    compiled = ends[Engine.COMPILED]
    batch_error = float(np.abs(batch.theta[sample] - reference[:, 0]).max())
    scipy_rows = {}
    for method in ('LSODA', 'Radau'):
        for rtol in RTOLS:
            start = time.perf_counter()
            ends, evaluations = zip(*(_scipy_end(config, tensions, theta[i], omega[i], method,
                                                 rtol) for i in sample))
            seconds = time.perf_counter() - start
            error = float(np.abs(np.array(ends)[:, 0] - reference[:, 0]).max())
            if error <= ACCURACY:
                scipy_rows[method] = {
                    'rtol': rtol, 'max_error_rad': error,
                    'sample_seconds': seconds,
                    'grid_seconds_scaled': seconds * theta.size / len(sample),
                    'evaluations_median': float(np.median(evaluations))}
                break
    best = min(scipy_rows.values(), key=lambda row: row['grid_seconds_scaled'])
    section = {
        'machine': machine_info(), 'date': utc_now(), 'load_average_at_start': load,
        'settings': {'grid': args.grid, 'trajectories': int(theta.size), 't_end_s': T_END,
                     'omega_max_rad_s': OMEGA_MAX, 'sample': args.sample,
                     'case': 'config/paper_sim_stable.yaml', 'accuracy_rad': ACCURACY},
        'batch_rtol': batch_rtol,
        'batch_seconds': batch_seconds,
        'batch_max_error_rad': batch_error,
        'batch_evaluations_median': float(np.median(batch.evaluations)),
        'batch_evaluations_max': int(batch.evaluations.max()),
        'batch_evaluations_total': int(batch.evaluations.sum()),
        'compiled_seconds': min(timings[Engine.COMPILED][1:]),
        'compiled_cpu_seconds': cpu_seconds[Engine.COMPILED],
        'batch_cpu_seconds': cpu_seconds[Engine.NUMPY],
        'compiled_first_call_seconds': timings[Engine.COMPILED][0],
        'compiled_threads': numba.get_num_threads(),
        'compiled_numba': numba.__version__,
        # Two compiled code paths agree to rounding, not to the bit (a CPU with
        # other vector units rounds otherwise): report the compiled engine's own
        # error against the reference, and how far it lies from the NumPy engine.
        'compiled_max_error_rad': float(
            np.abs(compiled.theta[sample] - reference[:, 0]).max()),
        'compiled_max_difference_rad': float(np.abs(compiled.theta - batch.theta).max()),
        'compiled_steps_max_difference': int(np.abs(compiled.steps - batch.steps).max()),
        'scipy': scipy_rows,
        'speedup_against_best_scipy': best['grid_seconds_scaled'] / batch_seconds,
    }
    write_section('batch', section, args.results)
    print(f'compiled at rtol {batch_rtol:g} on {numba.get_num_threads()} threads: '
          f'{section["compiled_seconds"]:.1f} s, first call (compilation included) '
          f'{section["compiled_first_call_seconds"]:.1f} s, CPU '
          f'{section["compiled_cpu_seconds"]:.1f} s (NumPy: {section["batch_cpu_seconds"]:.1f} s)'
          f'; max error {section["compiled_max_error_rad"]:.1e} rad, '
          f'{section["compiled_max_difference_rad"]:.1e} rad from NumPy')
    print(f'batch at rtol {batch_rtol:g}: {theta.size} trajectories x {T_END:g} s in '
          f'{batch_seconds:.1f} s '
          f'(max error {batch_error:.1e} rad on {args.sample}; evaluations median '
          f'{np.median(batch.evaluations):.0f}, max {batch.evaluations.max()})')
    for method, row in scipy_rows.items():
        print(f'scipy {method} at rtol {row["rtol"]:g}: {row["sample_seconds"]:.1f} s for '
              f'{args.sample}, {row["grid_seconds_scaled"]:.0f} s scaled to the grid '
              f'(max error {row["max_error_rad"]:.1e} rad)')
    print(f'speed-up against the best scipy loop: {section["speedup_against_best_scipy"]:.0f}x'
          f' (load average at start {load})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
