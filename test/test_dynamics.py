"""The eq:peq integrator against an independent tight-tolerance reference."""

import functools
import math
from time import monotonic

from conftest import PAPER_CASES, REPO
from musculo_ros.core import dynamics
from musculo_ros.core.config import config_from_file, config_from_parameters
from musculo_ros.core.dynamics import acceleration, PenalisedRig, penalty_torque, ScalarModel
from musculo_ros.core.model import internal_force, potential_slope
import numpy as np
import pytest
from scipy.integrate import DOP853, solve_ivp


def reference_solution(config, tensions_schedule, t_end):
    """
    Solve eq:peq independently: Radau at rtol 1e-12, region by region.

    Inside the joint range, above theta_max and below theta_min the
    right-hand side is smooth; each region is integrated with its own
    smooth equation until a directed event says the link left it.
    ``tensions_schedule`` is a list of ``(t_start, tensions)``. Returns a
    function of an array of times giving theta.
    """
    geometry, dyn = config.geometry, config.dynamics
    pieces = []
    y = np.array([config.theta0, config.omega0])
    breaks = [t for t, _ in tensions_schedule[1:]] + [t_end]
    t = 0.0

    def region_of(theta, speed):
        if theta > dyn.theta_max or (theta == dyn.theta_max and speed > 0):
            return 'above'
        if theta < dyn.theta_min or (theta == dyn.theta_min and speed < 0):
            return 'below'
        return 'inside'

    for (_, tensions), stop in zip(tensions_schedule, breaks):
        region = region_of(*y)
        while t < stop:
            def rhs(_t, state, region=region, tensions=tensions):
                push = {'inside': 0.0,
                        'above': (state[0] - dyn.theta_max) / dyn.penalty_epsilon,
                        'below': (state[0] - dyn.theta_min) / dyn.penalty_epsilon}[region]
                force = dyn.viscosity * state[1] + push + float(
                    potential_slope(geometry, state[0], tensions))
                return [state[1], -force / dyn.inertia]

            def cross_max(_t, state):
                return state[0] - dyn.theta_max

            def cross_min(_t, state):
                return state[0] - dyn.theta_min
            cross_max.terminal = cross_min.terminal = True
            cross_max.direction = {'inside': 1.0, 'above': -1.0, 'below': 0.0}[region]
            cross_min.direction = {'inside': -1.0, 'above': 0.0, 'below': 1.0}[region]
            events = {'inside': [cross_max, cross_min], 'above': [cross_max],
                      'below': [cross_min]}[region]
            sol = solve_ivp(rhs, (t, stop), y, method='Radau', rtol=1e-12, atol=1e-12,
                            dense_output=True, events=events)
            pieces.append((t, sol.t[-1], sol.sol))
            t, y = sol.t[-1], sol.y[:, -1]
            if sol.status == 1:
                if region == 'inside':
                    region = 'above' if y[0] > 0.5 * (dyn.theta_min + dyn.theta_max) else 'below'
                else:
                    region = 'inside'

    def theta(times):
        out = np.full(len(times), np.nan)
        for k, time in enumerate(times):
            for lo, hi, dense in pieces:
                if lo <= time <= hi:
                    out[k] = dense(time)[0]
                    break
        return out
    return theta


def _jittered_times(t_end, rate, seed):
    # Publish instants of a timer that jitters by up to half a period.
    rng = np.random.default_rng(seed)
    steps = (1.0 + rng.uniform(-0.5, 0.5, int(t_end * rate) + 10)) / rate
    times = np.cumsum(steps)
    return times[times < t_end]


# Rounding-level agreement of a closed form computed two ways, relative to the size of
# what it sums: some 4500 ULP, room for a dozen operations and a sine a few ULP off.
ROUNDING = 1e-12
# How far the cached step responses reach (s).
STEP_HORIZON = 20.0


@functools.lru_cache(maxsize=None)
def step_reference(case):
    """
    Return the reference solution of a paper case under v(theta_d) from t = 0.

    Over STEP_HORIZON seconds; cached, since the node tests compare with it too.
    """
    config = config_from_file(str(REPO / 'config' / f'{case}.yaml'))
    forces = internal_force(config.geometry, config.theta_d, config.control.muscle1_tension)
    return reference_solution(config, [(0.0, forces)], STEP_HORIZON)


@pytest.mark.parametrize('case', PAPER_CASES)
def test_matches_reference_over_ten_seconds(paper_config, case):
    config = paper_config(case)
    forces = internal_force(config.geometry, config.theta_d, config.control.muscle1_tension)
    reference = step_reference(case)
    times = _jittered_times(10.0, 500.0, seed=1)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, config.omega0)
    rig.set_tensions(forces)
    ours = np.array([rig.advance(t)[0] for t in times])
    assert np.max(np.abs(ours - reference(times))) < 1e-6
    if case.endswith('unstable'):
        # The run rests on the lower limit: contact really was exercised.
        assert ours[-1] < config.dynamics.theta_min


def test_result_does_not_depend_on_query_times(paper_config):
    config = paper_config('paper_sim_unstable')
    forces = internal_force(config.geometry, config.theta_d, config.control.muscle1_tension)
    common = np.linspace(0.5, 5.0, 10)
    results = []
    for rate, seed in ((37.0, 2), (1000.0, 3)):
        rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, config.omega0)
        rig.set_tensions(forces)
        times = np.sort(np.concatenate([_jittered_times(5.0, rate, seed), common]))
        states = {t: rig.advance(t) for t in times}
        results.append(np.array([states[t] for t in common]))
    assert np.max(np.abs(results[0] - results[1])) < 1e-9


def test_tension_changes_apply_exactly_when_asked(paper_config):
    config = paper_config('paper_rig_stable')
    first = internal_force(config.geometry, config.theta_d, 7.84)
    second = internal_force(config.geometry, 0.5, 7.84)
    reference = reference_solution(config, [(0.0, np.zeros(2)), (0.2, first), (3.3, second)],
                                   6.0)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, config.omega0)
    times = _jittered_times(6.0, 200.0, seed=4)
    ours = []
    for t in times:
        if ours and times[len(ours) - 1] < 0.2 <= t:
            rig.set_tensions(first, at_time=0.2)
        if ours and times[len(ours) - 1] < 3.3 <= t:
            rig.set_tensions(second, at_time=3.3)
        ours.append(rig.advance(t)[0])
    assert np.max(np.abs(np.array(ours) - reference(times))) < 1e-6
    assert ours[-1] == pytest.approx(0.5, abs=1e-3)


def test_limp_until_commanded(paper_config):
    config = paper_config('paper_rig_stable')
    rig = PenalisedRig(config.geometry, config.dynamics, 0.1, 0.0)
    assert rig.advance(2.0) == (0.1, 0.0)
    assert rig.torque() == 0.0


def test_time_runs_forwards(paper_config):
    config = paper_config('paper_rig_stable')
    rig = PenalisedRig(config.geometry, config.dynamics, 0.1, 0.0)
    rig.advance(1.0)
    with pytest.raises(ValueError):
        rig.advance(0.5)


def test_penalty_pushes_back_beyond_the_limits(paper_config):
    dyn = paper_config('paper_sim_stable').dynamics
    assert penalty_torque(dyn, dyn.theta_max + 1e-3) == pytest.approx(1e-3 / dyn.penalty_epsilon)
    assert penalty_torque(dyn, dyn.theta_min - 2e-3) == pytest.approx(-2e-3 / dyn.penalty_epsilon)
    assert penalty_torque(dyn, 0.5 * (dyn.theta_min + dyn.theta_max)) == 0.0


def test_a_deadline_stops_the_integration_of_a_stiff_rig_and_it_goes_on_later(paper_config):
    # A penalty a million times stiffer than the paper's, and the link thrown
    # into it: DOP853 needs tiny steps. With a deadline already past, advance
    # gives up after one step and keeps its state; without one it gets there,
    # continuing from where it stopped, to the same result.
    values = paper_config('paper_sim_stable').as_parameters()
    values.update({'dynamics.penalty_epsilon': 1e-9, 'omega0': 20.0,
                   'theta0': values['dynamics.theta_max']})
    config = config_from_parameters(values)
    start = (config.theta0, config.omega0)
    rig = PenalisedRig(config.geometry, config.dynamics, *start)
    assert rig.advance(1.0, deadline=monotonic() - 1.0) is None
    assert rig.steps == 1 and rig.time == 0.0 and rig.state() == start
    reference = PenalisedRig(config.geometry, config.dynamics, *start)
    assert rig.advance(0.01) == reference.advance(0.01)
    assert reference.steps > 1  # so the deadline did cut the integration short


@pytest.mark.parametrize('case', PAPER_CASES)
def test_the_scalar_right_hand_side_is_the_models_acceleration(paper_config, case):
    # The integrator's plain-float eq:peq against the vectorised one, on states
    # inside the joint range and beyond both limits, under random tensions: to rounding.
    config = paper_config(case)
    dyn = config.dynamics
    rng = np.random.default_rng(5)
    theta = rng.uniform(dyn.theta_min - 0.1, dyn.theta_max + 0.1, 2000)
    omega = rng.uniform(-8.0, 8.0, theta.size)
    tensions = rng.uniform(0.0, 20.0, 2)
    model = ScalarModel(config.geometry, dyn)
    rhs = model.derivative(tensions)
    ours = np.array([rhs(th, om) for th, om in zip(theta.tolist(), omega.tolist())])
    slopes = np.array([model.potential_slope(th, tuple(tensions.tolist()))
                       for th in theta.tolist()])
    assert np.array_equal(ours[:, 0], omega)  # theta' is omega itself, passed through
    expected = acceleration(config.geometry, dyn, tensions, theta, omega)
    expected_slopes = potential_slope(config.geometry, theta, tensions)
    # One closed form computed two ways (math on floats, NumPy on arrays, whose sine may
    # be a SIMD library's a few ULP off): equal to rounding, relative to the size of the
    # terms summed, since near an equilibrium they cancel. A wrong term would be off by
    # its own size.
    terms = np.sum(np.abs(config.geometry.segment_length_slopes(theta))
                   * np.repeat(np.abs(tensions), 2), axis=-1)
    penalty = np.abs(penalty_torque(dyn, theta))
    assert np.all(np.abs(slopes - expected_slopes) <= ROUNDING * terms)
    assert np.all(np.abs(ours[:, 1] - expected)
                  <= ROUNDING * (dyn.viscosity * np.abs(omega) + terms + penalty) / dyn.inertia)
    assert np.any(theta > dyn.theta_max) and np.any(theta < dyn.theta_min)


def test_the_stepper_takes_scipys_dop853_steps(paper_config):
    # The plain-float DOP853 is scipy's method: on a smooth stretch (no limit
    # reached) about as many steps of about the same sizes, to the same states. Not
    # to the bit: near rest the error estimate is a sum of cancelling terms, whose
    # rounding (scipy's norm may use FMA, this one does not) moves a step size by a
    # few per cent either way, and could move the count by a step.
    config = paper_config('paper_rig_stable')
    forces = internal_force(config.geometry, config.theta_d, 7.84)
    rhs = ScalarModel(config.geometry, config.dynamics).derivative(forces)
    ours = dynamics._Dop853(rhs, 0.0, config.theta0, config.omega0, 1e-10, 1e-12)
    theirs = DOP853(lambda _t, y: np.array(rhs(y[0], y[1])), 0.0,
                    np.array([config.theta0, config.omega0]), math.inf, rtol=1e-10, atol=1e-12)
    our_starts, our_steps, their_starts, their_steps = [], [], [], []
    while ours.t < 5.0:
        ours.step()
        our_starts.append(ours.t_old)
        our_steps.append(ours.t - ours.t_old)
    while theirs.t < 5.0:
        theirs.step()
        their_starts.append(theirs.t_old)
        their_steps.append(theirs.step_size)
    assert len(our_steps) > 50 and abs(len(our_steps) - len(their_steps)) <= 2
    # Each of our steps against scipy's step under its midpoint, so that a step more
    # on one side does not shift the comparison.
    middles = np.array(our_starts) + np.array(our_steps) / 2.0
    under = np.searchsorted(their_starts, middles, side='right') - 1
    assert np.allclose(our_steps, np.array(their_steps)[under], rtol=0.05, atol=0.0)
    # The same first step, by one formula computed two ways: to rounding (its
    # inputs are norms of a few terms; the root of order 8 shrinks their error).
    assert our_steps[0] == pytest.approx(their_steps[0], rel=ROUNDING)
    # Both at rtol 1e-10 and atol 1e-12: as close as their errors, well inside 1e-10.
    assert ours.dense()(5.0) == pytest.approx(tuple(theirs.dense_output()(5.0)), abs=1e-10)
