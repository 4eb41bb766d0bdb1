"""The simulated basin: classes of end states, and the energy estimate inside the basin."""

from musculo_ros.core.basin import basin_grid, classify, EndClass, energy_estimate
from musculo_ros.core.batch import Engine
from musculo_ros.core.stability import analyse
import numpy as np
import pytest


def test_end_states_are_classified(paper_config):
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    limits = [e.theta for e in analysis.equilibria if e.kind == 'joint_limit']
    theta = np.array([limits[0], limits[1], analysis.theta_d, 0.5, limits[0]])
    omega = np.array([0.0, 1e-4, 0.0, 0.0, 0.5])
    assert list(classify(analysis, theta, omega)) == [
        EndClass.JOINT_LIMIT, EndClass.JOINT_LIMIT, EndClass.THETA_D, EndClass.NOT_SETTLED,
        EndClass.NOT_SETTLED]


def test_every_state_of_the_energy_estimate_reaches_theta_d(paper_config):
    # The estimate is a proof (V decreases and cannot cross the barrier):
    # the simulation must agree at every grid point inside it.
    config = paper_config('paper_rig_unstable').with_theta_d(-0.8)
    analysis = analyse(config, with_stable_set=False)
    basin = basin_grid(config, analysis, grid=(40, 30), omega_max=1.0, t_end=40.0)
    theta, omega = np.meshgrid(basin.theta, basin.omega)
    inside = energy_estimate(analysis, config.geometry, config.dynamics, theta, omega)
    assert inside.sum() >= 20
    assert np.all(basin.classes[inside] == EndClass.THETA_D)
    # ... and the basin is larger than the estimate: it is a lower bound.
    assert np.count_nonzero(basin.classes == EndClass.THETA_D) > inside.sum()
    # Beyond the barrier at -0.43 rad the link goes to the other stable equilibrium.
    assert EndClass.OTHER_EQUILIBRIUM in basin.classes


def test_the_unstable_paper_case_never_reaches_theta_d(paper_config):
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    basin = basin_grid(config, analysis, grid=(25, 10), t_end=10.0)
    counts = basin.counts()
    assert counts['theta_d'] == 0 and basin.fraction == 0.0
    assert counts['other_equilibrium'] == 0  # the only others are the two limit rests
    # Most rest on a limit within 10 s; the rest still creep away from the unstable
    # theta_d (its unstable eigenvalue is about P''/mu = -0.13 1/s).
    assert counts['joint_limit'] > 0.5 * basin.classes.size
    assert sum(counts.values()) == 250


def test_the_stable_paper_case_reaches_theta_d_from_everywhere(paper_config):
    config = paper_config('paper_sim_stable')
    analysis = analyse(config, with_stable_set=False)
    basin = basin_grid(config, analysis, grid=(20, 10), t_end=10.0)
    assert basin.fraction == 1.0


@pytest.mark.parametrize('engine', list(Engine))
def test_a_grid_in_chunks_gives_the_bits_of_one_call(paper_config, engine):
    # Each trajectory keeps its own step control, so the chunks (which let a signal
    # and a progress bar in) must change no trajectory: the same code, run twice.
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    options = {'grid': (12, 8), 'omega_max': 5.0, 't_end': 2.0, 'engine': engine}
    whole = basin_grid(config, analysis, chunk=12 * 8, **options)
    done = []
    fixed = basin_grid(config, analysis, chunk=40, progress=done.append, **options)
    assert done == [40, 80, 96]
    done.clear()
    sized = basin_grid(config, analysis, progress=done.append, **options)  # sized by time
    assert done[-1] == 96 and done == sorted(done)
    # Stiff trajectories (in contact with a limit) among easy ones: steps of all sizes.
    assert whole.evaluations.max() > 2 * np.median(whole.evaluations)
    for chunked in (fixed, sized):
        np.testing.assert_array_equal(chunked.end_theta, whole.end_theta)
        np.testing.assert_array_equal(chunked.end_omega, whole.end_omega)
        np.testing.assert_array_equal(chunked.evaluations, whole.evaluations)
        np.testing.assert_array_equal(chunked.classes, whole.classes)
