"""The monitor's core: states, settling time and consistency, without ROS."""

import math

from musculo_ros.config import config_from_parameters
from musculo_ros.convergence import ConvergenceTracker
from musculo_ros.dynamics import PenalisedRig
from musculo_ros.model import internal_force, joint_torque
from musculo_ros.stability import analyse
import pytest


def simulate(config, tracker, t_end, rate=200.0, command_at=0.0):
    """Feed the tracker joint states of a simulated run; tensions from ``command_at``."""
    forces = internal_force(config.geometry, config.theta_d, config.control.muscle1_tension)
    assert forces[0] == config.control.muscle1_tension
    tracker.command(analyse(config, with_stable_set=False), config.geometry,
                    config.dynamics)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, config.omega0)
    states = []
    for k in range(int(t_end * rate) + 1):
        t = k / rate
        if t >= command_at and not rig.tensions.any():
            rig.set_tensions(forces, at_time=t)
        theta, omega = rig.advance(t)
        states.append(tracker.update(t, theta, omega, rig.torque()))
    return states


def test_stable_case_converges_with_the_linearisations_settling_time(paper_config):
    config = paper_config('paper_sim_stable')
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    states = simulate(config, tracker, 8.0, command_at=1.0)
    assert states[0] == 'waiting'  # limp until the command reaches the rig
    assert 'converging' in states and states[-1] == 'converged'
    assert tracker.consistent
    # Slow mode of I x'' + mu x' + P'' x = 0 from pi/18 down to 1e-3 rad.
    lin = analyse(config, with_stable_set=False).linearisation
    slow, fast = sorted((-z.real for z in lin.eigenvalues))
    amplitude = (math.pi / 12 - math.pi / 18) * fast / (fast - slow)
    assert tracker.settling_time == pytest.approx(math.log(amplitude / 1e-3) / slow, abs=0.02)


def test_unstable_case_diverges_to_the_joint_limit(paper_config):
    config = paper_config('paper_sim_unstable')
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    states = simulate(config, tracker, 40.0)
    assert states[-1] == 'diverged'
    assert tracker.resting_place() == 'joint_limit'
    assert tracker.consistent
    assert not tracker.prediction.converges


def test_leaving_the_basin_contradicts_the_prediction(paper_config):
    # theta_d = -0.8 of the device's unstable arrangement is stable, its basin
    # bounded above by a maximum of P near -0.43 rad.
    config = paper_config('paper_rig_unstable').with_theta_d(-0.8)
    analysis = analyse(config, with_stable_set=False)
    assert analysis.exact_verdict == 'asymptotically_stable'
    barrier = analysis.basin[1]
    assert barrier < config.dynamics.theta_max
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    tracker.command(analysis, config.geometry, config.dynamics)
    tracker.update(0.0, -0.7, 0.0)
    assert tracker.prediction.converges
    tracker.update(0.01, barrier + 0.05, 0.0)  # what no dissipative motion can do
    assert tracker.state == 'diverged'
    assert not tracker.consistent


def test_starting_beyond_a_barrier_predicts_nothing(paper_config):
    config = paper_config('paper_rig_unstable').with_theta_d(-0.8)
    analysis = analyse(config, with_stable_set=False)
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    tracker.command(analysis, config.geometry, config.dynamics)
    tracker.update(0.0, analysis.basin[1] + 0.1, -6.0)
    assert tracker.prediction.converges is None
    assert tracker.consistent


def test_a_slow_approach_is_not_a_rest_elsewhere(paper_config):
    # Near the edge of the stable set P'' is tiny and the approach takes minutes.
    base = paper_config('paper_rig_unstable')
    edge = analyse(base).stable_intervals[0][1]
    config = base.with_theta_d(edge - 0.02)
    analysis = analyse(config, with_stable_set=False)
    assert analysis.linearisation.time_constant > 20.0
    values = config.as_parameters()
    values['theta0'] = config.theta_d - 0.012
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    states = simulate(config_from_parameters(values), tracker, 300.0, rate=20.0)
    assert 'diverged' not in states
    assert states[-1] == 'converged' and tracker.consistent


def test_going_past_a_joint_limit_is_not_leaving_the_basin(paper_config):
    values = paper_config('paper_sim_stable').as_parameters()
    values['omega0'] = 15.0  # thrown past theta_max, the penalty brings it back
    config = config_from_parameters(values)
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, config.omega0)
    rig.set_tensions(internal_force(config.geometry, config.theta_d, 7.84))
    assert max(rig.advance(k / 1000)[0] for k in range(300)) > config.dynamics.theta_max
    states = simulate(config, tracker, 12.0)
    assert 'diverged' not in states and states[-1] == 'converged'
    assert tracker.consistent


def test_no_interior_equilibrium_gives_no_prediction(paper_config):
    config = paper_config('paper_rig_stable')
    analysis = analyse(config, with_stable_set=False)
    analysis.basin = None  # as for a theta_d on or beyond a joint limit
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    tracker.command(analysis, config.geometry, config.dynamics)
    assert tracker.update(0.0, 0.1, 0.0) == 'converging'
    assert tracker.prediction.converges is None


def test_stale_and_recovery_and_clock_restart(paper_config):
    config = paper_config('paper_rig_stable')
    tracker = ConvergenceTracker(1e-3, 0.2, 1e-3)
    analysis = analyse(config, with_stable_set=False)
    tracker.command(analysis, config.geometry, config.dynamics)
    for k in range(100):
        tracker.update(k * 0.01, config.theta_d, 0.0)
    assert tracker.state == 'converged'
    tracker.mark_stale()
    assert tracker.state == 'stale'
    # The rig restarts: its clock starts again from zero.
    tracker.update(0.0, config.theta0, 0.0)
    assert tracker.state == 'converging'
    assert math.isnan(tracker.settling_time)


def test_effort_of_an_old_command_does_not_start_the_clock(paper_config):
    config = paper_config('paper_rig_stable')
    tracker = ConvergenceTracker(1e-3, 0.2, 1e-3)
    tracker.command(analyse(config, with_stable_set=False), config.geometry,
                    config.dynamics)
    assert tracker.update(0.0, 0.1, 0.0, effort=0.0) == 'waiting'
    forces = internal_force(config.geometry, config.theta_d, 7.84)
    effort = float(joint_torque(config.geometry, 0.1, forces))
    assert tracker.update(0.01, 0.1, 0.0, effort=effort) == 'converging'


def test_a_command_heard_late_is_timed_from_when_the_rig_took_it(paper_config):
    config = paper_config('paper_sim_stable')
    forces = internal_force(config.geometry, config.theta_d, 7.84)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    for k in range(200):  # limp, then loaded at t = 1 s; the monitor hears it at 1.1 s
        t = k / 100
        if k == 100:
            rig.set_tensions(forces, at_time=t)
        if k == 110:
            tracker.command(analyse(config, with_stable_set=False), config.geometry,
                            config.dynamics)
        theta, omega = rig.advance(t)
        tracker.update(t, theta, omega, rig.torque())
    assert tracker.start_witnessed
    assert tracker.settling_from == 'command'
    for k in range(200, 1000):
        theta, omega = rig.advance(k / 100)
        tracker.update(k / 100, theta, omega, rig.torque())
    assert tracker.state == 'converged'
    reference = ConvergenceTracker(1e-3, 0.5, 1e-3)
    simulate(config, reference, 10.0, rate=100.0, command_at=1.0)
    assert tracker.settling_time == pytest.approx(reference.settling_time, abs=1e-9)


@pytest.mark.parametrize('lost', [0, 1, 2, 40])
def test_samples_lost_at_the_step_hide_when_it_came(paper_config, lost):
    # A receiver stalled while the rig took the command loses the first samples
    # that show it: the step came somewhere in the gap, so the settling time can
    # only count from the first sample seen. One lost sample is within the gap
    # allowed (two periods); two are not.
    config = paper_config('paper_sim_stable')
    forces = internal_force(config.geometry, config.theta_d, 7.84)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    tracker.command(analyse(config, with_stable_set=False), config.geometry, config.dynamics)
    for k in range(200):
        t = k / 100
        if k == 100:
            rig.set_tensions(forces, at_time=t)
        theta, omega = rig.advance(t)
        if not 100 <= k < 100 + lost:
            tracker.update(t, theta, omega, rig.torque())
    assert tracker.start_witnessed == (lost <= 1)
    assert tracker.settling_from == ('command' if lost <= 1
                                     else 'first joint state after lost samples')
