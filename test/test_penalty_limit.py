"""The limit epsilon -> 0 of eq:peq: the differences shrink, and the wall turns elastic."""

import math

from musculo_ros.core.penalty_limit import epsilon_study
from musculo_ros.core.stability import analyse


def test_the_penalised_solutions_converge_as_epsilon_shrinks(paper_config):
    # The unstable simulation case runs into theta_min.
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    runs = epsilon_study(config, analysis.tensions, epsilons=(1e-2, 1e-3, 1e-4), t_end=10.0,
                         samples=4001)
    assert [run.epsilon for run in runs] == [1e-2, 1e-3, 1e-4]
    assert math.isnan(runs[0].sup_difference)
    assert runs[2].sup_difference < runs[1].sup_difference
    assert runs[0].penetration > runs[1].penetration > runs[2].penetration > 0.0
    # About sqrt(epsilon): the penetration of a spring of stiffness 1/epsilon hit at speed.
    assert 0.3 < math.log(runs[1].penetration / runs[2].penetration) / math.log(10.0) < 0.7
    assert runs[2].order > 0.0


def test_the_wall_turns_elastic_and_viscosity_leaves_the_contact(paper_config):
    # Contact lasts ~ pi sqrt(epsilon I): the viscosity has ever less time to act in it,
    # and the restitution goes to 1 as exp(-mu pi sqrt(epsilon / I) / 2), the linear
    # spring-damper's. The loss 1 - e shrinks as sqrt(epsilon) (0.024 at 1e-4); the
    # prediction leaves out the muscles' torque during contact, which moves e by
    # O(epsilon): a tenth of the loss or less from epsilon = 1e-3 on, and ten times
    # less a decade further.
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    runs = epsilon_study(config, analysis.tensions, epsilons=(1e-2, 1e-3, 1e-4), t_end=10.0,
                         samples=401)
    restitutions = [run.restitution for run in runs]
    assert restitutions[0] < restitutions[1] < restitutions[2] < 1.0
    dynamics = config.dynamics
    misses = []
    for run in runs[1:]:
        expected = math.exp(-dynamics.viscosity * math.pi
                            * math.sqrt(run.epsilon / dynamics.inertia) / 2.0)
        misses.append(abs(run.restitution - expected))
        assert misses[-1] < 0.1 * (1.0 - expected)  # the loss, predicted to 10 %
    assert misses[1] < 0.3 * misses[0]  # faster than the loss itself (sqrt(10) a decade)
    assert runs[0].contacts < runs[2].contacts  # more bounces before it comes to rest
