"""The monitor's core: states, settling time and consistency, without ROS."""

import math

from musculo_ros.core.basin_rules import resting_place
from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.convergence import (
    ConvergenceStateMachine, ConvergenceTracker)
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.model import internal_force, joint_torque
from musculo_ros.core.onset import JointSample, Onset
from musculo_ros.core.stability import analyse
from musculo_ros.core.vocabulary import (EquilibriumKind, ExactVerdict, RestingPlace, RunState,
                                         SettlingFrom)
import numpy as np
import pytest


def loaded(tracker, t, theta, omega):
    """Feed a joint state whose effort shows the tensions commanded (none before a command)."""
    analysis = tracker.analysis
    effort = None if analysis is None else float(
        joint_torque(tracker._geometry, theta, analysis.tensions))
    return tracker.update(t, theta, omega, effort)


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
    assert tracker.resting_place() is RestingPlace.JOINT_LIMIT
    assert tracker.consistent
    assert not tracker.prediction.converges


def test_leaving_the_basin_contradicts_the_prediction(paper_config):
    # theta_d = -0.8 of the device's unstable arrangement is stable, its basin
    # bounded above by a maximum of P near -0.43 rad.
    config = paper_config('paper_rig_unstable').with_theta_d(-0.8)
    analysis = analyse(config, with_stable_set=False)
    assert analysis.exact_verdict is ExactVerdict.ASYMPTOTICALLY_STABLE
    barrier = analysis.basin[1]
    assert barrier < config.dynamics.theta_max
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    tracker.command(analysis, config.geometry, config.dynamics)
    loaded(tracker, 0.0, -0.7, 0.0)
    assert tracker.prediction.converges
    loaded(tracker, 0.01, barrier + 0.05, 0.0)  # what no dissipative motion can do
    assert tracker.state == 'diverged'
    assert not tracker.consistent


def test_starting_beyond_a_barrier_predicts_nothing(paper_config):
    config = paper_config('paper_rig_unstable').with_theta_d(-0.8)
    analysis = analyse(config, with_stable_set=False)
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    tracker.command(analysis, config.geometry, config.dynamics)
    loaded(tracker, 0.0, analysis.basin[1] + 0.1, -6.0)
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
    assert loaded(tracker, 0.0, 0.1, 0.0) == 'converging'
    assert tracker.prediction.converges is None


def test_stale_and_recovery_and_clock_restart(paper_config):
    config = paper_config('paper_rig_stable')
    tracker = ConvergenceTracker(1e-3, 0.2, 1e-3)
    analysis = analyse(config, with_stable_set=False)
    tracker.command(analysis, config.geometry, config.dynamics)
    for k in range(100):
        loaded(tracker, k * 0.01, config.theta_d, 0.0)
    assert tracker.state == 'converged'
    tracker.mark_stale()
    assert tracker.state == 'stale'
    # The rig restarts: its clock starts again from zero.
    loaded(tracker, 0.0, config.theta0, 0.0)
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


# --- the split: ConvergenceStateMachine, the tracker's onsets, run numbering -------
# (OnsetDetector's own tests are in test_onset.py.)

def test_a_tracker_on_an_encoder_converges_timed_from_the_release(paper_config):
    config = paper_config('paper_sim_stable')
    analysis = analyse(config, with_stable_set=False)
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    tracker.command(analysis, config.geometry, config.dynamics)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    rig.set_tensions(analysis.tensions)
    rig.hold()
    release_at = 1.0
    for k in range(2000):
        t = k / 100.0
        if abs(t - release_at) < 1e-9:
            rig.release()
        theta, omega = rig.advance(t)
        tracker.update(t, theta, omega)  # an encoder: no effort
        assert tracker.state in ('waiting', 'converging', 'converged')
        if t < release_at:
            assert tracker.state == 'waiting'
    assert tracker.state == 'converged'
    assert tracker.settling_from is SettlingFrom.RELEASE
    # From rest the link needs about 0.18 s to move release_threshold
    # (0.01 rad), but the run is timed from the departure: the last sample
    # at the held angle (exact readings here, resolution 0).
    assert release_at - 0.01 <= tracker.run_started <= release_at
    # So it settles as the same motion does, commanded at the release.
    reference = ConvergenceTracker(1e-3, 0.5, 1e-3)
    simulate(config, reference, 20.0, rate=100.0, command_at=release_at)
    assert reference.run_started == release_at
    assert tracker.settling_time == pytest.approx(reference.settling_time, abs=1e-9)


def test_a_release_is_followed_from_its_departure(paper_config):
    # Held inside a wide band (5e-2 rad) and released towards theta_d: the
    # release shows at the crossing of 0.01 rad, three samples on, but the
    # machine is fed from the departure, in the band from its first sample.
    config = paper_config('paper_sim_stable')
    analysis = analyse(config, with_stable_set=False)
    tracker = ConvergenceTracker(5e-2, 0.5, 1e-3)
    tracker.command(analysis, config.geometry, config.dynamics)
    period, held = 1.0 / 64.0, config.theta_d - 0.02
    for k in range(120):
        theta = min(config.theta_d, held + max(0, k - 40) * 0.004)
        tracker.update(k * period, theta, 0.0 if k <= 40 or theta == config.theta_d else 0.256)
        if k < 43:
            assert tracker.state == 'waiting'
    assert tracker.run_started == 40 * period
    assert tracker.state == 'converged'
    assert tracker.settling_time == 0.0


def machine_for(config, onset, tolerance=1e-3, settle_window=0.5):
    analysis = analyse(config, with_stable_set=False)
    return ConvergenceStateMachine(tolerance, settle_window, 1e-3, analysis, config.geometry,
                                   config.dynamics, onset)


def test_the_state_machine_settles_from_its_onset(paper_config):
    config = paper_config('paper_sim_stable')
    onset = Onset(JointSample(1.0, config.theta0, 0.0), SettlingFrom.COMMAND)
    machine = machine_for(config, onset)
    assert machine.prediction.converges
    assert machine.update(onset.sample) is RunState.CONVERGING
    # In the band from t = 1.25; converged once it stayed there settle_window.
    band = config.theta_d + 0.5e-3
    for t in (1.25, 1.5, 1.625):
        assert machine.update(JointSample(t, band, 0.0)) is RunState.CONVERGING
        assert math.isnan(machine.settling_time)
    assert machine.update(JointSample(1.75, band, 0.0)) is RunState.CONVERGED
    assert machine.settling_time == 0.25
    assert machine.consistent
    assert resting_place(machine.analysis, band, 0.0, machine.tolerance,
                         machine.rest_velocity) is RestingPlace.THETA_D
    # Knocked out of the band: converging again, settling time unknown.
    assert machine.update(JointSample(2.0, config.theta_d + 0.01, 0.0)) is RunState.CONVERGING
    assert math.isnan(machine.settling_time)
    for t in (2.25, 2.5, 3.0):
        machine.update(JointSample(t, config.theta_d, 0.0))
    assert machine.state is RunState.CONVERGED
    assert machine.settling_time == 2.25 - 1.0


def test_the_state_machine_sees_a_rest_at_a_joint_limit(paper_config):
    config = paper_config('paper_sim_unstable')
    analysis = analyse(config, with_stable_set=False)
    limit = [e.theta for e in analysis.equilibria if e.kind is EquilibriumKind.JOINT_LIMIT][-1]
    onset = Onset(JointSample(0.0, config.theta0, 0.0), SettlingFrom.FIRST_SAMPLE)
    machine = machine_for(config, onset)
    assert machine.prediction.converges is False
    machine.update(onset.sample)
    # At rest there from t = 0.25: diverged once it stayed settle_window.
    for t in (0.25, 0.5, 0.625):
        assert machine.update(JointSample(t, limit, 0.0)) is RunState.CONVERGING
    assert machine.update(JointSample(0.75, limit, 0.0)) is RunState.DIVERGED
    assert resting_place(machine.analysis, limit, 0.0, machine.tolerance,
                         machine.rest_velocity) is RestingPlace.JOINT_LIMIT
    assert machine.consistent


def test_the_state_machine_says_when_a_rest_contradicts_the_prediction(paper_config):
    # Held at an unstable theta_d (what no free motion does): converged, inconsistent.
    config = paper_config('paper_sim_unstable')
    onset = Onset(JointSample(0.0, config.theta_d, 0.0), SettlingFrom.COMMAND)
    machine = machine_for(config, onset)
    for t in (0.0, 0.25, 0.5):
        machine.update(JointSample(t, config.theta_d, 0.0))
    assert machine.state is RunState.CONVERGED
    assert not machine.consistent


def test_runs_are_numbered(paper_config):
    config = paper_config('paper_rig_stable')
    analysis = analyse(config, with_stable_set=False)
    tracker = ConvergenceTracker(1e-3, 0.2, 1e-3)
    assert tracker.run == 0
    loaded(tracker, 0.0, config.theta_d, 0.0)
    tracker.mark_stale()
    loaded(tracker, 0.01, config.theta_d, 0.0)  # back, but no command: still no run
    assert tracker.run == 0
    tracker.command(analysis, config.geometry, config.dynamics)
    assert tracker.run == 1
    for k in range(2, 40):
        state = loaded(tracker, k * 0.01, config.theta_d, 0.0)
        assert state in (RunState.CONVERGING, RunState.CONVERGED)
    assert tracker.state is RunState.CONVERGED
    assert tracker.run == 1  # joint states do not start runs
    tracker.rescale(analyse(config, tensions=0.5 * np.array(analysis.tensions),
                            with_stable_set=False))
    assert tracker.run == 1 and tracker.state is RunState.CONVERGED  # a ramp: the same run
    tracker.command(analyse(config, theta_d=0.3, with_stable_set=False), config.geometry,
                    config.dynamics)
    assert tracker.run == 2
    loaded(tracker, 0.5, 0.3, 0.0)
    tracker.mark_stale()
    assert tracker.run == 2 and tracker.state is RunState.STALE
    loaded(tracker, 0.6, 0.3, 0.0)
    assert tracker.run == 3 and tracker.state is RunState.CONVERGING
    loaded(tracker, 0.1, 0.3, 0.0)  # the clock went back: the rig restarted
    assert tracker.run == 4
    loaded(tracker, 0.2, 0.3, 0.0)
    assert tracker.run == 4
    tracker.mark_stale()
    loaded(tracker, 0.0, 0.3, 0.0)  # stale, and back with a restarted clock: one new run
    assert tracker.run == 5
    assert tracker.state is RunState.CONVERGING


def test_states_are_run_state_members(paper_config):
    config = paper_config('paper_sim_stable')
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    states = simulate(config, tracker, 8.0, rate=50.0, command_at=0.5)
    assert all(isinstance(state, RunState) for state in states)
    assert states[0] is RunState.WAITING
    assert states[-1] is RunState.CONVERGED
    assert tracker.state is RunState.CONVERGED
    assert tracker.settling_from is SettlingFrom.COMMAND
    assert tracker.resting_place() is RestingPlace.THETA_D
    assert str(RunState.CONVERGED) == 'converged'


@pytest.mark.parametrize('case,verdict', [('paper_rig_stable', 'converged'),
                                          ('paper_rig_unstable', 'diverged')])
def test_a_ramp_setpoint_the_rig_never_showed_still_starts_the_run(paper_config, case,
                                                                   verdict):
    # The monitor hears a 1 % setpoint, then the full one; the rig took both
    # between two samples and only ever shows the full tensions. Its first
    # sample is the onset, and the run goes on to its verdict.
    config = paper_config(case)
    full = np.array(analyse(config, with_stable_set=False).tensions)
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    tracker.command(analyse(config, tensions=0.01 * full, with_stable_set=False),
                    config.geometry, config.dynamics)
    tracker.rescale(analyse(config, tensions=full, with_stable_set=False))
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    tracker.update(0.0, config.theta0, 0.0, 0.0)  # limp
    rig.set_tensions(full, at_time=0.005)
    for k in range(1, 1001):
        theta, omega = rig.advance(k / 100)
        tracker.update(k / 100, theta, omega, rig.torque())
    assert tracker.run_started == pytest.approx(0.01)
    assert tracker.settling_from == 'command'
    assert tracker.state == verdict and tracker.run == 1
