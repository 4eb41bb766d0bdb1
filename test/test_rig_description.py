"""The rig's URDF: parsed by a real URDF parser, its kinematics where the model has the points."""

import io
import math
import subprocess

from conftest import executable, PAPER_CASES
from musculo_ros.core.config import config_from_file
from musculo_ros.core.rig_description import (BASE_FRAME, JOINT_NAME, POINT_FRAMES, rig_urdf,
                                              TIP_FRAME, VIRTUAL_JOINTS,
                                              VIRTUAL_LINK_MULTIPLIER, VIRTUAL_LINKS)
from musculo_ros.core.rig_layout import drawn_link_length, rig_layout
import numpy as np
import pytest
import yourdfpy


def _parse(text):
    return yourdfpy.URDF.load(io.StringIO(text), load_meshes=False,
                              build_collision_scene_graph=False)


def _origin(robot, frame):
    """Return the (x, y, z) of ``frame`` in rig_base, from the parser's forward kinematics."""
    return robot.get_transform(frame, BASE_FRAME)[:3, 3]


def test_the_virtual_links_follow_joint1_with_fdefs_half_angle(paper_config):
    # fdef: q_ij depends on theta only through theta/2 + alpha_ij, so the
    # lengths repeat after 4 pi of theta and not after 2 pi; the URDF's mimic
    # multiplier is that 1/2 (the forward kinematics test checks the points).
    geometry = paper_config('paper_rig_stable').geometry
    theta = 0.7
    np.testing.assert_allclose(geometry.segment_lengths(theta + 4.0 * math.pi),
                               geometry.segment_lengths(theta), rtol=0.0, atol=1e-12)
    assert np.all(np.abs(geometry.segment_lengths(theta + 2.0 * math.pi)
                         - geometry.segment_lengths(theta)) > 1e-3)
    assert VIRTUAL_LINK_MULTIPLIER == 0.5


def test_joint1_is_revolute_about_z_within_the_joint_limits(paper_config):
    config = paper_config('paper_rig_unstable')
    robot = _parse(rig_urdf(config))
    joints = robot.robot.joints
    (joint,) = [j for j in joints if j.name == JOINT_NAME]
    assert joint.type == 'revolute' and joint.parent == BASE_FRAME
    np.testing.assert_array_equal(joint.axis, [0.0, 0.0, 1.0])
    assert (joint.limit.lower, joint.limit.upper) == (config.dynamics.theta_min,
                                                      config.dynamics.theta_max)
    assert joint.limit.effort > 0.0 and joint.limit.velocity > 0.0
    assert robot.actuated_joint_names == [JOINT_NAME]
    for name, child in zip(VIRTUAL_JOINTS, VIRTUAL_LINKS):
        (virtual,) = [j for j in joints if j.name == name]
        assert virtual.type == 'revolute' and virtual.child == child
        np.testing.assert_array_equal(virtual.axis, [0.0, 0.0, 1.0])
        assert virtual.mimic.joint == JOINT_NAME
        assert virtual.mimic.multiplier == 0.5 and virtual.mimic.offset == 0.0


@pytest.mark.parametrize('case', PAPER_CASES)
def test_forward_kinematics_puts_every_point_where_the_model_does(paper_config, case):
    config = paper_config(case)
    robot = _parse(rig_urdf(config))
    length = drawn_link_length(config.geometry)
    rng = np.random.default_rng(1)
    for theta in rng.uniform(config.dynamics.theta_min, config.dynamics.theta_max, 100):
        robot.update_cfg({JOINT_NAME: theta})  # the parser applies the mimic joints
        layout = rig_layout(config.geometry, theta)
        for (muscle, index), frame in POINT_FRAMES.items():
            np.testing.assert_allclose(_origin(robot, frame),
                                       [*layout.routing_points[muscle - 1, index - 1], 0.0],
                                       rtol=0.0, atol=1e-9, err_msg=f'{frame} at {theta}')
        np.testing.assert_allclose(_origin(robot, TIP_FRAME), [*layout.link_end(length), 0.0],
                                   rtol=0.0, atol=1e-9)
        # The segments between the frames are the model's q_ij.
        frames = [[_origin(robot, POINT_FRAMES[i, j]) for j in (1, 2, 3)] for i in (1, 2)]
        drawn = [np.linalg.norm(path[j + 1] - path[j]) for path in frames for j in (0, 1)]
        np.testing.assert_allclose(drawn, config.geometry.segment_lengths(theta), atol=1e-9)


def test_the_joint_name_is_the_one_given(paper_config):
    robot = _parse(rig_urdf(paper_config('paper_rig_stable'), joint_name='elbow'))
    assert robot.actuated_joint_names == ['elbow']
    assert all(j.mimic.joint == 'elbow' for j in robot.robot.joints if j.mimic is not None)


def test_the_executable_prints_the_urdf_of_the_parameter_file(config_dir):
    path = config_dir / 'paper_sim_unstable.yaml'
    done = subprocess.run([executable('rig_description'), '--params-file', str(path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout == rig_urdf(config_from_file(str(path)))


def test_the_executable_writes_the_file_given(tmp_path):
    target = tmp_path / 'rig.urdf'
    done = subprocess.run([executable('rig_description'), '-o', str(target)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout == ''
    _parse(target.read_text())


@pytest.mark.parametrize('content,message', [
    ('/**:\n  ros__parameters:\n    geometry:\n      l1: 0.04949747468305833\n',
     'geometry.l1: eq:assum1 needs'),
    ('/**:\n  ros__parameters:\n    geometry:\n      b1: 0.3\n', 'geometry.b1: eq:assum2'),
    ('- a list\n', 'is not a ROS 2 parameter file'),
])
def test_a_refused_geometry_or_file_is_one_line_and_exit_2(tmp_path, content, message):
    path = tmp_path / 'case.yaml'
    path.write_text(content)
    done = subprocess.run([executable('rig_description'), '--params-file', str(path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stdout == ''
    assert done.stderr.startswith('rig_description: error: ') and message in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
