"""design_sweep, the tool: resumable after SIGINT, its refusals, its report; shared sweeps."""

import json
import os
import re
import signal
import subprocess

from conftest import executable, wait_until
from musculo_ros.core.config import config_from_file, load_parameter_file
from musculo_ros.tools import design_sweep, sweep_dask, sweep_dataset
import psutil
import pytest

# Small sweeps: two design fields, few angles, a few perturbed rigs a design, one or
# two designs a task, so that a task runs for a fraction of a second.
SWEEP = ['--range', 'd1', '0.1', '0.3', '--range', 'd2', '0.1', '0.3', '--designs', '12',
         '--seed', '5', '--angles', '40', '--robustness', '12', '--t-end', '6']
# s: a guard against a hung sweep, no timing asserted; a resume (a cluster started, ten
# designs) took over 120 s at a load average of 15 on 2 cores.
WAIT = 300.0
# The tests that start a LocalCluster (worker processes) carry the marker `cluster`
# (pytest.ini): `make test` runs them; `pytest -m cluster` selects them, `-m 'not cluster'`
# leaves them out. The sweep, its reference run and their comparison are shared with
# test_sweep_dask.py and test_sweep_dataset.py.


def prepared(out, *extra):
    """Return (args, spec, designs) of SWEEP into ``out``, checked as the tool checks them."""
    args = design_sweep.build_parser().parse_args([*SWEEP, '--out', str(out), *extra])
    spec, designs, _ = design_sweep.prepare(args)
    return args, spec, designs


def dataset_text(out):
    """Return the dataset of ``out`` as text, for a comparison to the bit."""
    # Same code on the same inputs: the datasets must agree to the bit, NaN included
    # (repr of a float round-trips it exactly).
    return json.dumps(sweep_dataset.read_dataset(str(out)).to_pydict(), sort_keys=True)


@pytest.fixture(scope='module')
def serial(tmp_path_factory):
    # The tool's own steps, run here one chunk after another: the reference run.
    out = tmp_path_factory.mktemp('serial')
    args = design_sweep.build_parser().parse_args([*SWEEP, '--out', str(out)])
    spec, designs, inputs = design_sweep.prepare(args)
    chunk, pending = sweep_dataset.open_dataset(args, inputs, len(designs), 2)
    sweep_dask.run_serial(spec, designs, str(out), chunk, pending)
    return out


def _children(pid):
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


@pytest.mark.cluster
def test_a_resume_after_sigint_gives_the_dataset_of_an_uninterrupted_run(serial, tmp_path):
    out = tmp_path / 'sweep'
    command = [executable('design_sweep'), *SWEEP, '--out', str(out), '--chunk', '1',
               '--workers', '2']
    with open(tmp_path / 'log', 'w+') as log:
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
        assert wait_until(lambda: any(out.glob('part-*.parquet')) or process.poll() is not None,
                          timeout=WAIT)
        workers = _children(process.pid)
        process.send_signal(signal.SIGINT)
        code = process.wait(WAIT)
        log.seek(0)
        output = log.read()
    assert code == 128 + signal.SIGINT, output
    assert 'Traceback' not in output
    assert workers, 'the tool had no worker processes'
    # No worker process outlives the tool.
    assert wait_until(lambda: not any(p.is_running() and p.status() != psutil.STATUS_ZOMBIE
                                      for p in workers), timeout=WAIT), workers
    parts = len(list(out.glob('part-*.parquet')))
    assert 0 < parts < 12, output
    done = subprocess.run([*command, '--resume'], capture_output=True, text=True, timeout=WAIT)
    assert done.returncode == 0, done.stderr
    assert f'{12 - parts} to run' in done.stderr
    # Not a terminal: the plain progress line, the last one at the end.
    assert re.fullmatch(r'design_sweep: 12/12 designs, \d+ s', done.stderr.splitlines()[-1])
    assert dataset_text(out) == dataset_text(serial)


def test_a_second_run_into_the_same_directory_needs_resume_and_the_same_inputs(
        serial, capsys):
    before = {p.pid for p in _children(os.getpid())}
    assert design_sweep.main([*SWEEP, '--out', str(serial)]) == 2
    assert capsys.readouterr().err.startswith('design_sweep: error: --out')
    changed = [*SWEEP[:-1], '7', '--out', str(serial), '--resume']
    assert design_sweep.main(changed) == 2
    error = capsys.readouterr().err
    assert error.startswith('design_sweep: error: --resume') and 'robustness' in error
    assert {p.pid for p in _children(os.getpid())} <= before  # refused before any worker


@pytest.mark.parametrize('change, option', [
    (['--range', 'x9', '0', '1'], '--range'),  # a field that does not exist
    (['--range', 'd1', '0.3', '0.1'], '--range'),  # an empty range
    (['--range', 'b1', '0.3', '0.4'], '--range'),  # every geometry invalid (eq:assum2)
    (['--seed', '-1'], '--seed'),
    (['--seed', 'x'], '--seed'),
    (['--robustness', '0'], '--robustness'),
    (['--robustness', '-2'], '--robustness'),
    (['--theta-d', '3.0'], '--theta-d'),
    (['--sampling', 'random'], '--sampling'),
])
def test_bad_input_is_one_line_naming_the_argument_and_exit_2(tmp_path, capsys, change,
                                                              option):
    before = {p.pid for p in _children(os.getpid())}
    status = design_sweep.main(['--out', str(tmp_path / 'out'), *change]) \
        if option != '--sampling' else _parse_error(change, tmp_path)
    error = capsys.readouterr().err
    assert status == 2
    assert error.count('\n') == 1 and error.startswith('design_sweep: error:'), error
    assert option in error
    # Refused before any worker started, and before anything was written.
    assert {p.pid for p in _children(os.getpid())} <= before
    assert not (tmp_path / 'out').exists()


def _parse_error(change, tmp_path):
    with pytest.raises(SystemExit) as raised:
        design_sweep.main(['--out', str(tmp_path / 'out'), *change])
    return raised.value.code


def test_an_unwritable_output_is_one_line_naming_it_and_exit_2(tmp_path, capsys):
    (tmp_path / 'file').write_text('')
    assert design_sweep.main(['--out', str(tmp_path / 'file' / 'out')]) == 2
    error = capsys.readouterr().err
    assert error.count('\n') == 1 and error.startswith('design_sweep: error: --out'), error
    assert design_sweep.main(['--out', str(tmp_path / 'o'),
                              '--write-params', str(tmp_path / 'file')]) == 2
    assert capsys.readouterr().err.startswith('design_sweep: error: --write-params')


def test_the_best_designs_parameter_files_load_and_the_figures_are_written(
        serial, tmp_path, capsys):
    args, spec, designs = prepared(serial, '--write-params', str(tmp_path / 'params'),
                                   '--figures', str(tmp_path / 'figures'), '--best', '3',
                                   '--min-probability', '0')
    table = sweep_dataset.read_dataset(str(serial))
    assert design_sweep.report(args, spec, designs, table) == 0
    files = sorted((tmp_path / 'params').glob('design_*.yaml'))
    assert 1 <= len(files) <= 3
    rows = {row['design']: row for row in table.to_pylist()}
    for path in files:
        assert load_parameter_file(path)['geometry.d1'] > 0
        config = config_from_file(path)  # strict: every rig group given, nothing unknown
        row = rows[int(path.stem.split('_')[1])]
        assert (config.geometry.d1, config.geometry.d2) == (row['d1'], row['d2'])
        assert config.theta_d == spec.theta_d
    for name in ('criterion.png', 'pareto.png'):
        assert (tmp_path / 'figures' / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    printed = capsys.readouterr().out
    assert all(str(path) in printed for path in files)
