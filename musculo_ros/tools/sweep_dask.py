"""
The chunks of a design sweep as Dask tasks: their size, the cluster, the run.

Each chunk of designs (:mod:`musculo_ros.tools.sweep_dataset`) is one
task, :func:`musculo_ros.core.design_space.evaluate_chunk` on a worker;
the client writes each finished chunk's part as it comes, in whatever
order. :func:`run_serial` runs the same steps one chunk after another in
this process: the reference a Dask run must equal.
"""

import os
import signal
import time
import uuid

from musculo_ros.core.design_space import evaluate_chunk
from musculo_ros.tools.sweep_dataset import chunk_bounds, write_part

# A task should run for seconds: Dask's cost per task (about a millisecond of the
# scheduler's time and a round trip) is then far below 1 % of it.
TASK_SECONDS = 4.0
# Chunks a worker gets at least, so that the last ones balance. When the last task
# ends, the other W - 1 workers have been idle for up to a task each: up to
# (W - 1) / (C W) of W x wall for C chunks a worker of equal cost, half that on
# average. With 4 that is up to 12 % on 2 workers (bench_design_sweep measured 5.7 %);
# with 12 up to 4 %, under the 5 % the bench aims at, and its tasks are still seconds
# (2 designs, about 2 s).
CHUNKS_PER_WORKER = 12


def default_chunk(spec, designs, workers):
    """
    Designs per task: about TASK_SECONDS of work, measured on one design here.

    At most as many as leave every worker CHUNKS_PER_WORKER chunks (or
    one design a chunk, in a sweep of fewer designs than that).
    """
    began = time.perf_counter()
    evaluate_chunk(spec, [0], designs[:1])
    took = max(time.perf_counter() - began, 1e-4)
    by_time = max(1, round(TASK_SECONDS / took))
    by_balance = max(1, len(designs) // (CHUNKS_PER_WORKER * max(workers, 1)))
    return min(by_time, by_balance)


def run_serial(spec, designs, out, chunk, pending, on_part=None):
    """Evaluate the chunks ``pending`` one after another here, writing each part."""
    for k in pending:
        start, stop = chunk_bounds(len(designs), chunk)[k]
        write_part(out, spec.space, k, evaluate_chunk(spec, range(start, stop),
                                                      designs[start:stop]))
        if on_part is not None:
            on_part(k, stop - start)


def run_on_dask(client, spec, designs, out, chunk, pending, on_part=None):
    """
    Evaluate the chunks ``pending`` as Dask tasks on ``client``, writing each part as it ends.

    A task whose worker dies is rescheduled by the scheduler (up to its
    ``allowed-failures``); the parts come out whatever the order.
    """
    from distributed import as_completed
    bounds = chunk_bounds(len(designs), chunk)
    spec_future = client.scatter(spec, broadcast=True)
    run = uuid.uuid4().hex[:8]
    futures = {}
    for k in pending:
        start, stop = bounds[k]
        future = client.submit(evaluate_chunk, spec_future, list(range(start, stop)),
                               designs[start:stop], key=f'design-chunk-{run}-{k:05d}',
                               retries=0)
        futures[future] = k
    try:
        for future in as_completed(list(futures)):
            k = futures[future]
            write_part(out, spec.space, k, future.result())
            future.release()
            if on_part is not None:
                on_part(k, bounds[k][1] - bounds[k][0])
    except BaseException:
        client.cancel(list(futures), force=True)
        raise


def start_cluster(scheduler, workers):
    """Return (client, cluster or None) for ``scheduler``'s address or an embedded LocalCluster."""
    import logging
    from distributed import Client, LocalCluster
    if scheduler is not None:
        return Client(scheduler, timeout='20s'), None
    workers = workers or os.cpu_count() or 1
    # The workers ignore SIGINT (inherited through exec): Ctrl-C on a terminal reaches
    # the whole process group, and the tool, not each worker, decides what stops.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=':0', silence_logs=logging.ERROR)
    finally:
        signal.signal(signal.SIGINT, previous)
    return Client(cluster), cluster
