"""The batch integrator of eq:peq against the one-trajectory reference."""

from musculo_ros.core.batch import COMPILED_FROM, default_engine, Engine, integrate_many
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.stability import analyse
import numpy as np
import pytest


# How close an end state of integrate_many comes to the reference below over 5 to 10 s
# at rtol 1e-7 or tighter: its global error, most of it from the kinks of the penalty.
THETA_ACCURACY = 1e-5  # rad
OMEGA_ACCURACY = 1e-4  # rad/s


def _reference(config, tensions, theta0, omega0, t_end):
    """Return end states by PenalisedRig: DOP853 at rtol 1e-10, restarted at every crossing."""
    ends = []
    for theta, omega in zip(theta0, omega0):
        rig = PenalisedRig(config.geometry, config.dynamics, theta, omega)
        rig.set_tensions(tensions)
        ends.append(rig.advance(t_end))
    return np.array(ends)


@pytest.mark.parametrize('engine', list(Engine))
@pytest.mark.parametrize('case', ['paper_sim_stable', 'paper_sim_unstable'])
def test_end_states_match_the_reference_within_the_accuracy(paper_config, case, engine):
    config = paper_config(case)
    analysis = analyse(config, with_stable_set=False)
    rng = np.random.default_rng(7)
    dynamics = config.dynamics
    theta0 = rng.uniform(dynamics.theta_min, dynamics.theta_max, 40)
    omega0 = rng.uniform(-6.0, 6.0, 40)
    result = integrate_many(config.geometry, dynamics, analysis.tensions, theta0, omega0, 10.0,
                            engine=engine)
    reference = _reference(config, analysis.tensions, theta0, omega0, 10.0)
    assert np.abs(result.theta - reference[:, 0]).max() < THETA_ACCURACY
    assert np.abs(result.omega - reference[:, 1]).max() < OMEGA_ACCURACY
    if case == 'paper_sim_unstable':
        # Some of them ran into a joint limit: the stiff contact is in the test.
        assert np.any(np.abs(reference[:, 0] - dynamics.theta_min) < 0.01)


def test_a_trajectory_does_not_depend_on_its_batch(paper_config):
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    alone = integrate_many(config.geometry, config.dynamics, analysis.tensions, [0.3], [1.0],
                           5.0)
    together = integrate_many(config.geometry, config.dynamics, analysis.tensions,
                              [-0.01, 0.3, 0.7], [-4.0, 1.0, 3.0], 5.0)
    # The same NumPy code on the same values, element by element: the same bits (each
    # trajectory keeps its own step size; a shared one would move them by ~rtol).
    assert together.theta[1] == alone.theta[0] and together.omega[1] == alone.omega[0]
    assert together.steps[1] == alone.steps[0]


def test_the_cost_is_counted_and_stiff_contact_costs_more(paper_config):
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    # From 0.6 rad the link coasts, at 1 rad/s, to short of theta_max; at 3 rad/s it
    # hits the limit and comes to rest in the penalty, whose stiffness 1/epsilon
    # holds the explicit method to small steps.
    theta0, omega0 = [0.6, 0.6], [1.0, 3.0]
    result = integrate_many(config.geometry, config.dynamics, analysis.tensions, theta0,
                            omega0, 2.0)
    assert np.all(result.evaluations == 6 * (result.steps + result.rejected) + 1)
    assert np.all(result.steps > 0)
    crossings = []
    for theta, omega in zip(theta0, omega0):
        rig = PenalisedRig(config.geometry, config.dynamics, theta, omega)
        rig.set_tensions(analysis.tensions)
        rig.advance(2.0)
        crossings.append(len(rig.crossings))
    assert crossings[0] == 0 and crossings[1] > 0  # clear of the limit, and into it
    assert result.evaluations[1] > 4 * result.evaluations[0]


def test_omega0_may_be_one_value_for_all(paper_config):
    config = paper_config('paper_sim_stable')
    analysis = analyse(config, with_stable_set=False)
    result = integrate_many(config.geometry, config.dynamics, analysis.tensions,
                            [0.1, 0.2], 0.0, 0.5)
    assert result.theta.shape == (2,) and np.all(np.isfinite(result.omega))


# How far the compiled engine's step counts may stray from the NumPy engine's. The two
# run the same method and step control, but not the same bits: NumPy may take its sine
# and cosine from a SIMD library (SVML on AVX-512, a few ULP off), numba takes the C
# library's, and a compiler may contract multiply-adds. Where an error estimate lies
# within rounding of 1, one engine accepts the step the other rejects; each such flip
# costs a few steps, and flips recur in stiff contact, where the controller holds the
# step size at the stability limit. Seen: 2 accepted steps in 1857 (an Intel Xeon with
# AVX-512); 17 rejected in 2308 tried (NUMBA_DISABLE_JIT=1); 13 accepted in 318, and
# rejected 4 % of those tried, with NumPy's sine and cosine moved by up to 4 ULP.
STEP_SLACK = (0.05, 2)  # relative to the NumPy engine's accepted steps, and absolute
REJECTION_SLACK = (0.05, 2)  # relative to the NumPy engine's tried steps, and absolute


@pytest.mark.parametrize('case', ['paper_sim_stable', 'paper_sim_unstable'])
def test_the_compiled_engine_takes_the_numpy_engines_steps(paper_config, case):
    # The same method and step control: step counts within the slack above.
    config = paper_config(case)
    analysis = analyse(config, with_stable_set=False)
    rng = np.random.default_rng(3)
    theta0 = rng.uniform(config.dynamics.theta_min, config.dynamics.theta_max, 60)
    omega0 = rng.uniform(-6.0, 6.0, 60)
    rtol, atol = 1e-7, 1e-9
    compiled, vectorised = (integrate_many(config.geometry, config.dynamics,
                                           analysis.tensions, theta0, omega0, 5.0, rtol=rtol,
                                           atol=atol, engine=engine)
                            for engine in (Engine.COMPILED, Engine.NUMPY))
    relative, absolute = STEP_SLACK
    assert np.all(np.abs(compiled.steps - vectorised.steps)
                  <= relative * vectorised.steps + absolute)
    relative, absolute = REJECTION_SLACK
    assert np.all(np.abs(compiled.rejected - vectorised.rejected)
                  <= relative * (vectorised.steps + vectorised.rejected) + absolute)
    # End states as close as the accuracy asked of either engine against the reference:
    # at rtol 1e-7 each is some 3e-6 rad and 2e-5 rad/s from it. Where their steps part,
    # in stiff contact, the error control bounds each step's error but not its sign,
    # and at the stability limit the errors are not damped: not the same bits.
    assert np.abs(compiled.theta - vectorised.theta).max() < THETA_ACCURACY
    assert np.abs(compiled.omega - vectorised.omega).max() < OMEGA_ACCURACY
    if case == 'paper_sim_unstable':
        assert vectorised.steps.max() > 1000  # some came to rest in the stiff contact


def test_the_compiled_engine_also_gives_up_on_a_trajectory_that_stalls(paper_config):
    config = paper_config('paper_sim_stable')
    analysis = analyse(config, with_stable_set=False)
    for engine in Engine:
        with pytest.raises(RuntimeError, match='more than 5 steps'):
            integrate_many(config.geometry, config.dynamics, analysis.tensions, [0.1, 0.2],
                           0.0, 10.0, max_steps=5, engine=engine)


def test_only_a_large_batch_waits_for_the_compiler():
    assert default_engine(COMPILED_FROM - 1) is Engine.NUMPY
    assert default_engine(COMPILED_FROM) is Engine.COMPILED  # numba is in requirements.txt
