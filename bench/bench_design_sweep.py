"""
design_sweep on Dask: designs and trajectories a second at 1 and 2 workers, and Dask's cost.

    python bench/bench_design_sweep.py [--designs 48] [--robustness 200] [--repeats 2]
        [--results bench/results.json]

Run inside the install tree. The workload is the README's sweep, cut
short: the first ``--designs`` Sobol designs (seed 0) of the default
design space (d1, d2, b1, b2) on the rig's own case, each with
``--robustness`` perturbed rigs simulated for 10 s, run by the tool's own
steps (:func:`musculo_ros.tools.sweep_dask.run_on_dask`: one task a
chunk, each finished chunk written as a Parquet part by the client) on an
embedded ``LocalCluster(processes=True, threads_per_worker=1)`` of 1 and
of 2 workers, both started first and then used in turn (1, 2, 1, 2 ...)
so that a change in the machine's load falls on both; the best of
``--repeats`` runs each. The chunk size is the tool's default for 2
workers (:func:`~musculo_ros.tools.sweep_dask.default_chunk`), the same
for both, so that they run the same tasks.

Measured, for each worker count:

- the sweep's wall time on started workers (the cluster's start and the
  workers' first imports are timed apart: a sweep pays them once), and
  from it designs/s and trajectories/s (the perturbed rigs integrated);
- the tasks' own compute time (the workers' ``compute`` spans of
  distributed's task stream) and the workers' CPU seconds;
- **Dask overhead**: W x wall minus the tasks' compute time, as a share of
  W x wall: everything in which a worker is not computing a task (the
  scheduler, the transfers and (de)serialisation, the client writing the
  parts, and workers idle at the end for want of a task); split into the
  idle tail (from a worker's last task's end to the sweep's end) and the
  rest, per task;
- the round trip of an empty task (submitted one at a time, the result
  awaited), and the scheduler's throughput of empty tasks (many submitted
  at once), on the 2-worker cluster;
- the client's cost of a part: a chunk's result in bytes (pickled) and
  the time to write it as Parquet.

From these, a **projection** for N workers (not a measurement): N times
one worker's rate, up to the first of two limits, the scheduler (one task
a ``1 / empty-task throughput`` s) and the client (one part written a
part-write time), each of which serves the tasks of all workers one
after another. Goals: at least 1.8x from the second worker, and under 5 %
of the wall time in Dask overhead at the default chunk size.

Writes section ``design_sweep`` of the results file, with the machine, the
date, the load average and the CPU the other processes of the machine
used meanwhile (a loaded machine makes the second worker's figure mean
little: the CPU seconds a design then say whether the work itself grew).
"""

import argparse
import logging
import os
import pickle
import statistics
import tempfile
import time

from machine import (cpu_seconds, load_average, machine_info, other_cpu_seconds,
                     process_cpu_seconds, utc_now)
from musculo_ros.core.design_space import evaluate_chunk
from musculo_ros.tools import design_sweep, sweep_dask, sweep_dataset
from results import check_source_tree, DEFAULT_PATH, write_section

WORKERS = (1, 2)
EMPTY_ROUND_TRIPS = 50
EMPTY_BATCH = 400
PART_WRITES = 5
PROJECTED_WORKERS = (2, 8, 32, 128, 512, 2048)
GOAL_SPEEDUP = 1.8
GOAL_OVERHEAD_PERCENT = 5.0


def _nothing(value):
    return value


def _import_the_work():
    # What a worker's first task would import when it unpickles the spec.
    import musculo_ros.core.design_space  # noqa: F401
    import scipy.optimize  # noqa: F401
    return os.getpid()


def _start(workers):
    """Start an embedded cluster as the tool does; return (client, cluster, seconds)."""
    from distributed import Client, LocalCluster
    began = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=':0', silence_logs=logging.ERROR)
    client = Client(cluster)
    client.wait_for_workers(workers, timeout=120)
    return client, cluster, time.perf_counter() - began


def _warm(client):
    """Import the work on every worker; return (seconds, {address: pid})."""
    began = time.perf_counter()
    pids = client.run(_import_the_work)
    return time.perf_counter() - began, pids


def _sweep(client, spec, designs, chunk, pids):
    """Run the sweep once on ``client``; return its figures."""
    from distributed import get_task_stream
    tasks = len(sweep_dataset.chunk_bounds(len(designs), chunk))
    workers = len(pids)
    ours = {os.getpid(), *pids.values(), *_children()}
    with tempfile.TemporaryDirectory(prefix='bench_design_sweep-') as out:
        snapshot, worker_cpu = process_cpu_seconds(), _cpu(pids)
        client_cpu = time.process_time()
        with get_task_stream(client) as stream:
            began_wall, began = time.time(), time.perf_counter()
            sweep_dask.run_on_dask(client, spec, designs, out, chunk, list(range(tasks)))
            wall = time.perf_counter() - began
            ended_wall = began_wall + wall
        client_cpu = time.process_time() - client_cpu
        worker_cpu = _cpu(pids) - worker_cpu
        others = other_cpu_seconds(snapshot, process_cpu_seconds(), ours)
        table = sweep_dataset.read_dataset(out)
    rigs = sum(table.column('rigs').to_pylist())
    refused = sum(table.column('invalid_rigs').to_pylist())
    spans = {}
    for task in stream.data:
        for span in task['startstops']:
            if span['action'] == 'compute':
                spans.setdefault(task['worker'], []).append((span['start'], span['stop']))
    compute = sum(stop - start for found in spans.values() for start, stop in found)
    # A worker that ran no task was idle all along.
    tail = sum(ended_wall - max((stop for _, stop in spans.get(address, ())),
                                default=began_wall) for address in pids)
    overhead = workers * wall - compute
    return {
        'workers': workers, 'tasks': tasks, 'wall_s': wall,
        'designs_per_s': len(designs) / wall,
        'trajectories': rigs - refused, 'trajectories_per_s': (rigs - refused) / wall,
        'task_compute_s': compute, 'task_compute_mean_s': compute / max(tasks, 1),
        'worker_cpu_s': worker_cpu, 'worker_cpu_per_design_s': worker_cpu / len(designs),
        'client_cpu_s': client_cpu,
        'dask_overhead_s': overhead,
        'dask_overhead_percent': 100.0 * overhead / (workers * wall),
        'idle_tail_s': tail, 'idle_tail_percent': 100.0 * tail / (workers * wall),
        'overhead_per_task_s': (overhead - tail) / max(tasks, 1),
        'cpu_others_percent_of_core': 100.0 * others / wall,
    }


def _cpu(pids):
    return sum(cpu_seconds(pid) for pid in pids.values())


def _children():
    """Return the pids of this process's children (the workers, multiprocessing's tracker)."""
    found = set()
    for entry in os.listdir('/proc'):
        try:
            with open(f'/proc/{entry}/stat') as stat:
                parent = int(stat.read().rsplit(')', 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if parent == os.getpid():
            found.add(int(entry))
    return found


def _empty_tasks(client):
    """Return (round trip s of one empty task, empty tasks a second submitted at once)."""
    client.submit(_nothing, -1, pure=False).result()
    trips = []
    for k in range(EMPTY_ROUND_TRIPS):
        began = time.perf_counter()
        client.submit(_nothing, k, pure=False).result()
        trips.append(time.perf_counter() - began)
    began = time.perf_counter()
    futures = client.map(_nothing, range(EMPTY_BATCH), pure=False)
    client.gather(futures)
    throughput = EMPTY_BATCH / (time.perf_counter() - began)
    del futures
    return statistics.median(trips), throughput


def _part_cost(spec, designs, chunk):
    """Return (bytes of one chunk's result pickled, seconds to write it as a part)."""
    columns = evaluate_chunk(spec, range(chunk), designs[:chunk])
    size = len(pickle.dumps(columns, protocol=pickle.HIGHEST_PROTOCOL))
    with tempfile.TemporaryDirectory(prefix='bench_design_sweep-') as out:
        sweep_dataset.write_part(out, spec.space, 0, columns)  # pyarrow's first call
        began = time.perf_counter()
        for k in range(PART_WRITES):
            sweep_dataset.write_part(out, spec.space, k + 1, columns)
        write = (time.perf_counter() - began) / PART_WRITES
    return size, write


def projection(one_worker_designs_per_s, chunk, scheduler_tasks_per_s, part_write_s):
    """
    Return the projected designs/s for PROJECTED_WORKERS workers, and what limits each.

    N workers give N x one worker's rate until the tasks come faster than
    the scheduler hands them out or the client writes their parts; the
    smaller of the two is the ceiling.
    """
    limits = {'scheduler': scheduler_tasks_per_s * chunk,
              'client_writes': chunk / part_write_s}
    rows = []
    for workers in PROJECTED_WORKERS:
        linear = workers * one_worker_designs_per_s
        limit, ceiling = min(limits.items(), key=lambda item: item[1])
        rows.append({'workers': workers, 'designs_per_s': min(linear, ceiling),
                     'limited_by': 'workers' if linear <= ceiling else limit})
    return rows, limits


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--designs', type=int, default=48,
                        help='the first N Sobol designs of the default space (default 48)')
    parser.add_argument('--robustness', type=int, default=200,
                        help='perturbed rigs a design (default 200, the README sweep)')
    parser.add_argument('--repeats', type=int, default=2,
                        help='runs of each worker count, the best kept (default 2)')
    parser.add_argument('--results', default=DEFAULT_PATH)
    args = parser.parse_args(argv)
    check_source_tree(args.results)
    # The scheduler runs in this process: its INFO lines (clients, workers coming and
    # going) would bury the figures.
    logging.getLogger('distributed').setLevel(logging.ERROR)
    load, date = load_average(), utc_now()
    tool_args = design_sweep.build_parser().parse_args([
        '--designs', str(args.designs), '--robustness', str(args.robustness),
        '--out', os.path.join(tempfile.gettempdir(), 'bench_design_sweep-unused')])
    spec, designs, _ = design_sweep.prepare(tool_args)
    chunk = sweep_dask.default_chunk(spec, designs, max(WORKERS))
    part_bytes, part_write = _part_cost(spec, designs, chunk)
    clusters = {}
    try:
        for workers in WORKERS:
            client, cluster, start = _start(workers)
            clusters[workers] = {'client': client, 'cluster': cluster, 'start_s': start}
            clusters[workers]['warm_s'], clusters[workers]['pids'] = _warm(client)
        runs = {workers: [] for workers in WORKERS}
        for _ in range(args.repeats):
            for workers in WORKERS:
                found = clusters[workers]
                runs[workers].append(_sweep(found['client'], spec, designs, chunk,
                                            found['pids']))
                print(f'{workers} worker(s): {runs[workers][-1]["wall_s"]:.1f} s', flush=True)
        round_trip, empty_per_s = _empty_tasks(clusters[max(WORKERS)]['client'])
    finally:
        for found in clusters.values():
            found['client'].close()
            found['cluster'].close()
    best = {workers: min(found, key=lambda run: run['wall_s']) for workers, found in runs.items()}
    one, two = best[1], best[2]
    speedup = one['wall_s'] / two['wall_s']
    rows, limits = projection(one['designs_per_s'], chunk, empty_per_s, part_write)
    section = {
        'machine': machine_info(), 'date': date, 'load_average_at_start': load,
        'load_average_at_end': load_average(),
        'settings': {'designs': args.designs, 'robustness': args.robustness,
                     'repeats': args.repeats, 'sampling': 'sobol', 'seed': 0,
                     'ranges': 'the default (d1, d2, b1, b2)', 't_end_s': spec.robustness.t_end,
                     'case': 'config/paper_rig_stable.yaml', 'chunk': chunk,
                     'tasks': len(sweep_dataset.chunk_bounds(len(designs), chunk)),
                     'task_seconds_aimed': sweep_dask.TASK_SECONDS,
                     'chunks_per_worker': sweep_dask.CHUNKS_PER_WORKER},
        'cluster_start_s': {str(w): clusters[w]['start_s'] for w in WORKERS},
        'worker_first_imports_s': {str(w): clusters[w]['warm_s'] for w in WORKERS},
        'runs': {str(w): found for w, found in runs.items()},
        'best': {str(w): found for w, found in best.items()},
        'speedup_second_worker': speedup,
        'efficiency_second_worker': speedup / 2.0,
        'cpu_per_design_ratio_two_to_one': (two['worker_cpu_per_design_s']
                                            / one['worker_cpu_per_design_s']),
        'dask_overhead_percent_two_workers': two['dask_overhead_percent'],
        'empty_task_round_trip_s': round_trip,
        'empty_tasks_per_s': empty_per_s,
        'part_bytes': part_bytes, 'part_bytes_per_design': part_bytes / chunk,
        'part_write_s': part_write,
        'projection': rows,
        'projection_limits_designs_per_s': limits,
        'goals': {'speedup_second_worker': GOAL_SPEEDUP,
                  'dask_overhead_percent': GOAL_OVERHEAD_PERCENT},
        'cpu_others_percent_of_core': max(run['cpu_others_percent_of_core']
                                          for found in runs.values() for run in found),
    }
    write_section('design_sweep', section, args.results)
    for workers, run in best.items():
        print(f'{workers} worker(s), {run["tasks"]} tasks of {chunk} designs: '
              f'{run["wall_s"]:.1f} s, {run["designs_per_s"]:.2f} designs/s, '
              f'{run["trajectories_per_s"]:.0f} trajectories/s; Dask overhead '
              f'{run["dask_overhead_percent"]:.1f} % of W x wall (idle tail '
              f'{run["idle_tail_percent"]:.1f} %, {1e3 * run["overhead_per_task_s"]:.0f} ms a '
              f'task otherwise); worker CPU {run["worker_cpu_per_design_s"]:.2f} s a design; '
              f'others {run["cpu_others_percent_of_core"]:.0f} % of a core')
    print(f'second worker: {speedup:.2f}x (goal {GOAL_SPEEDUP}x); Dask overhead at 2 workers '
          f'{two["dask_overhead_percent"]:.1f} % (goal < {GOAL_OVERHEAD_PERCENT:g} %); empty '
          f'task round trip {1e3 * round_trip:.1f} ms, {empty_per_s:.0f} empty tasks/s; a part '
          f'{part_bytes / 1e3:.1f} kB, written in {1e3 * part_write:.1f} ms')
    print('projection (not measured): ' + ', '.join(
        f'{row["workers"]} workers {row["designs_per_s"]:.3g} designs/s ({row["limited_by"]})'
        for row in rows) + f' (load average at start {load}, at end {load_average()})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
