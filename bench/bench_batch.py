"""
The batch integrator of eq:peq against a loop over scipy's solve_ivp, at equal accuracy.

    python bench/bench_batch.py [--grid 200] [--sample 60] [--results bench/results.json]

Run inside the install tree. The workload is basin_map's: an N x N grid
of initial states (theta over the joint range, omega in [-5, 5] rad/s)
of the stable simulation case (``config/paper_sim_stable.yaml``), 10 s of
simulated time each, under the commanded tensions.

- **Batch**: :func:`musculo_ros.core.batch.integrate_many` on the whole
  grid, best of two runs, at the loosest of rtol 1e-5 ... 1e-9 (atol 100x
  smaller) that keeps the sample's states within 1e-5 rad and 1e-4 rad/s
  of the reference along the way (at 0.1, 0.3, 1, 3 and 10 s; at the end
  alone any tolerance would do, the stable case's trajectories all come
  to rest at theta_d); on each engine (NumPy; compiled, whose first call
  in a process is timed too: with numba's cache as it finds it, and in a
  fresh process with an empty cache, compilation included).
- **Floor** of the compiled engine: its evaluations of the right-hand
  side times the CPU time of one (timed in a compiled loop, each
  evaluation depending on the one before, as the stages of a step do),
  divided by its threads; the engine's time over it is the cost of
  everything else (the method's arithmetic, the step control, the cores'
  imbalance and the load).
- **scipy loop**: ``solve_ivp`` one trajectory at a time, LSODA and
  Radau, each at the loosest of rtol 1e-6, 1e-7, 1e-8, 1e-9 (atol 100x
  smaller) whose end states stay within 1e-5 rad of the reference on a
  random sample of the grid; timed on that sample and scaled to the
  grid (said so in the output).
- **Reference**: :class:`musculo_ros.core.dynamics.PenalisedRig`, DOP853 at
  rtol 1e-10, restarted at every joint-limit crossing; the batch's error
  against it is measured on the same sample. Checked against scipy's
  Radau at rtol 1e-10 (atol 1e-12) on the sample, along the way: their
  largest difference is reported.

Writes section ``batch`` of the results file, with the machine and the date.
"""

import argparse
import math
import os
import pathlib
import subprocess
import sys
import tempfile
import time

from ament_index_python.packages import get_package_share_directory
from machine import load_average, machine_info, utc_now
from musculo_ros.core.batch import Engine, integrate_many, peq_reduced, reduced_constants
from musculo_ros.core.config import config_from_file
from musculo_ros.core.dynamics import acceleration, PenalisedRig, ScalarModel
from musculo_ros.core.stability import analyse
import numba
import numpy as np
from results import check_source_tree, DEFAULT_PATH, write_section
from scipy.integrate import solve_ivp

T_END = 10.0
OMEGA_MAX = 5.0
ACCURACY = 1e-5  # rad, agreement with the reference, at the end and along the way
OMEGA_ACCURACY = 1e-4  # rad/s, likewise
# Where along the way (s) the batch is compared with the reference.
TIMES = (0.1, 0.3, 1.0, 3.0, T_END)
RTOLS = (1e-6, 1e-7, 1e-8, 1e-9)
BATCH_RTOLS = (1e-5, 1e-6, 1e-7, 1e-8, 1e-9)
# Fresh processes timed for the first call, with an empty cache and with the cache.
FIRST_CALLS = 3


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


def _radau_along(config, tensions, theta0, omega0):
    """Return the states at TIMES by scipy's Radau at rtol 1e-10, shape (len(TIMES), 2)."""
    def rhs(_t, y):
        return (y[1], float(acceleration(config.geometry, config.dynamics, tensions, y[0],
                                         y[1])))
    solution = solve_ivp(rhs, (0.0, T_END), (theta0, omega0), method='Radau', rtol=1e-10,
                         atol=1e-12, t_eval=TIMES)
    return solution.y.T


def _along_errors(config, tensions, theta0, omega0, reference, rtol, engine):
    """Return the largest theta and omega errors of the batch at TIMES against reference."""
    errors = []
    for k, t_end in enumerate(TIMES):
        result = integrate_many(config.geometry, config.dynamics, tensions, theta0, omega0,
                                t_end, rtol=rtol, atol=rtol * 1e-2, engine=engine)
        errors.append((np.abs(result.theta - reference[k, :, 0]).max(),
                       np.abs(result.omega - reference[k, :, 1]).max()))
    return tuple(float(value) for value in np.max(errors, axis=0))


def _evaluation_seconds(config, tensions, count=4_000_000):
    """Return the CPU seconds of one compiled evaluation of the batch's right-hand side."""
    rhs = numba.njit(peq_reduced)
    constants = reduced_constants(ScalarModel(config.geometry, config.dynamics)
                                  .constants(tensions))

    @numba.njit
    def chain(theta, omega, constants, count):
        # Each state from the last derivative, as the stages of a step are: no two
        # evaluations overlap, and none can be left out.
        for _ in range(count):
            velocity, acc = rhs(theta, omega, constants)
            theta = 0.2 + 1e-12 * acc
            omega = 0.5 + 1e-12 * velocity
        return theta + omega
    chain(0.2, 0.0, constants, 10)
    best = math.inf
    for _ in range(3):
        cpu = time.process_time()
        chain(0.2, 0.0, constants, count)
        best = min(best, time.process_time() - cpu)
    return best / count


def _first_call_in_fresh_process(rtol, grid, cache_dir=None):
    """Return (wall, CPU) seconds of the first compiled grid call in a new process."""
    environment = dict(os.environ)
    if cache_dir is not None:
        environment['NUMBA_CACHE_DIR'] = cache_dir
    output = subprocess.run([sys.executable, __file__, '--first-call', str(rtol), '--grid',
                             str(grid)],
                            env=environment, check=True, capture_output=True, text=True)
    wall, cpu = output.stdout.split()[-2:]
    return float(wall), float(cpu)


def _median_call(calls):
    """Return the (wall, CPU) seconds of the call whose wall time is the median (odd count)."""
    return sorted(calls)[len(calls) // 2]


def _grid(grid, dynamics):
    theta, omega = np.meshgrid(np.linspace(dynamics.theta_min, dynamics.theta_max, grid),
                               np.linspace(-OMEGA_MAX, OMEGA_MAX, grid))
    return theta.ravel(), omega.ravel()


def _first_call(rtol, grid):
    """Time the compiled engine's first call on the grid here; print wall and CPU seconds."""
    config, analysis = _case()
    theta, omega = _grid(grid, config.dynamics)
    start, cpu = time.perf_counter(), time.process_time()
    integrate_many(config.geometry, config.dynamics, np.array(analysis.tensions), theta,
                   omega, T_END, rtol=rtol, atol=rtol * 1e-2, engine=Engine.COMPILED)
    print(time.perf_counter() - start, time.process_time() - cpu)
    return 0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--grid', type=int, default=200, help='N of the N x N grid')
    parser.add_argument('--sample', type=int, default=60,
                        help='trajectories of the grid timed with scipy and checked')
    parser.add_argument('--results', default=DEFAULT_PATH)
    parser.add_argument('--first-call', type=float, metavar='RTOL',
                        help='only time the compiled first call at RTOL (run in a fresh '
                        'process by the benchmark itself)')
    args = parser.parse_args(argv)
    if args.first_call is not None:
        return _first_call(args.first_call, args.grid)
    check_source_tree(args.results)
    config, analysis = _case()
    tensions = np.array(analysis.tensions)
    dynamics = config.dynamics
    theta, omega = _grid(args.grid, dynamics)
    load = load_average()
    rng = np.random.default_rng(11)
    sample = rng.choice(theta.size, args.sample, replace=False)
    along = np.empty((len(TIMES), len(sample), 2))  # the reference at TIMES
    for j, index in enumerate(sample):
        rig = PenalisedRig(config.geometry, dynamics, theta[index], omega[index])
        rig.set_tensions(tensions)
        for k, t_end in enumerate(TIMES):
            along[k, j] = rig.advance(t_end)
    reference = along[-1]
    radau = np.array([_radau_along(config, tensions, theta[i], omega[i]) for i in sample])
    radau_difference = np.abs(radau.transpose(1, 0, 2) - along).max(axis=(0, 1))
    # The batch too at the loosest tolerance that keeps the accuracy on the sample,
    # along the way.
    batch_rtol = BATCH_RTOLS[-1]
    for rtol in BATCH_RTOLS:
        theta_error, omega_error = _along_errors(config, tensions, theta[sample],
                                                 omega[sample], along, rtol, Engine.NUMPY)
        if theta_error <= ACCURACY and omega_error <= OMEGA_ACCURACY:
            batch_rtol = rtol
            break
    along_errors = {engine: _along_errors(config, tensions, theta[sample], omega[sample],
                                          along, batch_rtol, engine) for engine in Engine}
    # A fresh process's first call varies by some tenths of a second from one to the
    # next (2.2 to 2.9 s on a quiet machine): the median of FIRST_CALLS, each listed.
    cold_calls, cached_calls = [], []
    for _ in range(FIRST_CALLS):
        with tempfile.TemporaryDirectory() as empty_cache:
            cold_calls.append(_first_call_in_fresh_process(batch_rtol, args.grid, empty_cache))
        cached_calls.append(_first_call_in_fresh_process(batch_rtol, args.grid))
    first_call_cold, first_call_cold_cpu = _median_call(cold_calls)
    first_call_cached, first_call_cached_cpu = _median_call(cached_calls)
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
    evaluation_seconds = _evaluation_seconds(config, tensions)
    threads = numba.get_num_threads()
    floor_seconds = compiled.evaluations.sum() * evaluation_seconds / threads
    section = {
        'machine': machine_info(), 'date': utc_now(), 'load_average_at_start': load,
        'settings': {'grid': args.grid, 'trajectories': int(theta.size), 't_end_s': T_END,
                     'omega_max_rad_s': OMEGA_MAX, 'sample': args.sample,
                     'case': 'config/paper_sim_stable.yaml', 'accuracy_rad': ACCURACY},
        'batch_rtol': batch_rtol,
        'batch_seconds': batch_seconds,
        'batch_max_error_rad': batch_error,
        'batch_along_max_error_rad': along_errors[Engine.NUMPY][0],
        'batch_along_max_error_rad_s': along_errors[Engine.NUMPY][1],
        'compiled_along_max_error_rad': along_errors[Engine.COMPILED][0],
        'compiled_along_max_error_rad_s': along_errors[Engine.COMPILED][1],
        'along_times_s': list(TIMES),
        'reference_radau_max_difference_rad': float(radau_difference[0]),
        'reference_radau_max_difference_rad_s': float(radau_difference[1]),
        'batch_evaluations_median': float(np.median(batch.evaluations)),
        'batch_evaluations_max': int(batch.evaluations.max()),
        'batch_evaluations_total': int(batch.evaluations.sum()),
        'compiled_seconds': min(timings[Engine.COMPILED][1:]),
        'compiled_cpu_seconds': cpu_seconds[Engine.COMPILED],
        'batch_cpu_seconds': cpu_seconds[Engine.NUMPY],
        # In a fresh process, compilation included (an empty cache), and with the cache.
        'compiled_first_call_seconds': first_call_cold,
        'compiled_first_call_cpu_seconds': first_call_cold_cpu,
        'compiled_first_call_cached_seconds': first_call_cached,
        'compiled_first_call_cached_cpu_seconds': first_call_cached_cpu,
        'compiled_first_calls_seconds': [wall for wall, _ in cold_calls],
        'compiled_first_calls_cached_seconds': [wall for wall, _ in cached_calls],
        'compiled_evaluations_median': float(np.median(compiled.evaluations)),
        'compiled_evaluations_total': int(compiled.evaluations.sum()),
        'compiled_evaluation_cpu_ns': evaluation_seconds * 1e9,
        'compiled_floor_seconds': floor_seconds,
        # The engine's CPU time over the floor's: what a loaded machine leaves untouched.
        'compiled_cpu_over_floor': (cpu_seconds[Engine.COMPILED]
                                    / (compiled.evaluations.sum() * evaluation_seconds)),
        'compiled_threads': threads,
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
          f'{section["compiled_seconds"]:.2f} s, CPU '
          f'{section["compiled_cpu_seconds"]:.1f} s (NumPy: {section["batch_cpu_seconds"]:.1f} s)'
          f'; max error {section["compiled_max_error_rad"]:.1e} rad, '
          f'{section["compiled_max_difference_rad"]:.1e} rad from NumPy')
    print(f'first call in a fresh process: {first_call_cold:.2f} s (CPU '
          f'{first_call_cold_cpu:.2f} s) with an empty cache, {first_call_cached:.2f} s (CPU '
          f"{first_call_cached_cpu:.2f} s) with numba's cache; floor "
          f'{section["compiled_evaluations_total"]:.3g} evaluations x '
          f'{section["compiled_evaluation_cpu_ns"]:.1f} ns / {threads} threads = '
          f'{floor_seconds:.2f} s ({section["compiled_seconds"] / floor_seconds:.1f}x, CPU '
          f'{section["compiled_cpu_over_floor"]:.2f}x); along '
          f'the way (at {", ".join(f"{t:g}" for t in TIMES)} s) the compiled engine is within '
          f'{along_errors[Engine.COMPILED][0]:.1e} rad and {along_errors[Engine.COMPILED][1]:.1e}'
          f' rad/s of the reference, which is within {radau_difference[0]:.1e} rad and '
          f'{radau_difference[1]:.1e} rad/s of Radau at rtol 1e-10')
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
