"""The batch integrator of eq:peq against the one-trajectory reference."""

from dataclasses import replace
import os
import subprocess
import sys

from musculo_ros.core.batch import (COMPILED_FROM, default_engine, Engine, integrate_many,
                                    integrate_rigs, peq_reduced, reduced_constants)
from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.dynamics import acceleration, PenalisedRig, ScalarModel
from musculo_ros.core.stability import analyse
import numba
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


@pytest.mark.parametrize('case', ['paper_sim_stable', 'paper_sim_unstable'])
def test_the_reduced_right_hand_side_is_the_models_acceleration(paper_config, case):
    # One sine and cosine of theta/2 and the angle-sum identities for the eight of
    # theta/2 + alpha: the same function, rounded otherwise. Inside the range, at the
    # limits and past them (the penalty), under the case's tensions and others.
    config = paper_config(case)
    analysis = analyse(config, with_stable_set=False)
    dynamics = config.dynamics
    model = ScalarModel(config.geometry, dynamics)
    theta = np.linspace(dynamics.theta_min - 0.05, dynamics.theta_max + 0.05, 301)
    omega = np.linspace(-6.0, 6.0, theta.size)
    for tensions in (np.asarray(analysis.tensions), np.array([3.0, 17.0]),
                     np.array([20.0, 0.5])):
        constants = reduced_constants(model.constants(tensions))
        reduced = np.array([peq_reduced(th, om, constants) for th, om in zip(theta, omega)])
        assert np.array_equal(reduced[:, 0], omega)
        expected = acceleration(config.geometry, dynamics, tensions, theta, omega)
        # Rounding of terms some 10 rad/s^2 (the penalty's some 1e4 past a limit).
        assert np.allclose(reduced[:, 1], expected, rtol=1e-12, atol=1e-11)


@pytest.mark.parametrize('engine', list(Engine))
# The stable case at the bench's tolerance; the unstable one, whose trajectories come
# to rest in the contact more often, at basin_map's default (at rtol 1e-6 one of these
# strays 1.3e-5 rad on the way).
@pytest.mark.parametrize('case, rtol', [('paper_sim_stable', 1e-6),
                                        ('paper_sim_unstable', 1e-7)])
def test_states_along_the_way_match_the_reference(paper_config, case, rtol, engine):
    # The basin map's accuracy, 1e-5 rad and 1e-4 rad/s, holds not only at the end
    # (where most trajectories have come to rest, and any tolerance would do) but at
    # every time on the way, from the first tenth of a second on, each an integration
    # to that time.
    config = paper_config(case)
    analysis = analyse(config, with_stable_set=False)
    dynamics = config.dynamics
    rng = np.random.default_rng(5)
    theta0 = rng.uniform(dynamics.theta_min, dynamics.theta_max, 24)
    omega0 = rng.uniform(-5.0, 5.0, 24)
    times = (0.1, 0.3, 1.0, 3.0, 10.0)
    rigs = [PenalisedRig(config.geometry, dynamics, theta, omega)
            for theta, omega in zip(theta0, omega0)]
    for rig in rigs:
        rig.set_tensions(analysis.tensions)
    for t_end in times:
        reference = np.array([rig.advance(t_end) for rig in rigs])
        result = integrate_many(config.geometry, dynamics, analysis.tensions, theta0, omega0,
                                t_end, rtol=rtol, atol=rtol * 1e-2, engine=engine)
        assert np.abs(result.theta - reference[:, 0]).max() < THETA_ACCURACY
        assert np.abs(result.omega - reference[:, 1]).max() < OMEGA_ACCURACY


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


_CACHE_PROBE = (
    'from musculo_ros.core.batch import Engine, integrate_many\n'
    'from musculo_ros.core.config import config_from_file\n'
    'import sys\n'
    'config = config_from_file(sys.argv[1])\n'
    'integrate_many(config.geometry, config.dynamics, (7.84, 7.84), [0.1, 0.2], 0.0, 0.01,\n'
    '               engine=Engine.COMPILED)\n')


@pytest.mark.skipif(numba.config.DISABLE_JIT, reason='NUMBA_DISABLE_JIT=1 compiles nothing')
def test_the_compiled_engines_cache_serves_only_the_cpu_it_was_compiled_for(
        tmp_path, config_dir):
    # numba keys a cached function on the CPU (name and features) it was compiled for:
    # code compiled for this CPU is not handed to a process compiling for another
    # (NUMBA_CPU_NAME=generic), which compiles its own, and is handed back to the next
    # process on this CPU. A cache of its own, so that the test starts empty.
    environment = {name: value for name, value in os.environ.items()
                   if name not in ('NUMBA_CPU_NAME', 'NUMBA_CPU_FEATURES')}
    environment.update(NUMBA_CACHE_DIR=str(tmp_path), NUMBA_DEBUG_CACHE='1')

    def cache_events(**extra):
        output = subprocess.run(
            [sys.executable, '-c', _CACHE_PROBE, str(config_dir / 'paper_sim_stable.yaml')],
            env=dict(environment, **extra), check=True, capture_output=True, text=True)
        return [line.split()[2] for line in output.stdout.splitlines()
                if line.startswith('[cache] data') and '_run_batch' in line]
    assert cache_events() == ['saved']
    assert cache_events(NUMBA_CPU_NAME='generic') == ['saved']
    assert cache_events() == ['loaded']


def test_only_a_large_batch_waits_for_the_compiler():
    assert default_engine(COMPILED_FROM - 1) is Engine.NUMPY
    assert default_engine(COMPILED_FROM) is Engine.COMPILED  # numba is in requirements.txt


def test_different_rigs_at_once_end_where_each_ends_on_its_own():
    # integrate_rigs (M rigs, one trajectory each) against integrate_many of each
    # rig alone: the same method on other arrays, so agreement to rounding, not bits.
    config = config_from_parameters({})
    geometries = [config.geometry, replace(config.geometry, d1=0.015, d2=0.015),
                  replace(config.geometry, b1=0.02, d2=0.2)]
    dynamics = [config.dynamics, replace(config.dynamics, inertia=5e-3),
                replace(config.dynamics, viscosity=0.08)]
    tensions = np.array([[7.84, 7.03], [7.84, 7.63], [6.0, 6.5]])
    theta0 = np.array([-0.87, 0.3, 1.2])
    together = integrate_rigs(geometries, dynamics, tensions, theta0, 0.0, 3.0)
    for k in range(3):
        alone = integrate_many(geometries[k], dynamics[k], tensions[k], theta0[k:k + 1], 0.0,
                               3.0, engine=Engine.NUMPY)
        assert together.theta[k] == pytest.approx(alone.theta[0], abs=1e-8)
        assert together.omega[k] == pytest.approx(alone.omega[0], abs=1e-7)
    # The rigs differ: their end states do too.
    assert np.ptp(together.theta) > 0.1
