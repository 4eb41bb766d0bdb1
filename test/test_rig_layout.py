"""The rig in the plane: its segments are the model's q_ij, its links turn as the paper says."""

import math

from conftest import PAPER_CASES
from hypothesis import assume, given, HealthCheck, settings, strategies as st
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import RigGeometry
from musculo_ros.core.rig_layout import rig_layout
import numpy as np
import pytest

LENGTH_TOLERANCE = 1e-12  # m
# Rounding-level agreement of one quantity computed two ways, relative to its size:
# room for a few operations on sines and cosines a few ULP off (NumPy's may be a SIMD
# library's); anything but rounding would be off by far more.
ROUNDING = 1e-12


def _angle_of(vector):
    return np.arctan2(vector[..., 1], vector[..., 0])


@pytest.mark.parametrize('case', PAPER_CASES)
def test_drawn_segments_are_the_model_lengths_over_the_joint_range(paper_config, case):
    config = paper_config(case)
    theta = np.linspace(config.dynamics.theta_min, config.dynamics.theta_max, 2001)
    layout = rig_layout(config.geometry, theta)
    np.testing.assert_allclose(layout.segment_lengths(),
                               config.geometry.segment_lengths(theta),
                               rtol=0.0, atol=LENGTH_TOLERANCE)


@pytest.mark.parametrize('case', PAPER_CASES)
def test_drawn_segments_are_the_model_lengths_over_a_whole_turn(paper_config, case):
    # Beyond the joint range too: the figures draw a margin around it.
    geometry = paper_config(case).geometry
    theta = np.linspace(-math.pi, math.pi, 720).reshape(3, 240, 1)
    layout = rig_layout(geometry, theta)
    assert layout.routing_points.shape == (3, 240, 1, 2, 3, 2)
    np.testing.assert_allclose(layout.segment_lengths(), geometry.segment_lengths(theta),
                               rtol=0.0, atol=LENGTH_TOLERANCE)


def test_a_scalar_angle_gives_single_points(paper_config):
    geometry = paper_config('paper_sim_stable').geometry
    layout = rig_layout(geometry, 0.25)
    assert layout.routing_points.shape == (2, 3, 2)
    assert layout.segment_lengths().shape == (4,)
    np.testing.assert_array_equal(layout.muscle_path(2), layout.routing_points[1])
    np.testing.assert_array_equal(layout.virtual_link_ends(), layout.routing_points[:, 1])
    with pytest.raises(ValueError, match='muscle'):
        layout.muscle_path(3)


def test_the_link_turns_by_theta_and_the_virtual_links_by_half(paper_config):
    geometry = paper_config('paper_rig_stable').geometry
    theta = np.linspace(-1.0, 1.5, 11)
    layout = rig_layout(geometry, theta)
    straight = rig_layout(geometry, 0.0)
    np.testing.assert_allclose(_angle_of(layout.link_direction), theta, rtol=0.0,
                               atol=ROUNDING)
    turn = _angle_of(layout.virtual_link_direction) - _angle_of(straight.virtual_link_direction)
    np.testing.assert_allclose(turn, theta / 2.0, rtol=0.0, atol=ROUNDING)
    # Both virtual links on one line through the joint, at their lengths.
    p12, p22 = layout.virtual_link_ends()[:, 0], layout.virtual_link_ends()[:, 1]
    np.testing.assert_allclose(np.hypot(*p12.T), geometry.l1, rtol=ROUNDING)
    np.testing.assert_allclose(np.hypot(*p22.T), geometry.l2, rtol=ROUNDING)
    np.testing.assert_allclose(p12[:, 0] * p22[:, 1] - p12[:, 1] * p22[:, 0], 0.0,
                               atol=ROUNDING * geometry.l1 * geometry.l2)
    assert np.all(np.sum(p12 * p22, axis=-1) < 0.0)
    # The link's tip, and the feet of the insertions on its axis.
    np.testing.assert_allclose(layout.link_end(0.11), 0.11 * layout.link_direction)
    np.testing.assert_allclose(layout.link_feet[:, 0], geometry.r1 * layout.link_direction)


def test_fixed_points_sit_where_the_parameters_put_them(paper_config):
    geometry = paper_config('paper_sim_stable').geometry
    layout = rig_layout(geometry, np.array([0.0, 0.7]))
    pulleys = layout.routing_points[:, :, 0]
    np.testing.assert_array_equal(pulleys[0], pulleys[1])  # P11, P21 do not move
    np.testing.assert_allclose(pulleys[0, 0], [-(geometry.L0 - geometry.b1), geometry.d1])
    np.testing.assert_allclose(pulleys[0, 1], [-(geometry.L0 - geometry.b2), -geometry.d2])
    np.testing.assert_allclose(layout.base_end, [-geometry.L0, 0.0])
    # b2 < 0 here: the pulley of muscle 2 lies beyond the end of the base.
    assert pulleys[0, 1, 0] < layout.base_end[0]
    np.testing.assert_allclose(layout.base_feet[:, 1], 0.0)
    np.testing.assert_allclose(layout.base_feet[:, 0], pulleys[0, :, 0])


def test_the_link_frame_mirrors_the_base_frame_in_the_virtual_link_line(paper_config):
    # The construction the positions were derived from: the reflection in the
    # virtual-link line takes the base point (-r, s) to the insertion r e + s n.
    geometry = paper_config('paper_sim_unstable').geometry
    theta = np.linspace(-0.5, 1.2, 7)
    layout = rig_layout(geometry, theta)
    u = layout.virtual_link_direction
    for muscle, (r, s) in ((1, (geometry.r1, geometry.s1)), (2, (geometry.r2, -geometry.s2))):
        base_point = np.array([-r, s])
        mirrored = 2.0 * (u @ base_point)[:, None] * u - base_point
        np.testing.assert_allclose(mirrored, layout.muscle_path(muscle)[:, 2], rtol=0.0,
                                   atol=ROUNDING * np.hypot(r, s))


def _lengths(low, high):
    return st.floats(low, high, allow_nan=False, allow_infinity=False)


@st.composite
def geometries(draw):
    values = {name: draw(_lengths(0.002, 0.4))
              for name in ('L0', 'd1', 'd2', 'l1', 'l2', 'r1', 'r2', 's1', 's2')}
    for name in ('b1', 'b2'):
        values[name] = values['L0'] - draw(_lengths(0.002, 0.4))  # L0 - b > 0, b signed
    try:
        return RigGeometry(**values)
    except InvalidParameter:
        assume(False)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(geometries(), st.lists(st.floats(-math.pi, math.pi), min_size=1, max_size=20))
def test_drawn_segments_are_the_model_lengths_for_any_geometry(geometry, angles):
    theta = np.array(angles)
    expected = geometry.segment_lengths(theta)
    # Where a segment nearly vanishes, sqrt(B + 2 A sin) loses digits to cancellation:
    # its rounding error, some ULP of B (up to 0.5 m^2 here) over 2 q, stays below
    # LENGTH_TOLERANCE for q above a millimetre even with a sine a few ULP off.
    assume(np.all(expected > 1e-3))
    np.testing.assert_allclose(rig_layout(geometry, theta).segment_lengths(), expected,
                               rtol=0.0, atol=LENGTH_TOLERANCE)
