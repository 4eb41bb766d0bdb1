"""``basin_map`` as a user runs it: JSON, the figure, bad input, a stop in the middle."""

import fcntl
import json
import os
import pty
import select
import signal
import struct
import subprocess
import termios
import time

from conftest import executable
import pytest

TIMEOUT = 300


def _run(*args):
    return subprocess.run([executable('basin_map'), *args], capture_output=True, text=True,
                          timeout=TIMEOUT)


def test_json_counts_the_grid_and_gives_the_fraction(config_dir, tmp_path):
    figure = tmp_path / 'basin.png'
    done = _run('--params-file', str(config_dir / 'paper_rig_unstable.yaml'), '--theta-d',
                '-0.8', '--grid', '16', '12', '--omega-max', '3', '--t-end', '20',
                '--out', str(figure), '--json')
    assert done.returncode == 0, done.stderr
    assert done.stderr == ''  # no progress bar off a terminal
    document = json.loads(done.stdout)
    counts = document['counts']
    assert set(counts) == {'theta_d', 'equilibrium', 'joint_limit', 'moving', 'elsewhere',
                           'unknown'}
    assert sum(counts.values()) == 16 * 12
    assert document['fraction'] == pytest.approx(counts['theta_d'] / (16 * 12))
    assert 0.0 < document['fraction'] < 1.0
    data = figure.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    width, height = int.from_bytes(data[16:20], 'big'), int.from_bytes(data[20:24], 'big')
    assert (width, height) == (960, 660)  # 6.4 x 4.4 in at 150 dpi


@pytest.mark.parametrize('arguments, message', [
    (['--grid', '1', '10'], '--grid: N and M must lie in [2, 4000]'),
    (['--t-end', '-1'], '--t-end: must lie in (0, 1000] s'),
    (['--omega-max', 'nan'], '--omega-max: must be positive'),
    (['--theta-d', '3.0'], 'theta_d: must lie inside the joint range'),
    (['--out', 'basin.jpg'], '--out: must name a .png file'),
    # Refused before the simulation (which would take a while on the default grid).
    (['--out', '/nonexistent/basin.png'],
     '--out: cannot write /nonexistent/basin.png: no directory /nonexistent'),
    (['--grid', '4000', '4000'], '--grid: 4000 x 4000 states of 10 s are 1.6e+08 '
                                 'trajectory-seconds, more than the limit of 1e+07'),
    (['--grid', '1000', '1000', '--t-end', '10.5'], 'pass --force to run them'),
])
def test_bad_input_is_one_line_and_exit_2(config_dir, arguments, message):
    done = _run('--params-file', str(config_dir / 'paper_rig_stable.yaml'), *arguments)
    assert done.returncode == 2
    assert message in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_a_missing_parameter_file_is_named(tmp_path):
    done = _run('--params-file', str(tmp_path / 'none.yaml'))
    assert done.returncode == 2 and 'cannot read' in done.stderr


@pytest.mark.parametrize('number', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_in_the_engine_ends_a_forced_large_grid(config_dir, number):
    # On a terminal the progress bar shows once the grid has run 2 s in the engine:
    # the signal is sent then, and must end the tool as it ends every tool (128 +
    # the signal), at once rather than at the end of the grid, without a traceback.
    primary, secondary = pty.openpty()
    # A terminal of 80 columns (a new pty has none, where tqdm draws nothing).
    fcntl.ioctl(secondary, termios.TIOCSWINSZ, struct.pack('HHHH', 24, 80, 0, 0))
    process = subprocess.Popen(
        [executable('basin_map'), '--params-file', str(config_dir / 'paper_rig_stable.yaml'),
         '--grid', '1200', '1200', '--force', '--json'],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=secondary)
    os.close(secondary)
    terminal = b''
    try:
        deadline = time.monotonic() + 120.0
        while b'/1440000' not in terminal:  # the bar: done/total trajectories
            assert process.poll() is None, terminal.decode(errors='replace')
            assert time.monotonic() < deadline, terminal.decode(errors='replace')
            if select.select([primary], [], [], 0.5)[0]:
                terminal += os.read(primary, 4096)
        process.send_signal(number)
        # A hang guard only (the whole grid takes minutes); no time is asserted.
        deadline = time.monotonic() + 60.0
        while process.poll() is None and time.monotonic() < deadline:
            if select.select([primary], [], [], 0.2)[0]:
                try:
                    terminal += os.read(primary, 4096)
                except OSError:  # the tool has closed its end
                    break
        status = process.wait(timeout=max(deadline - time.monotonic(), 1.0))
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        os.close(primary)
    stdout = process.stdout.read()
    process.stdout.close()
    assert status == 128 + number, terminal.decode(errors='replace')
    assert stdout == b''  # stopped in the middle: no result
    assert b'Traceback' not in terminal
