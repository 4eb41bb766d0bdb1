"""The live view's scene: the muscles drawn as the model has them, the rate bound, staleness."""


from conftest import PAPER_CASES
from musculo_ros.core.rig_layout import drawn_link_length, rig_layout
from musculo_ros.core.rig_scene import (GHOST, LINK, MUSCLE_COLOURS, MUSCLE_WIDTH, MUSCLES,
                                        rig_scene, ROUTING_POINTS, Shape,
                                        STALE_COLOUR, TEXT)
import numpy as np
import pytest


def _scene(config, theta, **options):
    return rig_scene(config.geometry, drawn_link_length(config.geometry),
                     config.control.max_tension, theta, **options)


def _random_thetas(config, count=100, seed=17):
    rng = np.random.default_rng(seed)
    return rng.uniform(config.dynamics.theta_min, config.dynamics.theta_max, count)


@pytest.mark.parametrize('case', PAPER_CASES)
def test_every_muscle_segment_is_q_ij_at_100_random_angles(paper_config, case):
    config = paper_config(case)
    for theta in _random_thetas(config):
        scene = _scene(config, theta)
        drawn = []
        for namespace_id in MUSCLES:
            strip = scene.primitive(*namespace_id)
            assert strip.shape is Shape.LINE_STRIP and len(strip.points) == 3
            assert np.all(strip.points[:, 2] == 0.0)
            drawn += list(np.linalg.norm(np.diff(strip.points, axis=0), axis=1))
        # Segment order (1,1), (1,2), (2,1), (2,2), as model.SEGMENTS.
        np.testing.assert_allclose(drawn, config.geometry.segment_lengths(theta),
                                   rtol=0.0, atol=1e-12)


@pytest.mark.parametrize('case', PAPER_CASES)
def test_the_points_are_those_of_rig_layout(paper_config, case):
    config = paper_config(case)
    length = drawn_link_length(config.geometry)
    for theta in _random_thetas(config, count=20, seed=3):
        scene = _scene(config, theta, theta_d=config.theta_d)
        layout = rig_layout(config.geometry, theta)
        for muscle, namespace_id in enumerate(MUSCLES, start=1):
            np.testing.assert_array_equal(scene.primitive(*namespace_id).points[:, :2],
                                          layout.muscle_path(muscle))
        spheres = scene.primitive(*ROUTING_POINTS)
        assert spheres.shape is Shape.SPHERES
        np.testing.assert_array_equal(spheres.points[:, :2],
                                      layout.routing_points.reshape(6, 2))
        np.testing.assert_array_equal(scene.primitive(*LINK).points[:, :2],
                                      [layout.joint, layout.link_end(length)])
        target = rig_layout(config.geometry, config.theta_d)
        ghost = scene.primitive(*GHOST)
        assert ghost.visible and ghost.colours[0].a < 1.0
        np.testing.assert_array_equal(ghost.points[:, :2],
                                      [target.joint, target.link_end(length)])


def test_ids_and_namespaces_are_the_same_in_every_scene(paper_config):
    config = paper_config('paper_rig_stable')
    keys = {tuple((p.namespace, p.marker_id) for p in _scene(config, theta).primitives)
            for theta in (-0.5, 0.0, 0.7)}
    keys.add(tuple((p.namespace, p.marker_id) for p in _scene(
        config, 0.1, theta_d=0.2, tensions=(1.0, 2.0), monitor_state='converging',
        stale_for=1.0).primitives))
    assert len(keys) == 1
    (only,) = keys
    assert len(set(only)) == len(only)


def test_without_theta_d_the_ghost_is_removed(paper_config):
    scene = _scene(paper_config('paper_rig_stable'), 0.1)
    assert not scene.primitive(*GHOST).visible
    assert 'theta_d = (none yet)' in scene.primitive(*TEXT).text


def test_the_text_gives_theta_theta_d_and_the_monitor_state(paper_config):
    text = _scene(paper_config('paper_rig_stable'), 0.25, theta_d=0.2618,
                  monitor_state='converged').primitive(*TEXT).text
    assert 'theta   = +0.2500 rad' in text
    assert 'theta_d = +0.2618 rad' in text
    assert 'monitor: converged' in text
    assert 'stale' not in text


def test_a_muscle_is_wider_with_more_tension(paper_config):
    config = paper_config('paper_rig_stable')
    limit = config.control.max_tension

    def widths(tensions):
        scene = _scene(config, 0.0, tensions=tensions)
        return [scene.primitive(*key).size for key in MUSCLES]
    assert widths(None) == [MUSCLE_WIDTH[0]] * 2
    assert widths((0.0, limit)) == [MUSCLE_WIDTH[0], MUSCLE_WIDTH[1]]
    low, high = widths((0.25 * limit, 0.75 * limit))
    assert MUSCLE_WIDTH[0] < low < high < MUSCLE_WIDTH[1]


def test_stale_data_is_drawn_all_grey_and_says_stale(paper_config):
    config = paper_config('paper_rig_stable')
    fresh = _scene(config, 0.1, theta_d=0.2, tensions=(3.0, 4.0))
    stale = _scene(config, 0.1, theta_d=0.2, tensions=(3.0, 4.0), stale_for=1.5)
    assert not fresh.stale and stale.stale
    assert fresh.primitive(*MUSCLES[0]).colours == (MUSCLE_COLOURS[0],)
    for primitive in stale.primitives:
        for colour in primitive.colours:
            assert colour[:3] == STALE_COLOUR[:3], primitive.namespace
    assert 'stale: no joint state for 1.5 s' in stale.primitive(*TEXT).text
    # Where things are does not change: only how they look.
    for before, after in zip(fresh.primitives, stale.primitives):
        np.testing.assert_array_equal(before.points, after.points)
