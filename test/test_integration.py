"""The one interface to the eq:peq integrators: sampled states, restarts, end states of a batch."""

import math

from musculo_ros.bag.reader import read_run
from musculo_ros.bag.synthetic import write_joint_bag
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.integration import end_states, simulate, TensionSchedule
from musculo_ros.core.model import commanded_tensions
from musculo_ros.core.run_analysis import analyse_recording
from musculo_ros.core.stability import analyse
import numpy as np
import pytest


def command(config):
    return commanded_tensions(config.geometry, config.theta_d, config.control.muscle1_tension,
                              config.control.max_tension)


def test_the_resimulation_restarts_at_a_limit_crossing(paper_config, tmp_path):
    # The unstable rig, limp until the command, falls onto theta_min, bounces and comes
    # to rest in the wall: sampled at 1 kHz as sim_rig publishes it, through a bag.
    config = paper_config('paper_rig_unstable')
    tensions, command_at = command(config), 0.2503
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    times = np.arange(0.0, 2.5, 0.001)
    states, efforts = [], []
    for t in times:
        if rig.time < command_at <= t:
            rig.set_tensions(tensions, command_at)
        states.append(rig.advance(t))
        efforts.append(rig.torque())
    states = np.array(states)
    bag = write_joint_bag(tmp_path / 'unstable', times, states[:, 0], states[:, 1],
                          np.array(efforts), setpoints=[(command_at, tensions)],
                          theta_d=[(0.0, config.theta_d)])
    analysis = analyse_recording(read_run(bag), config)
    assert analysis.verdict.value == 'diverged'
    assert analysis.ended_at.value == 'joint_limit'
    # The record's rig met the wall many times (bounces); the model restarted at each of
    # those crossings, at the same instants.
    recorded = [at for at, _, _ in rig.crossings]
    assert len(recorded) > 10
    assert len(analysis.model_crossings) == len(recorded)
    for (at, theta, omega), (recorded_at, _, _) in zip(analysis.model_crossings, rig.crossings):
        assert theta == pytest.approx(config.dynamics.theta_min, abs=1e-12)
        # The same instant, to a thousandth of a sample; in angle, the late bounces
        # (a few mrad/s) shift it by no more than the model's deviation.
        late = analysis.t_start + at - recorded_at
        assert abs(late) < 1e-6 and abs(late * omega) < 1e-9
    # Through every contact, the model stays on the record (started from its state at
    # the first loaded sample, not from the record's own integration).
    assert analysis.model_max < 1e-8
    assert analysis.as_dict()['model']['limit_crossings_s'] == [
        at for at, _, _ in analysis.model_crossings]


def test_simulate_of_a_batch_equals_each_member_alone(paper_config):
    config = paper_config('paper_rig_stable')
    schedule = TensionSchedule(np.array([0.0, 0.5]), np.array([command(config),
                                                               0.9 * command(config)]))
    t = np.linspace(0.0, 1.0, 51)
    inertia = np.array([4e-3, 5e-3])
    batch = simulate(config.geometry, config.dynamics, schedule, t, config.theta0, 0.0,
                     inertia=inertia)
    assert batch.theta.shape == batch.omega.shape == (2, len(t))
    for k, value in enumerate(inertia):
        alone = simulate(config.geometry, config.dynamics, schedule, t, config.theta0, 0.0,
                         inertia=value)
        # Each member is integrated on its own: the same code, the same bits.
        assert np.array_equal(batch.theta[k], alone.theta[0])
        assert np.array_equal(batch.omega[k], alone.omega[0])
        assert batch.steps[k] == alone.steps[0]
    assert np.max(np.abs(batch.theta[0] - batch.theta[1])) > 1e-2


def test_a_tension_change_restarts_the_integration(paper_config):
    # A change between two samples: the integration restarts there, from the state at
    # the change, exactly as a new integration started at that instant.
    config = paper_config('paper_rig_stable')
    before, after, change = command(config), 0.8 * command(config), 0.4037
    schedule = TensionSchedule(np.array([0.0, change]), np.array([before, after]))
    t = np.arange(0.0, 1.5, 0.01)
    whole = simulate(config.geometry, config.dynamics, schedule, t, config.theta0, 0.0)
    first = simulate(config.geometry, config.dynamics, schedule, np.append(t[t < change], change),
                     config.theta0, 0.0)
    later = t[t > change]
    second = simulate(config.geometry, config.dynamics, TensionSchedule.constant(after), later,
                      first.theta[0, -1], first.omega[0, -1], start_time=change)
    assert np.array_equal(whole.theta[0], np.concatenate([first.theta[0, :-1],
                                                          second.theta[0]]))
    # Without the change the motion differs.
    unchanged = simulate(config.geometry, config.dynamics, TensionSchedule.constant(before), t,
                         config.theta0, 0.0)
    assert np.max(np.abs(unchanged.theta[0] - whole.theta[0])) > 1e-2


def test_sample_times_out_of_order_or_before_the_start_are_refused(paper_config):
    config = paper_config('paper_rig_stable')
    schedule = TensionSchedule.constant(command(config))
    for times, start in (([0.0, 0.2, 0.1], None), ([0.0, 0.1], 0.05)):
        with pytest.raises(ValueError, match='must not decrease nor come before the start'):
            simulate(config.geometry, config.dynamics, schedule, times, 0.1, 0.0,
                     start_time=start)


def test_the_schedules_first_tensions_act_before_its_first_time(paper_config):
    # A run that starts before its first setpoint arrived is already under it.
    config = paper_config('paper_rig_stable')
    t = np.linspace(0.0, 1.0, 11)
    late = TensionSchedule(np.array([0.7]), command(config)[None, :])
    always = TensionSchedule.constant(command(config))
    assert math.isinf(always.times[0])
    assert np.array_equal(simulate(config.geometry, config.dynamics, late, t, 0.1, 0.0).theta,
                          simulate(config.geometry, config.dynamics, always, t, 0.1, 0.0).theta)


@pytest.mark.parametrize('case', ['paper_sim_stable', 'paper_rig_unstable'])
def test_end_states_agree_with_simulate_within_the_batch_accuracy(paper_config, case):
    # The two engines behind the one interface: the batch's end states against the
    # restarted DOP853 of simulate, from states that move freely and into a wall.
    config = paper_config(case)
    tensions = analyse(config, with_stable_set=False).tensions
    dynamics = config.dynamics
    theta0 = np.array([config.theta0, dynamics.theta_min + 0.05, 0.5 * dynamics.theta_max])
    omega0 = np.array([0.0, -3.0, 1.0])
    ends = end_states(config.geometry, dynamics, tensions, theta0, omega0, 5.0, rtol=1e-9,
                      atol=1e-11)
    reference = simulate(config.geometry, dynamics, TensionSchedule.constant(tensions),
                         [0.0, 5.0], theta0, omega0)
    # Measured: 2e-13 rad and 4e-11 rad/s at most (x86-64, NumPy engine).
    assert np.max(np.abs(ends.theta - reference.theta[:, -1])) < 1e-8
    assert np.max(np.abs(ends.omega - reference.omega[:, -1])) < 1e-6
