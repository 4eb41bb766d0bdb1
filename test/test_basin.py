"""The simulated basin: where end states rest, and the energy estimate inside the basin."""

from musculo_ros.core.basin import basin_grid, CODES, PLACES
from musculo_ros.core.basin_rules import below_barrier, resting_place
from musculo_ros.core.batch import Engine
from musculo_ros.core.stability import analyse
from musculo_ros.core.vocabulary import RestingPlace
import numpy as np
import pytest


def test_the_map_places_end_states_by_the_monitors_rule(paper_config):
    # One state, one name: the map's code of each end state is the resting place the
    # monitor gives it with its default tolerance and rest velocity (1e-3 rad, rad/s).
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    basin = basin_grid(config, analysis, grid=(9, 6), omega_max=2.0, t_end=3.0)
    places = [resting_place(analysis, theta, omega, 1e-3, 1e-3)
              for theta, omega in zip(basin.end_theta.ravel(), basin.end_omega.ravel())]
    assert [PLACES[code] for code in basin.classes.ravel()] == places
    assert {RestingPlace.JOINT_LIMIT, RestingPlace.MOVING} <= set(places)
    counts = basin.counts()
    assert list(counts) == [place.value for place in PLACES]
    assert counts == {place.value: places.count(place) for place in PLACES}
    # A wider tolerance is the monitor's wider rule, on the same end states.
    wide = basin_grid(config, analysis, grid=(9, 6), omega_max=2.0, t_end=3.0,
                      tolerance=0.05, rest_velocity=0.5)
    assert [PLACES[code] for code in wide.classes.ravel()] == [
        resting_place(analysis, theta, omega, 0.05, 0.5)
        for theta, omega in zip(wide.end_theta.ravel(), wide.end_omega.ravel())]
    assert not np.array_equal(wide.classes, basin.classes)


def test_the_first_codes_keep_their_colours():
    assert [CODES[place] for place in (RestingPlace.THETA_D, RestingPlace.EQUILIBRIUM,
                                       RestingPlace.JOINT_LIMIT, RestingPlace.MOVING)] == [
        0, 1, 2, 3]
    assert sorted(CODES.values()) == list(range(len(RestingPlace)))


def test_every_state_of_the_energy_estimate_reaches_theta_d(paper_config):
    # The estimate is a proof (V decreases and cannot cross the barrier):
    # the simulation must agree at every grid point inside it.
    config = paper_config('paper_rig_unstable').with_theta_d(-0.8)
    analysis = analyse(config, with_stable_set=False)
    basin = basin_grid(config, analysis, grid=(40, 30), omega_max=1.0, t_end=40.0)
    theta, omega = np.meshgrid(basin.theta, basin.omega)
    inside = below_barrier(analysis, config.geometry, config.dynamics, theta, omega)
    assert inside.sum() >= 20
    assert np.all(basin.classes[inside] == CODES[RestingPlace.THETA_D])
    # ... and the basin is larger than the estimate: it is a lower bound.
    assert np.count_nonzero(basin.classes == CODES[RestingPlace.THETA_D]) > inside.sum()
    # Beyond the barrier at -0.43 rad the link goes to the other stable equilibrium.
    assert CODES[RestingPlace.EQUILIBRIUM] in basin.classes


def test_the_unstable_paper_case_never_reaches_theta_d(paper_config):
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    basin = basin_grid(config, analysis, grid=(25, 10), t_end=10.0)
    counts = basin.counts()
    assert counts['theta_d'] == 0 and basin.fraction == 0.0
    assert counts['equilibrium'] == 0  # the only others are the two limit rests
    # Most rest on a limit within 10 s; the rest still creep away from the unstable
    # theta_d (its unstable eigenvalue is about P''/mu = -0.13 1/s), moving or not yet.
    assert counts['joint_limit'] > 0.5 * basin.classes.size
    assert counts['joint_limit'] + counts['moving'] + counts['elsewhere'] == 250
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
