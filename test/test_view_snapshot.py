"""The picture of the live view: drawn from the scene's own points, honest about what it is."""

import subprocess
import sys

from matplotlib.image import imread
from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.rig_layout import drawn_link_length
from musculo_ros.core.rig_scene import rig_scene
from musculo_ros.tools.view_snapshot import DPI, LABEL, SIZE_IN, snapshot
import numpy as np
import pytest


def _reddish(path):
    """Return how many pixels of the PNG are muscle 1's red."""
    pixels = imread(str(path))[..., :3]
    return int(np.sum((pixels[..., 0] > 0.7) & (pixels[..., 1] < 0.3) & (pixels[..., 2] < 0.3)))


def test_the_live_scene_is_drawn_in_colour_and_the_stale_one_in_grey(tmp_path):
    config = config_from_parameters({})
    pictures = {}
    for name, stale_for in (('live', None), ('stale', 1.0)):
        scene = rig_scene(config.geometry, drawn_link_length(config.geometry),
                          config.control.max_tension, 0.1, 0.2618, (7.84, 5.2), 'converging',
                          stale_for)
        pictures[name] = snapshot(str(tmp_path / f'{name}.png'), scene)
    live = imread(pictures['live'])
    assert live.shape[:2] == (round(SIZE_IN[1] * DPI), round(SIZE_IN[0] * DPI))
    assert _reddish(pictures['live']) > 100
    assert _reddish(pictures['stale']) == 0
    assert 'not a screenshot' in LABEL


@pytest.mark.parametrize('args,message', [
    (['--theta', 'nan', '-o', 'x.png'], '--theta: must be a finite angle in rad, got nan'),
    (['--theta', '0.1', '-o', 'x.jpg'], "--output: must name a .png file, got 'x.jpg'"),
    (['--theta', '0.1', '--params-file', 'missing.yaml', '-o', 'x.png'],
     'params_file: cannot read missing.yaml'),
])
def test_refused_input_is_one_line_and_exit_2(tmp_path, args, message):
    done = subprocess.run([sys.executable, '-m', 'musculo_ros.tools.view_snapshot', *args],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.startswith(f'view_snapshot: error: {message}'), done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not list(tmp_path.glob('x.*'))
