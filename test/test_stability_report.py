"""The installed ``stability_report`` executable, run as ``ros2 run`` would run it."""

import json
import math
import subprocess

from conftest import executable, PAPER_CASES
import pytest


def run_report(*args):
    return subprocess.run([executable('stability_report'), *args], capture_output=True,
                          text=True, timeout=60)


@pytest.mark.parametrize('case', PAPER_CASES)
def test_json_report_of_each_paper_case(config_dir, case):
    result = run_report('--params-file', str(config_dir / f'{case}.yaml'), '--json')
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    for key in ('theta_d', 'tensions', 'tensions_positive', 'assumptions', 'theorem', 'exact',
                'equilibria', 'basin'):
        assert key in report
    assert report['theta_d'] == pytest.approx(math.pi / 12)
    assert report['tensions'][0] == pytest.approx(7.84)
    assert report['tensions_positive'] is True
    assert report['assumptions'] == {'holds': True, 'violations': []}
    assert set(report['theorem']) >= {'holds', 'interval', 'theta0'}
    assert set(report['exact']) >= {'stiffness', 'verdict', 'eigenvalues', 'stable_intervals'}
    stable = case.endswith('_stable')
    assert report['theorem']['holds'] is stable
    assert report['exact']['verdict'] == ('asymptotically_stable' if stable else 'unstable')
    assert (report['exact']['stiffness'] > 0) is stable
    assert (report['basin'] is not None) is stable
    assert all(set(e) >= {'theta', 'stable'} for e in report['equilibria'])


def test_text_report_names_every_condition(config_dir):
    result = run_report('--params-file', str(config_dir / 'paper_rig_unstable.yaml'))
    assert result.returncode == 0, result.stderr
    text = result.stdout
    for label in ('ifpcond', 'Theta_11', 'Theta_12', 'Theta_21', 'Theta_22', 'thm:sc',
                  "P''(theta_d)", 'unstable', 'Equilibria', 'Basin', 'F1 = 7.8400 N'):
        assert label in text
    assert 'FAIL' in text


def test_theta_d_override(config_dir):
    result = run_report('--params-file', str(config_dir / 'paper_sim_unstable.yaml'),
                        '--theta-d', '0.7', '--json')
    report = json.loads(result.stdout)
    assert report['theta_d'] == 0.7
    assert report['exact']['verdict'] == 'asymptotically_stable'


def _write(tmp_path, text):
    path = tmp_path / 'case.yaml'
    path.write_text(text)
    return str(path)


def _variant(config_dir, tmp_path, old, new):
    text = (config_dir / 'paper_rig_stable.yaml').read_text()
    assert old in text
    return _write(tmp_path, text.replace(old, new, 1))


BAD_FILES = [
    ('L0: 0.285', 'L0: 0.080', 'geometry.b1: eq:assum2'),
    ('b2: 0.005', 'b2: 0.300', 'geometry.b2: eq:assum2'),
    ('l1: 0.099', 'l1: 0.049497474683058325', 'geometry.l1: eq:assum1'),
    ('d1: 0.198', 'd1: -0.198', 'geometry.d1: must lie in'),
    ('d1: 0.198', 'd1: abc', 'geometry.d1: must be a floating-point number'),
    ('d1: 0.198', 'd1: 1', 'geometry.d1: must be a floating-point number'),
    ('d1: 0.198', 'd1: .nan', 'geometry.d1: must be finite'),
    ('      d1: 0.198', '      d_1: 0.198', 'geometry.d_1: unknown parameter'),
    ('      s2: 0.035                # 35.0 mm\n', '', 'geometry.s2: is missing'),
    ('theta0: 0.0 ', 'theta0: 0.9 ', 'analysis.theta0: must lie in'),
    ('theta0: 0.0 ', 'theta0: 0.7853981633974483 ', 'analysis.theta0: theta01'),
    ('viscosity: 0.1 ', 'viscosity: 0.0 ', 'dynamics.viscosity: must be positive'),
    ('theta_d: 0.2617993877991494', 'theta_d: 2.0', 'theta_d: must lie inside the joint range'),
]


@pytest.mark.parametrize('old,new,message', BAD_FILES)
def test_bad_values_give_one_clear_line(config_dir, tmp_path, old, new, message):
    result = run_report('--params-file', _variant(config_dir, tmp_path, old, new))
    assert result.returncode == 2
    assert result.stdout == ''
    assert result.stderr.count('\n') == 1, result.stderr
    assert message in result.stderr
    assert 'Traceback' not in result.stderr


@pytest.mark.parametrize('text,message', [
    (None, 'params_file: cannot read'),
    ('a: [unclosed', 'params_file: '),
    ('just a string', 'params_file: '),
    ('/**:\n  parameters: {}\n', 'params_file: '),
])
def test_unreadable_or_foreign_files(tmp_path, text, message):
    path = str(tmp_path / 'missing.yaml') if text is None else _write(tmp_path, text)
    result = run_report('--params-file', path)
    assert result.returncode == 2
    assert message in result.stderr and result.stderr.count('\n') == 1
    assert 'Traceback' not in result.stderr


def test_bad_theta_d_argument(config_dir):
    result = run_report('--params-file', str(config_dir / 'paper_rig_stable.yaml'),
                        '--theta-d', 'nan')
    assert result.returncode == 2 and 'theta_d: must be finite' in result.stderr
    result = run_report('--params-file', str(config_dir / 'paper_rig_stable.yaml'),
                        '--theta-d', 'x')
    assert result.returncode == 2 and 'Traceback' not in result.stderr
