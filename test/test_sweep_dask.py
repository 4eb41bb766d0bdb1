"""sweep_dask: the chunks as Dask tasks equal a serial run, and survive a lost worker."""

import os
import signal

from conftest import wait_until
from musculo_ros.tools import sweep_dask, sweep_dataset
import pytest
from test_design_sweep import dataset_text, prepared, serial, WAIT  # noqa: F401 (a fixture)


@pytest.fixture(scope='module')
def client():
    from distributed import Client, LocalCluster
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    with Client(cluster) as dask_client:
        yield dask_client
    cluster.close()


@pytest.mark.cluster
def test_the_results_on_dask_equal_a_serial_run_on_the_same_seed(
        client, serial, tmp_path):  # noqa: F811 (the fixture imported)
    args, spec, designs = prepared(tmp_path)
    chunks = list(range(len(sweep_dataset.chunk_bounds(len(designs), 3))))
    sweep_dask.run_on_dask(client, spec, designs, str(tmp_path), 3, chunks)
    assert len(list(tmp_path.glob('part-*.parquet'))) == len(chunks)
    assert dataset_text(tmp_path) == dataset_text(serial)


@pytest.mark.cluster
def test_a_worker_killed_mid_sweep_is_replaced_and_the_results_are_complete(
        client, serial, tmp_path):  # noqa: F811 (the fixture imported)
    args, spec, designs = prepared(tmp_path)
    killed = []

    def kill_a_busy_worker(_chunk, _designs):
        if killed:
            return
        busy = [address for address, keys in client.processing().items() if keys]
        assert busy, 'no task running when the first chunk ended'
        pid = client.run(os.getpid, workers=busy[:1])[busy[0]]
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    chunks = list(range(len(designs)))
    sweep_dask.run_on_dask(client, spec, designs, str(tmp_path), 1, chunks,
                           kill_a_busy_worker)
    assert killed
    assert dataset_text(tmp_path) == dataset_text(serial)
    # The nanny started a new worker process in place of the killed one.
    assert wait_until(lambda: len(client.scheduler_info()['workers']) == 2, timeout=WAIT)
    assert killed[0] not in client.run(os.getpid).values()


def test_the_default_chunk_leaves_every_worker_at_least_chunks_per_worker_chunks(tmp_path):
    # Whatever the timed design took (a time only makes chunks smaller), and with a
    # count of designs no multiple of the chunks asked for.
    _, spec, designs = prepared(tmp_path, '--designs', '50')
    for workers in (1, 2, 3, 8):
        chunk = sweep_dask.default_chunk(spec, designs, workers)
        chunks = len(sweep_dataset.chunk_bounds(len(designs), chunk))
        assert chunks >= min(len(designs), sweep_dask.CHUNKS_PER_WORKER * workers), workers
