"""The paper's theorem and the exact criterion on the paper's cases, and as properties."""

import math

from conftest import PAPER_CASES
from hypothesis import assume, given, HealthCheck, settings, strategies as st
from musculo_ros.core.config import Control, Dynamics, RigConfig
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import (internal_force, potential_slope, RigGeometry, SEGMENTS,
                                    stiffness)
from musculo_ros.core.stability import (analyse, check_theorem, equilibria, exact_stable_set,
                                        lemma_interval, linearise, resolve_theta0,
                                        theorem_interval, theta0_bound, verdict)
from musculo_ros.core.vocabulary import EquilibriumKind, ExactVerdict
import numpy as np
import pytest


def _segment_derivatives(geometry, theta):
    """
    Return q_ij and its first two derivatives in theta, each of shape (..., 4).

    Taken from the first form of fdef, q_ij = |u| with u = (a + b sin(theta/2),
    c + b cos(theta/2)) and a, b, c written out from eq:defaijbijcij, so that
    ``f f' = u.u'`` and ``f'^2 + f f'' = u'.u' + u.u''``; nothing of RigGeometry
    but its eleven lengths (not its coefficients, alphas or closed-form f'').
    """
    g = geometry
    a = np.array([g.L0 - g.b1, g.r1, -(g.L0 - g.b2), -g.r2])
    b = -np.array([g.l1, g.l1, g.l2, g.l2])
    c = np.array([g.d1, g.s1, g.d2, g.s2])
    half = np.asarray(theta, dtype=float)[..., None] / 2.0
    sin_h, cos_h = np.sin(half), np.cos(half)
    u = np.stack([a + b * sin_h, c + b * cos_h])
    du = np.stack([b * cos_h / 2.0, -b * sin_h / 2.0])
    d2u = np.stack([-b * sin_h / 4.0, -b * cos_h / 4.0])
    f = np.hypot(u[0], u[1])
    df = np.sum(u * du, axis=0) / f
    d2f = (np.sum(du * du, axis=0) + np.sum(u * d2u, axis=0) - df * df) / f
    return f, df, d2f


def _exact_criterion(geometry, theta_d, muscle1_tension):
    """
    Return v(theta_d) and P''(theta_d) from _segment_derivatives alone.

    v(theta_d) = k (dq2/dtheta, -dq1/dtheta) with k fixed by v_1 = muscle1_tension
    (the introduction's internal force); P'' = <d2q/dtheta2, v(theta_d)> (section 4).
    """
    _, slopes, curvatures = _segment_derivatives(geometry, theta_d)
    dq1, dq2 = slopes[..., 0] + slopes[..., 1], slopes[..., 2] + slopes[..., 3]
    k = muscle1_tension / dq2
    tensions = np.stack([k * dq2, -k * dq1], axis=-1)
    curvature = (tensions[..., 0] * (curvatures[..., 0] + curvatures[..., 1])
                 + tensions[..., 1] * (curvatures[..., 2] + curvatures[..., 3]))
    return tensions, curvature


def test_example1_theorem_interval_ends_at_pi_over_6(paper_config):
    config = paper_config('paper_sim_stable')
    theta0 = resolve_theta0(config.geometry)
    interval = theorem_interval(config.geometry, theta0)
    assert interval[1] == pytest.approx(math.pi / 6, abs=1e-12)
    assert interval[0] <= 0.0  # the paper's (0, pi/6) lies inside
    assert check_theorem(config.geometry, math.pi / 12).holds


def test_example1_theorem_interval_starts_at_minus_pi_over_6(paper_config):
    # Example 1 has alpha_11 = alpha_12 = pi/4 and alpha_21 = alpha_22 = 3 pi/4, so theta01
    # bounds theta0 by min(2 (3 pi/4) - pi, pi/4) = pi/4; the default theta0 is 0.999 of it.
    # Every lower end of Theta_0 and the Theta_ij is -theta0 except that of Theta_12:
    # there sqrt(a^2 + c^2) = kappa/2 < |b| = kappa, so lem:1 takes gamma_2 = asin(1/2) =
    # pi/6 and max(-theta0, 2 (gamma_2 - alpha_12)) = max(-theta0, -pi/6) = -pi/6 for
    # every theta0 in (pi/6, pi/4). Hence the README's (-pi/6, pi/6) (the paper quotes
    # (0, pi/6), which lies inside).
    config = paper_config('paper_sim_stable')
    theta0 = resolve_theta0(config.geometry)
    assert math.pi / 6 < theta0 < math.pi / 4
    interval = theorem_interval(config.geometry, theta0)
    assert interval[0] == pytest.approx(-math.pi / 6, abs=1e-12)
    # Below pi/6 it is -theta0 that binds instead.
    lower = theorem_interval(config.geometry, math.pi / 8)[0]
    assert lower == pytest.approx(-math.pi / 8, abs=1e-12)


@pytest.mark.parametrize('case', ['paper_sim_stable', 'paper_rig_stable'])
def test_stable_cases(paper_config, case):
    result = analyse(paper_config(case))
    assert result.theorem.holds
    assert result.stiffness > 0
    assert result.exact_verdict is ExactVerdict.ASYMPTOTICALLY_STABLE
    assert [e.theta for e in result.equilibria if e.kind is EquilibriumKind.INTERIOR] == \
        [pytest.approx(math.pi / 12, abs=1e-12)]
    config = paper_config(case)
    assert result.basin == (config.dynamics.theta_min, config.dynamics.theta_max)


@pytest.mark.parametrize('stiffness_value, expected', [
    (1e-3, ExactVerdict.ASYMPTOTICALLY_STABLE), (-1e-3, ExactVerdict.UNSTABLE),
    (0.0, ExactVerdict.DEGENERATE)])
def test_the_verdict_is_a_member_of_its_enum(paper_config, stiffness_value, expected):
    config = paper_config('paper_rig_stable')
    assert verdict(stiffness_value, (7.84, 7.84), config.geometry) is expected


def test_the_analysis_as_a_document_holds_plain_text(paper_config):
    # The JSON and YAML writers get the words, not enum members (yaml.safe_dump refuses those).
    document = analyse(paper_config('paper_sim_unstable'), with_stable_set=False).as_dict()
    assert type(document['exact']['verdict']) is str
    assert document['exact']['verdict'] == 'unstable'
    kinds = [equilibrium['kind'] for equilibrium in document['equilibria']]
    assert all(type(kind) is str for kind in kinds)
    assert set(kinds) == {'interior', 'joint_limit'}


@pytest.mark.parametrize('case', ['paper_sim_unstable', 'paper_rig_unstable'])
def test_unstable_cases(paper_config, case):
    result = analyse(paper_config(case))
    assert not result.theorem.holds
    assert result.stiffness < 0
    assert result.exact_verdict is ExactVerdict.UNSTABLE
    assert result.basin is None
    target = [e for e in result.equilibria if abs(e.theta - math.pi / 12) < 1e-9]
    assert len(target) == 1 and not target[0].stable
    # Falling off theta_d towards the lower limit ends resting on the penalty there.
    lower = min(result.equilibria, key=lambda e: e.theta)
    assert lower.kind is EquilibriumKind.JOINT_LIMIT and lower.stable
    assert lower.theta < paper_config(case).dynamics.theta_min


def test_a_limp_rig_has_no_equilibria(paper_config):
    config = paper_config('paper_rig_stable')
    assert equilibria(config.geometry, [0.0, 0.0], -1.0, 1.0, 1e-3) == []


def test_theta0_outside_theta01_is_refused(paper_config):
    geometry = paper_config('paper_sim_stable').geometry
    bound = theta0_bound(geometry)
    assert bound == pytest.approx(math.pi / 4)
    for bad in (0.0, -0.1, bound, 1.0):
        with pytest.raises(InvalidParameter, match='analysis.theta0: theta01'):
            resolve_theta0(geometry, bad)
    assert 0 < resolve_theta0(geometry) < bound


def test_linearisation_roots_solve_the_characteristic_equation():
    for stiffness_value in (0.3, -0.05, 1e-6, 50.0):
        lin = linearise(4.2e-3, 0.1, stiffness_value)
        for z in lin.eigenvalues:
            assert abs(4.2e-3 * z * z + 0.1 * z + stiffness_value) < 1e-9
    stable = linearise(4.2e-3, 0.1, 0.2936)
    assert stable.damping_ratio == pytest.approx(0.1 / (2 * math.sqrt(4.2e-3 * 0.2936)))
    assert stable.time_constant == pytest.approx(-1 / max(z.real for z in stable.eigenvalues))
    assert math.isnan(linearise(4.2e-3, 0.1, -0.05).time_constant)


def test_stable_set_edges_are_where_the_criterion_flips(paper_config):
    config = paper_config('paper_rig_unstable')
    intervals = exact_stable_set(config.geometry, 7.84, config.dynamics.theta_min,
                                 config.dynamics.theta_max)
    assert len(intervals) == 2
    inner_edge = intervals[0][1]

    def exact_stiffness(theta):
        forces = internal_force(config.geometry, theta, 7.84)
        return stiffness(config.geometry, theta, forces)
    assert exact_stiffness(inner_edge - 1e-9) > 0 > exact_stiffness(inner_edge + 1e-9)


# thm:sc guarantees a set on Example 1's geometry (the two stable cases) and none on the
# unstable ones, where lemma intervals are disjoint: Theta_12 starts at 0.605 and Theta_22
# ends at -0.605 for the simulation, Theta_11 starts at 0.893 and Theta_21 ends at -0.615
# for the device (eq:lem41 and eq:lem42 worked by hand with the default theta0).
GUARANTEES = {'paper_sim_stable': True, 'paper_sim_unstable': False,
              'paper_rig_stable': True, 'paper_rig_unstable': False}


@pytest.mark.parametrize('case', PAPER_CASES)
def test_theorem_interval_lies_inside_the_exact_stable_set(paper_config, case):
    config = paper_config(case)
    geometry, dynamics = config.geometry, config.dynamics
    result = analyse(config)
    interval = result.theorem.interval
    stable_length = sum(hi - lo for lo, hi in result.stable_intervals)
    assert stable_length > 0  # the exact criterion holds somewhere in every case
    if not GUARANTEES[case]:
        # An empty guaranteed set: thm:sc holds at no theta_d and covers none of the exact
        # stable set (a share of 0, not NaN), which is not empty: the theorem is only silent.
        assert interval is None
        assert result.theorem_coverage == 0.0
        assert not any(check_theorem(geometry, theta, config.analysis_theta0).holds
                       for theta in np.linspace(-math.pi / 2, math.pi, 61))
        return
    assert interval is not None
    lo, hi = interval
    # exact_stable_set covers the joint range only: the part of the interval in it lies
    # in one of its (closed, disjoint) intervals, whose ends are bisected to 1e-12.
    inner = (max(lo, dynamics.theta_min), min(hi, dynamics.theta_max))
    assert inner[0] < inner[1]
    assert any(s_lo - 1e-12 <= inner[0] and inner[1] <= s_hi + 1e-12
               for s_lo, s_hi in result.stable_intervals)
    assert result.theorem_coverage == pytest.approx((inner[1] - inner[0]) / stable_length)
    # The whole open interval, beyond the joint range too, passes the exact criterion,
    # judged without the package's own f'' or moment arms.
    thetas = np.linspace(lo, hi, 401)[1:-1]
    tensions, curvature = _exact_criterion(geometry, thetas, config.control.muscle1_tension)
    assert np.all(tensions > 0)
    assert np.all(curvature > 0)


# ----------------------------------------------------------------------------
# Properties over random valid geometries
# ----------------------------------------------------------------------------

lengths = st.floats(0.005, 0.3)


@st.composite
def geometries(draw):
    L0 = draw(st.floats(0.05, 0.4))
    values = {'L0': L0, 'b1': L0 - draw(lengths), 'b2': L0 - draw(lengths)}
    for name in ('d1', 'd2', 'l1', 'l2', 'r1', 'r2', 's1', 's2'):
        values[name] = draw(lengths)
    try:
        return RigGeometry(**values)
    except InvalidParameter:
        assume(False)


@st.composite
def example1_like(draw):
    # Example example1 scaled by kappa and perturbed: the theorem holds often here.
    kappa = draw(st.floats(0.01, 0.15))
    root2 = math.sqrt(2.0)
    small = 1 / (2 * root2)
    shape = {'a1': 2.0, 'd1': 2.0, 'l1': 1.0, 'r1': small, 's1': small,
             'a2': 2 * root2, 'd2': 2 * root2, 'l2': 1.0, 'r2': small, 's2': small}
    v = {k: kappa * x * draw(st.floats(0.7, 1.3)) for k, x in shape.items()}
    L0 = v['a2'] * draw(st.floats(0.8, 1.5))
    try:
        return RigGeometry(L0=L0, b1=L0 - v['a1'], b2=L0 - v['a2'], d1=v['d1'], d2=v['d2'],
                           l1=v['l1'], l2=v['l2'], r1=v['r1'], r2=v['r2'], s1=v['s1'],
                           s2=v['s2'])
    except InvalidParameter:
        assume(False)


any_geometry = st.one_of(geometries(), example1_like())


def _config(geometry, theta_d):
    return RigConfig(geometry, Dynamics(4.2e-3, 0.1, -math.pi, math.pi, 1e-3),
                     Control(7.84, 1e9), None, theta_d, theta_d, 0.0)


PROPERTY = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.filter_too_much])


@PROPERTY
@given(any_geometry, st.floats(-0.7, 2.5))
def test_internal_force_balances_any_geometry(geometry, theta_d):
    forces = internal_force(geometry, theta_d, 7.84)
    assume(np.all(np.isfinite(forces)))
    scale = np.sum(np.abs(forces)) * np.max(np.abs(geometry.moment_arms(theta_d)))
    assert abs(potential_slope(geometry, theta_d, forces)) <= 1e-12 * scale


@PROPERTY
@given(any_geometry, st.floats(-0.7, 2.5), st.floats(0.0, 1.0))
def test_theorem_never_guarantees_an_unstable_target(geometry, theta_d, where):
    # check_theorem decides `holds` on the model's own f'' and moment arms, the very numbers
    # internal_force() and stiffness() are made of: its targets are re-judged here by
    # _exact_criterion instead. Two targets: theta_d wherever check_theorem says it holds,
    # and a point of the set thm:sc guarantees (the intersection, from the lemmas' formulas
    # alone), so that every geometry with a non-empty set puts the theorem itself to test.
    targets = [theta_d] if check_theorem(geometry, theta_d).holds else []
    interval = theorem_interval(geometry, resolve_theta0(geometry))
    if interval is not None:
        inner = interval[0] + where * (interval[1] - interval[0])
        if interval[0] + 1e-9 < inner < interval[1] - 1e-9:
            targets.append(inner)
    assume(targets)
    for target in targets:
        tensions, curvature = _exact_criterion(geometry, target, 7.84)
        assert np.all(tensions > 0), f'v({target}) = {tensions}'
        assert curvature > 0, f"P''({target}) = {curvature}"
        # ... and v(theta_d) is what the package would command.
        np.testing.assert_allclose(internal_force(geometry, target, 7.84), tensions,
                                   rtol=1e-9, atol=1e-9)


@PROPERTY
@given(any_geometry, st.floats(0.0, 1.0), st.floats(0.001, 0.999))
def test_lemmas_promise_only_true_curvature(geometry, where, theta0_share):
    # If this ever fails it is a counterexample to lem:1 or lem:2: keep it,
    # and report it (check_theorem is sound regardless: it checks f'' itself).
    theta0 = theta0_share * theta0_bound(geometry)
    for k in range(len(SEGMENTS)):
        interval = lemma_interval(geometry, k, theta0)
        if interval is None:
            continue
        lo, hi = interval
        theta = lo + where * (hi - lo)
        assume(lo + 1e-9 < theta < hi - 1e-9)
        curvature = geometry.segment_length_derivatives(theta)[2][k]
        assert curvature > 0, f'lemma for segment {SEGMENTS[k]} fails at theta = {theta}'


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(any_geometry, st.floats(-0.7, 2.5), st.sampled_from([-1.0, 1.0]))
def test_exact_verdict_agrees_with_simulation(geometry, theta_d, side):
    forces = internal_force(geometry, theta_d, 7.84)
    assume(np.all(np.isfinite(forces)) and np.all(forces > 0))
    config = _config(geometry, theta_d)
    result = analyse(config, with_stable_set=False)
    # Keep to clearly decided cases with time scales a short simulation resolves.
    rate = max(z.real for z in result.linearisation.eigenvalues)
    assume(abs(rate) > 0.05)
    others = [e.theta for e in result.equilibria if abs(e.theta - theta_d) > 1e-9]
    assume(all(abs(t - theta_d) > 1e-2 for t in others))
    offset = 1e-4 * side
    rig = PenalisedRig(geometry, config.dynamics, theta_d + offset, 0.0)
    rig.set_tensions(forces)
    theta_end, _ = rig.advance(min(6.0 / abs(rate), 120.0))
    if result.exact_verdict is ExactVerdict.ASYMPTOTICALLY_STABLE:
        assert abs(theta_end - theta_d) < 0.1 * abs(offset)
    else:
        assert abs(theta_end - theta_d) > 10 * abs(offset)
