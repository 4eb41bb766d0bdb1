"""The paper's theorem and the exact criterion on the paper's cases, and as properties."""

import math

from conftest import PAPER_CASES
from hypothesis import assume, given, HealthCheck, settings, strategies as st
from musculo_ros.config import Control, Dynamics, RigConfig
from musculo_ros.dynamics import PenalisedRig
from musculo_ros.errors import InvalidParameter
from musculo_ros.model import internal_force, potential_slope, RigGeometry, SEGMENTS, stiffness
from musculo_ros.stability import (analyse, check_theorem, equilibria, exact_stable_set,
                                   lemma_interval, linearise, resolve_theta0, theorem_interval,
                                   theta0_bound)
import numpy as np
import pytest


def test_example1_theorem_interval_ends_at_pi_over_6(paper_config):
    config = paper_config('paper_sim_stable')
    theta0 = resolve_theta0(config.geometry)
    interval = theorem_interval(config.geometry, theta0)
    assert interval[1] == pytest.approx(math.pi / 6, abs=1e-12)
    assert interval[0] <= 0.0  # the paper's (0, pi/6) lies inside
    assert check_theorem(config.geometry, math.pi / 12).holds


@pytest.mark.parametrize('case', ['paper_sim_stable', 'paper_rig_stable'])
def test_stable_cases(paper_config, case):
    result = analyse(paper_config(case))
    assert result.theorem.holds
    assert result.stiffness > 0
    assert result.exact_verdict == 'asymptotically_stable'
    assert [e.theta for e in result.equilibria if e.kind == 'interior'] == \
        [pytest.approx(math.pi / 12, abs=1e-12)]
    config = paper_config(case)
    assert result.basin == (config.dynamics.theta_min, config.dynamics.theta_max)


@pytest.mark.parametrize('case', ['paper_sim_unstable', 'paper_rig_unstable'])
def test_unstable_cases(paper_config, case):
    result = analyse(paper_config(case))
    assert not result.theorem.holds
    assert result.stiffness < 0
    assert result.exact_verdict == 'unstable'
    assert result.basin is None
    target = [e for e in result.equilibria if abs(e.theta - math.pi / 12) < 1e-9]
    assert len(target) == 1 and not target[0].stable
    # Falling off theta_d towards the lower limit ends resting on the penalty there.
    lower = min(result.equilibria, key=lambda e: e.theta)
    assert lower.kind == 'joint_limit' and lower.stable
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


@pytest.mark.parametrize('case', PAPER_CASES)
def test_theorem_interval_lies_inside_the_exact_stable_set(paper_config, case):
    result = analyse(paper_config(case))
    if result.theorem.interval is not None:
        assert 0 < result.theorem_coverage <= 1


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
@given(any_geometry, st.floats(-0.7, 2.5))
def test_theorem_never_guarantees_an_unstable_target(geometry, theta_d):
    check = check_theorem(geometry, theta_d)
    if check.holds:
        forces = internal_force(geometry, theta_d, 7.84)
        assert np.all(forces > 0)
        assert stiffness(geometry, theta_d, forces) > 0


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
    if result.exact_verdict == 'asymptotically_stable':
        assert abs(theta_end - theta_d) < 0.1 * abs(offset)
    else:
        assert abs(theta_end - theta_d) > 10 * abs(offset)
