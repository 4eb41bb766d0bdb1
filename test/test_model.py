"""The rig model against the paper's formulas (introduction, fdef, eq:defaijbijcij)."""

import math

from conftest import PAPER_CASES
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import (commanded_tensions, internal_force, joint_torque,
                                    potential, potential_slope, RigGeometry, stiffness)
import numpy as np
import pytest

THETA = np.linspace(-math.pi / 4, math.pi, 2001)
# Rounding-level agreement, relative to the size of what is summed: room for a few
# operations and a sine a few ULP off (NumPy's may be a SIMD library's).
ROUNDING = 1e-12


def explicit_segment_lengths(g, theta):
    """q_ij exactly as the introduction writes them, term by term."""
    half = theta / 2.0
    q11 = np.sqrt((g.L0 - g.b1 - g.l1 * np.sin(half)) ** 2 + (g.d1 - g.l1 * np.cos(half)) ** 2)
    q12 = np.sqrt((g.r1 - g.l1 * np.sin(half)) ** 2 + (g.s1 - g.l1 * np.cos(half)) ** 2)
    angle21 = math.pi + (math.pi + theta) / 2.0
    q21 = np.sqrt((g.L0 - g.b2 + g.l2 * np.cos(angle21)) ** 2
                  + (g.d2 + g.l2 * np.sin(angle21)) ** 2)
    angle22 = (math.pi - theta) / 2.0
    q22 = np.sqrt((g.r2 + g.l2 * np.cos(angle22)) ** 2 + (g.s2 - g.l2 * np.sin(angle22)) ** 2)
    return np.stack([q11, q12, q21, q22], axis=-1)


def fdef_first_form(g, theta):
    """f(theta; i, j) of fdef, first line: sqrt((a + b sin)^2 + (c + b cos)^2)."""
    a, b, c = g.coefficients()
    half = np.asarray(theta)[..., None] / 2.0
    return np.sqrt((a + b * np.sin(half)) ** 2 + (c + b * np.cos(half)) ** 2)


@pytest.mark.parametrize('case', PAPER_CASES)
def test_segment_lengths_match_the_papers_formulas(paper_config, case):
    geometry = paper_config(case).geometry
    ours = geometry.segment_lengths(THETA)
    assert np.max(np.abs(ours - explicit_segment_lengths(geometry, THETA))) < 1e-12
    assert np.max(np.abs(ours - fdef_first_form(geometry, THETA))) < 1e-12
    # The same segment lengths summed: the same code on the same angles, the same bits.
    assert np.array_equal(geometry.muscle_lengths(THETA)[:, 0], ours[:, 0] + ours[:, 1])


@pytest.mark.parametrize('case', PAPER_CASES)
def test_closed_form_derivatives_match_finite_differences(paper_config, case):
    geometry = paper_config(case).geometry
    h = 1e-3  # round-off eps/h^2 and truncation h^4 (short segments: large f^(6)) balance here
    f, df, d2f = geometry.segment_length_derivatives(THETA)

    def length(t):
        return geometry.segment_lengths(t)
    # Fourth-order central differences: truncation ~h^4, round-off ~eps/h.
    fd1 = (-length(THETA + 2 * h) + 8 * length(THETA + h) - 8 * length(THETA - h)
           + length(THETA - 2 * h)) / (12 * h)
    fd2 = (-length(THETA + 2 * h) + 16 * length(THETA + h) - 30 * f + 16 * length(THETA - h)
           - length(THETA - 2 * h)) / (12 * h * h)
    # Relative to each segment's derivative scale over the range, so that
    # zero crossings of f' or f'' do not turn round-off into "errors".
    assert np.max(np.abs(df - fd1) / np.max(np.abs(df), axis=0)) < 1e-7
    assert np.max(np.abs(d2f - fd2) / np.max(np.abs(d2f), axis=0)) < 1e-7
    jac = geometry.moment_arms(THETA)
    assert np.allclose(jac, np.stack([df[:, 0] + df[:, 1], df[:, 2] + df[:, 3]], -1))


def test_example1_alphas(paper_config):
    alphas = paper_config('paper_sim_stable').geometry.alphas()
    assert np.allclose(alphas, [math.pi / 4, math.pi / 4, 3 * math.pi / 4, 3 * math.pi / 4],
                       rtol=0, atol=1e-12)


def test_experiment_stable_case_tension_matches_table(paper_config):
    config = paper_config('paper_rig_stable')
    forces = internal_force(config.geometry, math.pi / 12, 7.84)
    assert forces[0] == 7.84  # exactly: muscle1_tension fixes k
    assert forces[1] == pytest.approx(7.05, rel=5e-3)  # table:exppara


@pytest.mark.parametrize('case', PAPER_CASES)
def test_internal_force_is_balanced_at_the_target(paper_config, case):
    config = paper_config(case)
    forces = internal_force(config.geometry, config.theta_d, config.control.muscle1_tension)
    # Zero to rounding: J1 F1 and J2 F2 cancel, so relative to their size.
    balance = ROUNDING * np.sum(np.abs(config.geometry.moment_arms(config.theta_d) * forces))
    assert potential_slope(config.geometry, config.theta_d, forces) == pytest.approx(
        0, abs=balance)
    assert joint_torque(config.geometry, config.theta_d, forces) == pytest.approx(0, abs=balance)
    assert potential(config.geometry, config.theta_d, config.theta_d, forces) == 0.0


def test_potential_derivatives_for_arbitrary_tensions(paper_config):
    geometry = paper_config('paper_rig_unstable').geometry
    tensions = np.array([3.0, 11.5])
    h = 3e-3

    def p(shift):
        return potential(geometry, THETA + shift, 0.1, tensions)
    slope = (-p(2 * h) + 8 * p(h) - 8 * p(-h) + p(-2 * h)) / (12 * h)
    curvature = (-p(2 * h) + 16 * p(h) - 30 * p(0) + 16 * p(-h) - p(-2 * h)) / (12 * h * h)
    assert np.allclose(potential_slope(geometry, THETA, tensions), slope, rtol=0, atol=1e-9)
    assert np.allclose(stiffness(geometry, THETA, tensions), curvature, rtol=0, atol=1e-8)
    assert np.allclose(joint_torque(geometry, THETA, tensions),
                       -potential_slope(geometry, THETA, tensions))


def test_vectorised_over_any_shape(paper_config):
    geometry = paper_config('paper_rig_stable').geometry
    grid = THETA[:1000].reshape(10, 100)
    assert geometry.moment_arms(grid).shape == (10, 100, 2)
    assert np.allclose(geometry.moment_arms(grid)[3, 7], geometry.moment_arms(grid[3, 7]))
    forces = internal_force(geometry, grid, 7.84)
    assert forces.shape == (10, 100, 2)


BASE = {'L0': 0.285, 'b1': 0.087, 'b2': 0.005, 'd1': 0.198, 'd2': 0.280, 'l1': 0.099,
        'l2': 0.099, 'r1': 0.035, 'r2': 0.035, 's1': 0.035, 's2': 0.035}


@pytest.mark.parametrize('name', sorted(set(BASE) - {'b1', 'b2'}))
@pytest.mark.parametrize('bad', [0.0, -0.01, math.nan, math.inf])
def test_non_positive_or_non_finite_lengths_are_refused(name, bad):
    with pytest.raises(InvalidParameter) as error:
        RigGeometry(**{**BASE, name: bad})
    assert error.value.parameter == f'geometry.{name}'


@pytest.mark.parametrize('name', ['L0', 'd1', 'b2'])
def test_non_numeric_lengths_are_refused(name):
    with pytest.raises(InvalidParameter, match=f'geometry.{name}: must be a number'):
        RigGeometry(**{**BASE, name: 'abc'})


@pytest.mark.parametrize('muscle', [1, 2])
def test_assumption2_needs_the_guide_pulley_inside_the_base(muscle):
    with pytest.raises(InvalidParameter, match=f'geometry.b{muscle}: eq:assum2'):
        RigGeometry(**{**BASE, f'b{muscle}': 0.285})


@pytest.mark.parametrize('segment', ['11', '12', '21', '22'])
def test_assumption1_refuses_coinciding_routing_points(segment):
    values = dict(BASE)
    muscle = segment[0]
    if segment == '11':
        values['l1'] = math.hypot(BASE['L0'] - BASE['b1'], BASE['d1'])
    elif segment == '12':
        values['l1'] = math.hypot(BASE['r1'], BASE['s1'])
    elif segment == '21':
        values['l2'] = math.hypot(BASE['L0'] - BASE['b2'], BASE['d2'])
    else:
        values['l2'] = math.hypot(BASE['r2'], BASE['s2'])
    with pytest.raises(InvalidParameter, match=f'geometry.l{muscle}: eq:assum1') as error:
        RigGeometry(**values)
    assert f'a_{segment}' in str(error.value)


def test_negative_offset_b_is_allowed_as_in_example1():
    geometry = RigGeometry(**{**BASE, 'b2': -0.01})
    assert geometry.b2 == -0.01


def test_commanded_tensions_refuse_non_positive_and_over_limit(paper_config):
    config = paper_config('paper_rig_stable')
    geometry = config.geometry
    assert np.all(commanded_tensions(geometry, 0.2618, 7.84, 20.0) > 0)
    with pytest.raises(InvalidParameter, match='theta_d: .*exceeds control.max_tension'):
        commanded_tensions(geometry, 0.2618, 7.84, 7.5)
    # Beyond pi - 2 max(alpha_1j) muscle 1 lengthens as theta grows: F2 < 0.
    with pytest.raises(InvalidParameter, match='theta_d: .*tension <= 0'):
        commanded_tensions(geometry, 2.0, 7.84, 1000.0)
