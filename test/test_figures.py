"""The paper's figures: valid PNGs of the stated size, no pyplot, the paper's cases and the CLI."""

import json
import math
import struct
import subprocess
import sys

from conftest import REPO
import matplotlib
import matplotlib.image
import matplotlib.text
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import commanded_tensions, potential, potential_slope
from musculo_ros.core.stability import equilibria, resolve_theta0, theorem_interval
from musculo_ros.tools import figures
import numpy as np
import pytest

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


def png_size(path):
    """Return (width, height) from the IHDR chunk, which must come first."""
    with open(path, 'rb') as stream:
        head = stream.read(24)
    assert head[:8] == PNG_SIGNATURE, f'{path} is not a PNG'
    length, kind = struct.unpack('>I4s', head[8:16])
    assert kind == b'IHDR' and length == 13
    return struct.unpack('>II', head[16:24])


def assert_drawn_png(path, size):
    assert png_size(path) == size
    pixels = matplotlib.image.imread(path)
    assert pixels.shape[:2] == (size[1], size[0])
    assert pixels[..., :3].std() > 0.05  # not a blank canvas


def _case(paper_config, name):
    config = paper_config(name)
    tensions = commanded_tensions(config.geometry, config.theta_d,
                                  config.control.muscle1_tension, config.control.max_tension)
    return config, tensions


def png_dpi(path):
    """Return (x, y) in dots per inch from the pHYs chunk (metres unit)."""
    with open(path, 'rb') as stream:
        data = stream.read()
    at = 8
    while at < len(data):
        length, kind = struct.unpack('>I4s', data[at:at + 8])
        if kind == b'pHYs':
            x, y, unit = struct.unpack('>IIB', data[at + 8:at + 17])
            assert unit == 1, 'pHYs not in pixels per metre'
            return x * 0.0254, y * 0.0254
        at += 12 + length
    raise AssertionError(f'{path} has no pHYs chunk')


def _drawn(monkeypatch):
    """Return a list that gets every Figure the figures module saves."""
    figures_saved = []
    save = figures._save

    def keep(figure, path):
        figures_saved.append(figure)
        return save(figure, path)
    monkeypatch.setattr(figures, '_save', keep)
    return figures_saved


def test_the_files_are_a_column_wide_at_300_dpi_with_8_pt_text(paper_config, tmp_path,
                                                               monkeypatch):
    drawn = _drawn(monkeypatch)
    config = paper_config('paper_rig_unstable')
    t = np.linspace(0.0, 1.0, 11)
    paths = [figures.rig_figure(tmp_path / 'r.png', config.geometry, config.theta_d,
                                config.theta0, title='rig'),
             figures.motion_figure(tmp_path / 'm.png', t, 0.2 + 0.01 * t, 0.2, 0.0, 1.0)]
    for path, height_in in zip(paths, (3.5, 3.0)):
        dpi = png_dpi(path)
        assert dpi == pytest.approx((300.0, 300.0), abs=0.01)
        width, height = png_size(path)
        assert (width / dpi[0], height / dpi[1]) == pytest.approx((3.5, height_in),
                                                                  abs=1 / 300)
    for figure in drawn:
        texts = [text for text in figure.findobj(matplotlib.text.Text) if text.get_text()]
        assert texts and min(text.get_fontsize() for text in texts) >= 8.0


def test_the_drawn_potential_is_the_models(paper_config, tmp_path, monkeypatch):
    drawn = _drawn(monkeypatch)
    config, tensions = _case(paper_config, 'paper_rig_unstable')
    dynamics = config.dynamics
    found = equilibria(config.geometry, tensions, dynamics.theta_min, dynamics.theta_max,
                       dynamics.penalty_epsilon)
    figures.potential_figure(tmp_path / 'p.png', config.geometry, tensions, config.theta_d,
                             dynamics.theta_min, dynamics.theta_max, found, None)
    lines = drawn[0].axes[0].get_lines()
    curve, = (line for line in lines if line.get_label() == r'$P(\theta)$')
    theta = np.asarray(curve.get_xdata())
    assert theta[0] < dynamics.theta_min and theta[-1] > dynamics.theta_max  # the margin
    millijoules = 1e3 * potential(config.geometry, theta, config.theta_d, tensions)
    np.testing.assert_allclose(curve.get_ydata(), millijoules, rtol=0.0,
                               atol=1e-12 * np.abs(millijoules).max())
    target, = (line for line in lines if line.get_label() == r'$\theta_d$')
    assert np.all(np.asarray(target.get_xdata()) == config.theta_d)
    # A marker on every equilibrium, on the curve, and the model's equilibria there.
    markers = [line for line in lines if line.get_linestyle() == 'None']
    assert len(markers) == len(found) == 3
    for marker, equilibrium in zip(markers, found):
        (x,), (y,) = marker.get_xdata(), marker.get_ydata()
        assert x == equilibrium.theta
        assert y == pytest.approx(np.interp(x, theta, millijoules),
                                  abs=1e-3 * np.ptp(millijoules))
    interior = [e.theta for e in found if e.kind == 'interior']
    assert np.all(np.abs(potential_slope(config.geometry, interior, tensions)) < 1e-9)


def test_the_drawn_rig_is_the_models_at_theta_d_and_theta0(paper_config, tmp_path,
                                                           monkeypatch):
    drawn = _drawn(monkeypatch)
    config = paper_config('paper_rig_unstable')
    geometry = config.geometry
    figures.rig_figure(tmp_path / 'r.png', geometry, config.theta_d, config.theta0,
                       link_length=0.11)
    lines = drawn[0].axes[0].get_lines()
    for alpha, theta in ((1.0, config.theta_d), (0.3, config.theta0)):
        expected = 1e3 * geometry.segment_lengths(theta)  # mm, in model.SEGMENTS order
        for muscle in (1, 2):
            path, = (line for line in lines if line.get_label() == f'muscle {muscle}'
                     and line.get_alpha() == alpha)
            points = np.column_stack([path.get_xdata(), path.get_ydata()])
            drawn_lengths = np.hypot(*np.diff(points, axis=0).T)
            np.testing.assert_allclose(drawn_lengths, expected[2 * muscle - 2:2 * muscle],
                                       rtol=0.0, atol=1e-9)  # mm: 1e-12 m
        link = [line for line in lines if line.get_linewidth() == 2.2
                and line.get_alpha() == alpha and len(line.get_xdata()) == 2]
        (x0, x1), (y0, y1) = link[0].get_xdata(), link[0].get_ydata()
        assert (x0, y0) == (0.0, 0.0)
        assert math.atan2(y1, x1) == pytest.approx(theta, abs=1e-12)
        assert math.hypot(x1, y1) == pytest.approx(110.0, rel=1e-12)


@pytest.mark.parametrize('name', ['paper_rig_unstable'])  # all three kinds of equilibria
def test_potential_figure_is_a_png_of_the_plot_size(paper_config, tmp_path, name):
    config, tensions = _case(paper_config, name)
    dynamics = config.dynamics
    found = equilibria(config.geometry, tensions, dynamics.theta_min, dynamics.theta_max,
                       dynamics.penalty_epsilon)
    interval = theorem_interval(config.geometry, resolve_theta0(config.geometry))
    path = figures.potential_figure(tmp_path / 'p.png', config.geometry, tensions,
                                    config.theta_d, dynamics.theta_min, dynamics.theta_max,
                                    found, interval, title='P')
    assert path == str(tmp_path / 'p.png')
    assert_drawn_png(path, figures.PLOT_SIZE_PX)


def test_motion_figure_is_a_png_of_the_plot_size(tmp_path):
    t = np.linspace(0.0, 5.0, 501)
    theta = 0.26 - 0.09 * np.exp(-t)
    path = figures.motion_figure(str(tmp_path / 'm.png'), t, theta, 0.26, -0.02, 0.7,
                                 model_t=t, model_theta=theta + 1e-3, title='motion')
    assert_drawn_png(path, figures.PLOT_SIZE_PX)


def test_the_overlay_draws_every_trial_and_its_model(tmp_path, monkeypatch):
    drawn = _drawn(monkeypatch)
    trials = []
    for k, start in enumerate((-0.8, -0.4, 0.2)):
        t = np.linspace(0.0, 3.0 - 0.5 * k, 301)
        theta = 0.26 + (start - 0.26) * np.exp(-2.0 * t)
        trials.append((f'trial {k}', t, theta, t, theta + 1e-3 * (k + 1)))
    path = figures.overlay_figure(tmp_path / 'o.png', trials, 0.26, -1.0, 1.5, title='three')
    assert_drawn_png(path, figures.PLOT_SIZE_PX)
    lines = {line.get_label(): line for line in drawn[0].axes[0].get_lines()}
    for label, t, theta, model_t, model_theta in trials:
        assert np.array_equal(lines[label].get_xdata(), t)
        assert np.array_equal(lines[label].get_ydata(), theta)
        assert np.array_equal(lines[f'model of {label}'].get_ydata(), model_theta)
    # One colour a trial; every model in the model's colour, dotted.
    colours = {lines[label].get_color() for label, *_ in trials}
    assert len(colours) == 3
    assert {lines[f'model of {label}'].get_linestyle() for label, *_ in trials} == {':'}
    legend = [text.get_text() for text in drawn[0].legends[0].get_texts()]
    assert legend[:3] == ['trial 0', 'trial 1', 'trial 2'] and 'model' in legend
    # The longest trial sets the time axis.
    assert drawn[0].axes[0].get_xlim() == (0.0, 3.0)


def test_the_overlay_refuses_a_trial_with_half_a_model(tmp_path):
    t = np.linspace(0.0, 1.0, 11)
    with pytest.raises(InvalidParameter) as error:
        figures.overlay_figure(tmp_path / 'o.png', [('a', t, t, t, t), ('b', t, t, t, None)],
                               0.2, 0.0, 1.0)
    assert error.value.parameter == 'trials[1]'
    with pytest.raises(InvalidParameter) as error:
        figures.overlay_figure(tmp_path / 'o.png', [], 0.2, 0.0, 1.0)
    assert error.value.parameter == 'trials'
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize('name', ['paper_rig_unstable'])  # theta(0) < 0 < theta_d
def test_rig_figure_is_a_png_of_the_rig_size(paper_config, tmp_path, name):
    config = paper_config(name)
    path = figures.rig_figure(tmp_path / 'r.png', config.geometry, config.theta_d,
                              config.theta0, link_length=0.11)
    assert_drawn_png(path, figures.RIG_SIZE_PX)


def test_bad_input_names_the_parameter(paper_config, tmp_path):
    config, tensions = _case(paper_config, 'paper_sim_stable')
    t = np.linspace(0.0, 1.0, 11)
    cases = [
        ('path', lambda: figures.motion_figure(tmp_path / 'm.jpg', t, t, 0.2, 0.0, 1.0)),
        ('theta_max', lambda: figures.motion_figure(tmp_path / 'm.png', t, t, 0.2, 1.0, 0.0)),
        ('theta', lambda: figures.motion_figure(tmp_path / 'm.png', t, t[:5], 0.2, 0.0, 1.0)),
        ('model_theta', lambda: figures.motion_figure(tmp_path / 'm.png', t, t, 0.2, 0.0, 1.0,
                                                      model_t=t)),
        ('theta_max', lambda: figures.potential_figure(
            tmp_path / 'p.png', config.geometry, tensions, 0.2, 0.5, math.nan, [], None)),
        ('link_length', lambda: figures.rig_figure(tmp_path / 'r.png', config.geometry, 0.2,
                                                   0.1, link_length=-1.0)),
        ('t_end', lambda: figures.simulate_motion(config, tensions, 0.0, 1e-3)),
    ]
    for parameter, call in cases:
        with pytest.raises(InvalidParameter) as error:
            call()
        assert error.value.parameter == parameter
    assert not list(tmp_path.iterdir())


NO_PYPLOT = """
import json, sys
import matplotlib
# Reading rcParams['backend'] would itself resolve the backend through pyplot.
before = {k: matplotlib.rcParams[k] for k in matplotlib.rcParams if k != 'backend'}
from musculo_ros.tools import figures
import numpy as np
t = np.linspace(0.0, 1.0, 11)
figures.motion_figure(sys.argv[1], t, t, 0.5, 0.0, 1.0)
pyplot = 'matplotlib.pyplot' in sys.modules
after = {k: matplotlib.rcParams[k] for k in matplotlib.rcParams if k != 'backend'}
print(json.dumps({'pyplot': pyplot,
                  'changed': sorted(k for k in before if before[k] != after[k]),
                  'file': figures.__file__}))
"""


def test_drawing_loads_no_pyplot_and_leaves_the_style_alone(tmp_path):
    done = subprocess.run([sys.executable, '-c', NO_PYPLOT, str(tmp_path / 'm.png')],
                          capture_output=True, text=True, timeout=120, cwd='/')
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result['pyplot'] is False
    assert result['changed'] == []
    assert png_size(tmp_path / 'm.png') == figures.PLOT_SIZE_PX


def test_simulated_motion_starts_at_theta0_on_the_requested_grid(paper_config):
    config, tensions = _case(paper_config, 'paper_sim_stable')
    t, theta = figures.simulate_motion(config, tensions, 0.5, 1e-2)
    np.testing.assert_allclose(t, np.linspace(0.0, 0.5, 51))
    assert theta[0] == config.theta0
    # v(theta_d) pulls towards theta_d from theta(0) = pi/18 < theta_d.
    assert np.all(np.diff(theta) > 0.0)


@pytest.mark.parametrize('name, ends_at', [('paper_sim_stable', 'theta_d'),
                                           ('paper_sim_unstable', 'theta_min')])
def test_the_cli_draws_a_paper_case_as_the_paper_describes_it(
        paper_config, tmp_path, capsys, name, ends_at):
    # fig:sim1 converges to theta_d = pi/12; fig:sim2 runs to the lower limit.
    out = tmp_path / 'figures'
    status = figures.main(['--params-file', str(REPO / 'config' / f'{name}.yaml'),
                           '--out', str(out), '--json'])
    assert status == 0
    document = json.loads(capsys.readouterr().out)
    assert set(document['figures']) == {'potential', 'motion', 'rig'}
    for kind, path in document['figures'].items():
        assert path == str(out / f'{name}_{kind}.png')
        size = figures.RIG_SIZE_PX if kind == 'rig' else figures.PLOT_SIZE_PX
        assert png_size(path) == size
    config = paper_config(name)
    if ends_at == 'theta_d':
        assert abs(document['theta_end'] - math.pi / 12) < 1e-4
    else:
        # Resting on the penalty of eq:peq, just past theta_min.
        assert abs(document['theta_end'] - config.dynamics.theta_min) < 1e-4
        assert document['theta_end'] < config.dynamics.theta_min


def test_the_cli_rejects_bad_input_with_one_line(tmp_path, capsys):
    assert figures.main(['--params-file', str(tmp_path / 'missing.yaml')]) == 2
    error = capsys.readouterr().err
    assert error.startswith('figures: error: params_file:') and error.count('\n') == 1
    assert figures.main(['--params-file', str(REPO / 'config' / 'paper_sim_stable.yaml'),
                         '--t-end', '-1']) == 2
    assert '--t-end' in capsys.readouterr().err
    occupied = tmp_path / 'a_file'
    occupied.write_text('')
    assert figures.main(['--params-file', str(REPO / 'config' / 'paper_sim_stable.yaml'),
                         '--out', str(occupied)]) == 2
    assert capsys.readouterr().err.startswith('figures: error: out_dir:')
