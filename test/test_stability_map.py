"""``stability_map`` as a user runs it: JSON, the figure, bad input."""

from dataclasses import replace
import json
import subprocess

from conftest import executable
from musculo_ros.core.config import config_from_file
from musculo_ros.core.stability import check_theorem
from musculo_ros.tools import stability_map
import numpy as np
import pytest

TIMEOUT = 120


def _run(*args):
    return subprocess.run([executable('stability_map'), *args], capture_output=True, text=True,
                          timeout=TIMEOUT)


def test_json_summarises_the_map_and_the_figure_is_a_png(config_dir, tmp_path):
    figure = tmp_path / 'map.png'
    params = str(config_dir / 'paper_rig_stable.yaml')
    done = _run('--params-file', params, '--sweep', 'd1,d2', '0.005', '0.4',
                '--grid', '60', '25', '--out', str(figure), '--json')
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    assert document['parameters'] == ['d1', 'd2']
    assert document['values_m'] == {'low': 0.005, 'high': 0.4, 'count': 25}
    assert document['theta_d_rad']['count'] == 60
    assert sum(document['fractions'].values()) == pytest.approx(1.0)
    assert len(document['rows']) == 25
    assert document['file_values_m'] == {'d1': 0.198, 'd2': 0.28}
    # At the file's theta_d, thm:sc holds exactly for the values it reports.
    config = config_from_file(params)
    target = document['at_theta_d']
    assert target['theta_d_rad'] == config.theta_d
    values = np.linspace(0.005, 0.4, 25)
    for value in values:
        geometry = replace(config.geometry, d1=value, d2=value)
        holds = check_theorem(geometry, config.theta_d, config.analysis_theta0).holds
        inside = any(lo <= value <= hi for lo, hi in target['theorem_m'])
        assert holds == inside, value
    data = figure.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    width, height = int.from_bytes(data[16:20], 'big'), int.from_bytes(data[20:24], 'big')
    assert (width, height) == (1050, 1170)  # 3.5 x 3.9 in (a paper column) at 300 dpi


def test_text_output_names_the_sweep_and_the_regions(config_dir):
    done = _run('--params-file', str(config_dir / 'paper_rig_stable.yaml'), '--sweep', 'b1',
                '-0.3', '0.4', '--grid', '20', '20')
    assert done.returncode == 0, done.stderr
    assert 'b1 over [-0.3, 0.4] m (20 values)' in done.stdout
    assert 'invalid_geometry' in done.stdout and 'stable_theorem' in done.stdout


@pytest.mark.parametrize('arguments, message', [
    (['--sweep', 'd3', '0.1', '0.2'], "--sweep: unknown geometry parameter 'd3'"),
    (['--sweep', 'd1,d2', '0.2', '0.2'], '--sweep: LO must be below HI'),
    (['--sweep', 'd1', '0.3', '0.1'], '--sweep: LO must be below HI'),
    (['--sweep', 'l1', '-0.1', '0.2'], '--sweep: l1 is a length: LO must be positive'),
    (['--sweep', 'd1', 'x', '0.2'], '--sweep: LO and HI must be numbers in m'),
    (['--sweep', 'd1', '0.1', '0.2', '--grid', '1', '10'],
     '--grid: N and M must lie in [2, 2000]'),
    (['--sweep', 'd1', '0.1', '0.2', '--out', 'map.jpg'], '--out: must name a .png file'),
    # Refused before the map is computed, not after.
    (['--sweep', 'd1', '0.1', '0.2', '--out', '/nonexistent/map.png'],
     '--out: cannot write /nonexistent/map.png: no directory /nonexistent'),
])
def test_bad_input_is_one_line_and_exit_2(config_dir, capsys, arguments, message):
    # In this process (main() as the console script calls it): a process each
    # would cost seconds of start-up; the one below shows the real exit status.
    status = stability_map.main(['--params-file', str(config_dir / 'paper_rig_stable.yaml'),
                                 *arguments])
    out, err = capsys.readouterr()
    assert status == 2
    assert err.startswith('stability_map: error: ') and message in err
    assert len(err.strip().splitlines()) == 1, err
    assert out == ''


def test_a_missing_parameter_file_is_named(tmp_path):
    missing = tmp_path / 'none.yaml'
    done = _run('--params-file', str(missing), '--sweep', 'd1', '0.1', '0.2')
    assert done.returncode == 2
    assert f'params_file: cannot read {missing}' in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
