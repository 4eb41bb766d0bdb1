"""core.design_robustness: perturbed rigs within their tolerances, and where each rests."""

from dataclasses import replace

from musculo_ros.core.design_map import GEOMETRY_FIELDS
from musculo_ros.core.design_robustness import (perturbed_rigs, rest_of_rig, rig_places,
                                                ROBUSTNESS_ATOL, ROBUSTNESS_RTOL)
from musculo_ros.core.design_space import evaluate_design, Robustness, SweepSpec
from musculo_ros.core.integration import simulate, TensionSchedule
from musculo_ros.core.model import STANDARD_GRAVITY
from musculo_ros.core.stability import analyse
from musculo_ros.core.vocabulary import EquilibriumKind, RestingPlace
import numpy as np
import pytest
from test_design_space import CONFIG, PULLEYS, row_of


def test_perturbed_rigs_stay_within_their_tolerances_and_follow_the_design_index():
    settings = Robustness(64, 11, mass_tolerance=1e-3, length_tolerance=5e-4,
                          relative_tolerance=0.2)
    tensions = np.array([7.84, 7.05])
    geometries, dynamics, rig_tensions = perturbed_rigs(CONFIG, tensions, settings, 3)
    grams = rig_tensions / STANDARD_GRAVITY - tensions / STANDARD_GRAVITY
    assert np.all(np.abs(grams) <= 1e-3 + 1e-12) and np.ptp(grams) > 1e-3
    for geometry in geometries:
        assert geometry is not None
        for name in GEOMETRY_FIELDS:
            assert abs(getattr(geometry, name) - getattr(CONFIG.geometry, name)) <= 5e-4 + 1e-12
    for rig in dynamics:
        assert abs(rig.inertia / CONFIG.dynamics.inertia - 1) <= 0.2 + 1e-12
        assert abs(rig.viscosity / CONFIG.dynamics.viscosity - 1) <= 0.2 + 1e-12
    again = perturbed_rigs(CONFIG, tensions, settings, 3)[2]
    other = perturbed_rigs(CONFIG, tensions, settings, 4)[2]
    assert np.array_equal(again, rig_tensions) and not np.array_equal(other, rig_tensions)


# The experiment's stable arrangement (its rigs converge), its unstable one (they
# end on a joint limit) and one whose rigs still creep at 10 s.
@pytest.mark.parametrize('d1, d2', [(0.198, 0.280), (0.015, 0.015), (0.03, 0.1)])
def test_the_batch_robustness_agrees_with_rigs_simulated_one_by_one(d1, d2):
    # The batch engine (all M rigs at once, DOPRI5) against PenalisedRig (DOP853,
    # restarted at every joint-limit crossing), one rig at a time: each rig rests
    # at the same place.
    settings = Robustness(4, 5, t_end=10.0)
    spec = SweepSpec(CONFIG, PULLEYS, CONFIG.theta_d, angles=20, robustness=settings)
    config = replace(CONFIG, geometry=replace(CONFIG.geometry, d1=d1, d2=d2))
    tensions = np.array([row_of(d1, d2, angles=20)[name] for name in ('tension1_n', 'tension2_n')])
    places = rig_places(spec, config, tensions, settings, 9)
    geometries, dynamics, rig_tensions = perturbed_rigs(config, tensions, settings, 9)
    for k, (geometry, rig, forces) in enumerate(zip(geometries, dynamics, rig_tensions)):
        run = simulate(geometry, rig, TensionSchedule.constant(forces), [0.0, settings.t_end],
                       config.theta0, config.omega0, rtol=ROBUSTNESS_RTOL,
                       atol=ROBUSTNESS_ATOL)
        one_by_one = rest_of_rig(spec, config, geometry, rig, forces, float(run.theta[0, -1]),
                                 float(run.omega[0, -1]))
        assert places[k] is not None
        assert places[k][0] is one_by_one[0], f'rig {k}'
        assert places[k][1] == pytest.approx(one_by_one[1], abs=1e-9)


def test_the_converged_rigs_of_a_design_are_its_robustness():
    settings = Robustness(6, 2)
    spec = SweepSpec(CONFIG, PULLEYS, CONFIG.theta_d, angles=20, robustness=settings)
    row = evaluate_design(spec, 4, [0.198, 0.280])
    tensions = np.array([row['tension1_n'], row['tension2_n']])
    places = rig_places(spec, CONFIG, tensions, settings, 4)
    converged = sum(1 for p in places if p is not None and p[0] is RestingPlace.THETA_D)
    assert row['rigs'] == 6 and row['converged'] == converged
    assert row['p_converge'] == converged / 6


def test_a_rig_resting_at_its_moved_target_converges_and_one_elsewhere_does_not():
    spec = SweepSpec(CONFIG, PULLEYS, CONFIG.theta_d)
    # The paper's rounded weights (7.84 N, 7.05 N) move the target by some 5 mrad:
    # a rig at rest there converges; one at rest on the nominal theta_d has not.
    tensions = np.array([7.84, 7.05])
    place, target = rest_of_rig(spec, CONFIG, CONFIG.geometry, CONFIG.dynamics, tensions,
                                CONFIG.theta_d, 0.0)
    assert 1e-3 < abs(target - CONFIG.theta_d) < 1e-2
    assert place is not RestingPlace.THETA_D
    place = rest_of_rig(spec, CONFIG, CONFIG.geometry, CONFIG.dynamics, tensions, target,
                        0.0)[0]
    assert place is RestingPlace.THETA_D
    far = rest_of_rig(spec, CONFIG, CONFIG.geometry, CONFIG.dynamics, tensions,
                      CONFIG.theta_d + 0.3, 0.0)[0]
    assert far is not RestingPlace.THETA_D
    moving = rest_of_rig(spec, CONFIG, CONFIG.geometry, CONFIG.dynamics, tensions,
                         CONFIG.theta_d, 1.0)[0]
    assert moving is RestingPlace.MOVING


def test_a_rig_resting_on_a_joint_limit_never_converges():
    # The unstable arrangement: the nearest equilibrium to theta_d may be a rest on a
    # limit; the target stays theta_d, and a rest there is JOINT_LIMIT.
    spec = SweepSpec(CONFIG, PULLEYS, CONFIG.theta_d)
    geometry = replace(CONFIG.geometry, d1=0.015, d2=0.015)
    config = replace(CONFIG, geometry=geometry)
    row = row_of(0.015, 0.015, angles=20)
    tensions = np.array([row['tension1_n'], row['tension2_n']])
    limits = [e for e in analyse(config, tensions=tensions, with_stable_set=False).equilibria
              if e.kind is EquilibriumKind.JOINT_LIMIT]
    assert limits
    for limit in limits:
        place, target = rest_of_rig(spec, config, geometry, CONFIG.dynamics, tensions,
                                    limit.theta, 0.0)
        assert place is RestingPlace.JOINT_LIMIT and target == CONFIG.theta_d
