"""The basin test and the resting place: one rule for the monitor, analyze_bag and the map."""

import dataclasses
import math

from musculo_ros.core.basin_rules import (below_barrier, in_basin, near_equilibrium, predict,
                                          resting_place)
from musculo_ros.core.convergence import ConvergenceStateMachine, JointSample, Onset
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.stability import analyse
from musculo_ros.core.vocabulary import EquilibriumKind, RestingPlace, SettlingFrom
import numpy as np
import pytest

TOLERANCE = 1e-3      # rad, the monitor's default
REST_VELOCITY = 1e-3  # rad/s, the monitor's default


@pytest.mark.parametrize('offset', [1e-6, -1e-6])
def test_a_basin_ending_at_theta_min_holds_a_state_at_the_limit(paper_config, offset):
    # Both ends of the basin of paper_sim_stable are the joint limits. The penalty
    # holds the link in there: 1e-6 rad inside the limit, or 1e-6 rad past it on
    # the penalty, is in the basin for the monitor and for the map alike.
    config = paper_config('paper_sim_stable')
    analysis = analyse(config, with_stable_set=False)
    dynamics = config.dynamics
    assert analysis.basin == (dynamics.theta_min, dynamics.theta_max)
    theta = dynamics.theta_min + offset
    assert in_basin(analysis, dynamics, theta)
    # The monitor: a run starting there is predicted to converge.
    onset = Onset(JointSample(0.0, theta, 0.0), SettlingFrom.COMMAND)
    machine = ConvergenceStateMachine(TOLERANCE, 0.5, REST_VELOCITY, analysis, config.geometry,
                                      dynamics, onset)
    assert machine.prediction.converges is True
    # The map's energy estimate holds it too, and so does the simulation.
    assert below_barrier(analysis, config.geometry, dynamics, theta, 0.0)
    rig = PenalisedRig(config.geometry, dynamics, theta, 0.0)
    rig.set_tensions(analysis.tensions)
    end_theta, end_omega = rig.advance(10.0)
    assert resting_place(analysis, end_theta, end_omega, TOLERANCE,
                         REST_VELOCITY) is RestingPlace.THETA_D


def test_a_basin_end_at_a_barrier_is_one(paper_config):
    # theta_d = -0.8 of the device's unstable arrangement: the basin runs from the
    # lower limit (no barrier) to a maximum of P near -0.43 rad (a barrier).
    config = paper_config('paper_rig_unstable').with_theta_d(-0.8)
    analysis = analyse(config, with_stable_set=False)
    dynamics = config.dynamics
    lo, hi = analysis.basin
    assert lo == dynamics.theta_min and hi < dynamics.theta_max
    theta = np.array([lo - 1e-6, lo + 1e-6, hi - 1e-6, hi + 1e-6])
    assert list(in_basin(analysis, dynamics, theta)) == [True, True, True, False]
    assert predict(analysis, config.geometry, dynamics, hi + 1e-6, 0.0).converges is None
    # Inside, the energy test still decides: at rest near theta_d it holds, with
    # more energy than the barrier it does not.
    omega = np.array([0.0, 0.0, 10.0])
    inside = below_barrier(analysis, config.geometry, dynamics, [-0.8, hi + 1e-6, -0.8], omega)
    assert list(inside) == [True, False, False]


def test_no_basin_holds_nothing(paper_config):
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    assert analysis.basin is None
    theta = np.linspace(config.dynamics.theta_min, config.dynamics.theta_max, 7)
    assert not in_basin(analysis, config.dynamics, theta).any()
    assert not below_barrier(analysis, config.geometry, config.dynamics, theta, 0.0).any()


def _three_equilibria(paper_config):
    # A stable theta_d = -0.8, a barrier (unstable) at -0.433, a stable one at 1.418.
    config = paper_config('paper_rig_unstable').with_theta_d(-0.8)
    analysis = analyse(config, with_stable_set=False)
    theta_d, barrier, other = (e.theta for e in analysis.equilibria)
    assert not analysis.equilibria[1].stable and analysis.equilibria[2].stable
    return analysis, theta_d, barrier, other


# (theta relative to an equilibrium, omega, the place); tolerance and rest_velocity 1e-3.
TABLE = [
    ('theta_d', 0.0, 0.0, RestingPlace.THETA_D),
    ('theta_d', 0.9e-3, -0.9e-3, RestingPlace.THETA_D),
    ('theta_d', -1.1e-3, 0.0, RestingPlace.ELSEWHERE),   # outside the band: still creeping
    ('theta_d', 5e-3, 1e-4, RestingPlace.ELSEWHERE),
    ('theta_d', 0.0, 2e-3, RestingPlace.MOVING),
    ('theta_d', 0.0, -1e-3, RestingPlace.MOVING),        # at rest means below rest_velocity
    ('theta_d', 0.5, 0.0, RestingPlace.ELSEWHERE),       # far from every equilibrium
    ('other', 0.0, 0.0, RestingPlace.EQUILIBRIUM),
    ('other', -9e-3, 5e-4, RestingPlace.EQUILIBRIUM),    # within near_equilibrium = 1e-2
    ('other', 1.1e-2, 0.0, RestingPlace.ELSEWHERE),
    ('other', 0.0, 0.1, RestingPlace.MOVING),
    ('barrier', 2e-3, 0.0, RestingPlace.EQUILIBRIUM),    # balanced on the barrier, for now
    ('barrier', 0.0, math.nan, RestingPlace.UNKNOWN),
    ('barrier', math.nan, 0.0, RestingPlace.UNKNOWN),
]


@pytest.mark.parametrize('near, offset, omega, place', TABLE)
def test_resting_place_of_hand_placed_states(paper_config, near, offset, omega, place):
    analysis, theta_d, barrier, other = _three_equilibria(paper_config)
    theta = {'theta_d': theta_d, 'barrier': barrier, 'other': other}[near] + offset
    assert resting_place(analysis, theta, omega, TOLERANCE, REST_VELOCITY) is place


def test_a_rest_at_the_penalty_is_at_a_joint_limit(paper_config):
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    limits = [e.theta for e in analysis.equilibria if e.kind is EquilibriumKind.JOINT_LIMIT]
    assert len(limits) == 2 and limits[0] < config.dynamics.theta_min
    for limit in limits:
        for offset in (0.0, 5e-3, -5e-3):
            assert resting_place(analysis, limit + offset, 1e-4, TOLERANCE,
                                 REST_VELOCITY) is RestingPlace.JOINT_LIMIT
        assert resting_place(analysis, limits[0] + 0.02, 0.0, TOLERANCE,
                             REST_VELOCITY) is RestingPlace.ELSEWHERE
    # An unstable theta_d is theta_d too: a link held there rests at it.
    assert resting_place(analysis, config.theta_d, 0.0, TOLERANCE,
                         REST_VELOCITY) is RestingPlace.THETA_D


def test_near_an_equilibrium_grows_with_the_tolerance(paper_config):
    assert near_equilibrium(1e-3) == 1e-2 and near_equilibrium(1e-4) == 1e-2
    assert near_equilibrium(1e-2) == pytest.approx(0.1)
    analysis, theta_d, _, other = _three_equilibria(paper_config)
    assert resting_place(analysis, other + 0.05, 0.0, 1e-3,
                         REST_VELOCITY) is RestingPlace.ELSEWHERE
    assert resting_place(analysis, other + 0.05, 0.0, 1e-2,
                         REST_VELOCITY) is RestingPlace.EQUILIBRIUM
    assert resting_place(analysis, theta_d + 5e-3, 0.0, 1e-2,
                         REST_VELOCITY) is RestingPlace.THETA_D


def test_without_equilibria_a_rest_is_elsewhere(paper_config):
    analysis, theta_d, _, other = _three_equilibria(paper_config)
    bare = dataclasses.replace(analysis, equilibria=[])
    assert resting_place(bare, other, 0.0, TOLERANCE, REST_VELOCITY) is RestingPlace.ELSEWHERE
    assert resting_place(bare, theta_d, 0.0, TOLERANCE, REST_VELOCITY) is RestingPlace.THETA_D
