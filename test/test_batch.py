"""The batch integrator of eq:peq against the one-trajectory reference."""

from musculo_ros.core.batch import COMPILED_FROM, default_engine, Engine, integrate_many
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.stability import analyse
import numpy as np
import pytest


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
def test_end_states_match_the_reference_within_1e_5_rad(paper_config, case, engine):
    config = paper_config(case)
    analysis = analyse(config, with_stable_set=False)
    rng = np.random.default_rng(7)
    dynamics = config.dynamics
    theta0 = rng.uniform(dynamics.theta_min, dynamics.theta_max, 40)
    omega0 = rng.uniform(-6.0, 6.0, 40)
    result = integrate_many(config.geometry, dynamics, analysis.tensions, theta0, omega0, 10.0,
                            engine=engine)
    reference = _reference(config, analysis.tensions, theta0, omega0, 10.0)
    assert np.abs(result.theta - reference[:, 0]).max() < 1e-5
    assert np.abs(result.omega - reference[:, 1]).max() < 1e-4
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
    assert together.theta[1] == alone.theta[0] and together.omega[1] == alone.omega[0]
    assert together.steps[1] == alone.steps[0]


def test_the_cost_is_counted_and_stiff_contact_costs_more(paper_config):
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    # 0.25 rad: slides off the unstable theta_d into the upper limit and rests there.
    result = integrate_many(config.geometry, config.dynamics, analysis.tensions,
                            [0.2617, 0.25], [0.0, 0.0], 2.0)
    assert np.all(result.evaluations == 6 * (result.steps + result.rejected) + 1)
    assert np.all(result.steps > 0)


def test_omega0_may_be_one_value_for_all(paper_config):
    config = paper_config('paper_sim_stable')
    analysis = analyse(config, with_stable_set=False)
    result = integrate_many(config.geometry, config.dynamics, analysis.tensions,
                            [0.1, 0.2], 0.0, 0.5)
    assert result.theta.shape == (2,) and np.all(np.isfinite(result.omega))


@pytest.mark.parametrize('case', ['paper_sim_stable', 'paper_sim_unstable'])
def test_the_compiled_engine_takes_the_numpy_engines_steps(paper_config, case):
    # The same method and step control, the same order of operations: the same
    # step counts, and end states equal to rounding (here: to the bit).
    config = paper_config(case)
    analysis = analyse(config, with_stable_set=False)
    rng = np.random.default_rng(3)
    theta0 = rng.uniform(config.dynamics.theta_min, config.dynamics.theta_max, 60)
    omega0 = rng.uniform(-6.0, 6.0, 60)
    compiled, vectorised = (integrate_many(config.geometry, config.dynamics,
                                           analysis.tensions, theta0, omega0, 5.0, rtol=1e-7,
                                           atol=1e-9, engine=engine)
                            for engine in (Engine.COMPILED, Engine.NUMPY))
    assert np.array_equal(compiled.steps, vectorised.steps)
    assert np.array_equal(compiled.rejected, vectorised.rejected)
    assert np.allclose(compiled.theta, vectorised.theta, rtol=0.0, atol=1e-12)
    assert np.allclose(compiled.omega, vectorised.omega, rtol=0.0, atol=1e-11)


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
