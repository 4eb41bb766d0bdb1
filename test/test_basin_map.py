"""``basin_map`` as a user runs it: JSON, the figure, bad input."""

import json
import subprocess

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
    document = json.loads(done.stdout)
    counts = document['counts']
    assert set(counts) == {'theta_d', 'other_equilibrium', 'joint_limit', 'not_settled'}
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
])
def test_bad_input_is_one_line_and_exit_2(config_dir, arguments, message):
    done = _run('--params-file', str(config_dir / 'paper_rig_stable.yaml'), *arguments)
    assert done.returncode == 2
    assert message in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_a_missing_parameter_file_is_named(tmp_path):
    done = _run('--params-file', str(tmp_path / 'none.yaml'))
    assert done.returncode == 2 and 'cannot read' in done.stderr
