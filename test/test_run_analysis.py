"""The measures, the model comparison and the fit of a recorded run, on arrays."""

import math

from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.convergence import RestingPlace, RunState, SettlingFrom
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import commanded_tensions
from musculo_ros.core.run_analysis import (analyse_recording, fit_rig, FitParameter,
                                           MonitorSettings, overshoot, parse_fit_names,
                                           Recording, settling_time, simulate, TensionSchedule,
                                           usable_samples)
import numpy as np
import pytest


def command(config):
    return commanded_tensions(config.geometry, config.theta_d, config.control.muscle1_tension,
                              config.control.max_tension)


def simulated(config, times, tensions, command_at=None, release_at=None, effort=True,
              inertia=None, viscosity=None, setpoint_at=None):
    """
    Sample eq:peq at ``times`` as sim_rig would publish it; return the Recording.

    Tensions from t = 0 (``command_at`` None) or from ``command_at`` (limp
    before); with ``release_at`` the link is held until then. The bag
    receives the setpoint at ``command_at``, or at ``setpoint_at``.
    """
    dynamics = config.dynamics
    if inertia is not None or viscosity is not None:
        dynamics = config_from_parameters({
            **config.as_parameters(), 'dynamics.inertia': inertia or dynamics.inertia,
            'dynamics.viscosity': viscosity or dynamics.viscosity}).dynamics
    rig = PenalisedRig(config.geometry, dynamics, config.theta0, config.omega0)
    if command_at is None:
        rig.set_tensions(tensions)
    if release_at is not None:
        rig.hold()
    states, efforts = [], []
    for t in times:
        if command_at is not None and rig.time < command_at <= t:
            rig.set_tensions(tensions, command_at)
        if release_at is not None and rig.held and release_at <= t:
            rig.release(release_at)
        states.append(rig.advance(t))
        efforts.append(rig.torque() if effort else math.nan)
    states = np.array(states)
    setpoint_at = [setpoint_at or command_at] if (setpoint_at or command_at) else []
    return Recording(
        t=np.asarray(times, dtype=float), theta=states[:, 0], omega=states[:, 1],
        effort=np.array(efforts), received=np.asarray(times, dtype=float),
        setpoint_received=np.array(setpoint_at, dtype=float),
        setpoints=np.array([tensions] * len(setpoint_at), dtype=float).reshape(-1, 2),
        theta_d_received=np.array([0.0]), theta_d_values=np.array([config.theta_d]))


# --- the measures, against signals with known answers ---------------------------------------

def test_settling_time_of_an_exponential_approach_is_tau_ln_50():
    tau, dt = 0.3, 1e-3
    t = np.arange(0.0, 3.0, dt)
    theta = 0.2 - 0.5 * np.exp(-t / tau)
    found = settling_time(t, theta, 0.2, 0.02 * 0.5)
    assert abs(found - tau * math.log(50.0)) <= dt


def test_settling_time_is_nan_when_the_record_ends_outside_the_band():
    t = np.linspace(0.0, 1.0, 101)
    assert math.isnan(settling_time(t, 0.2 - np.exp(-t), 0.2, 0.01))
    assert settling_time(t, np.full(101, 0.2), 0.2, 0.01) == 0.0


def test_overshoot_of_an_underdamped_response_is_its_first_peak():
    sigma, omega, amplitude = 1.5, 12.0, 0.4
    t = np.linspace(0.0, 3.0, 300001)
    theta = 0.1 - amplitude * np.exp(-sigma * t) * np.cos(omega * t)
    peak_time = (math.pi - math.atan(sigma / omega)) / omega
    expected = amplitude * math.exp(-sigma * peak_time) * omega / math.hypot(sigma, omega)
    assert overshoot(theta, 0.1, theta[0]) == pytest.approx(expected, rel=1e-6)
    # From above theta_d the overshoot is below it.
    mirrored = overshoot(0.2 - theta, 0.1, 0.1 + amplitude)
    assert mirrored == pytest.approx(expected, rel=1e-6)


def test_a_constructed_approach_through_the_whole_analysis(paper_config):
    # An exponential approach (no effort, no setpoints: an encoder, weights by hand) is
    # timed from the release, the first sample 0.01 rad from the held angle.
    config = paper_config('paper_rig_stable')
    tau, dt, step = 0.25, 1e-3, config.theta_d - config.theta0
    t = np.arange(0.0, 4.0, dt)
    theta = config.theta_d - step * np.exp(-t / tau)
    omega = step / tau * np.exp(-t / tau)
    recording = Recording(t, theta, omega, np.full(len(t), np.nan), t, np.zeros(0),
                          np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    analysis = analyse_recording(recording, config)
    assert analysis.timed_from is SettlingFrom.RELEASE
    assert analysis.theta_d_source == 'params'
    release = -tau * math.log(1.0 - 0.01 / step)
    assert abs(analysis.t_start - release) <= dt
    remaining = config.theta_d - analysis.theta_start
    expected = tau * math.log(step / (0.02 * remaining)) - analysis.t_start
    assert abs(analysis.settling_time - expected) <= dt
    assert analysis.overshoot == 0.0
    assert analysis.verdict is RunState.CONVERGED
    assert analysis.ended_at is RestingPlace.THETA_D
    assert abs(analysis.final_error) < 1e-6
    # The monitor's band (1e-3 rad) is narrower than 2 % of this step (22 mrad).
    assert analysis.monitor_settling_time > analysis.settling_time


# --- the model against itself ------------------------------------------------------------

def test_the_paper_stable_simulation_matches_the_model_and_converges(paper_config):
    config = paper_config('paper_sim_stable')
    times = np.arange(0.0, 12.0, 0.01)
    # Loaded from t = 0 (sim_rig's initial_tensions); the commander's setpoint comes later.
    recording = simulated(config, times, command(config), setpoint_at=1.5)
    analysis = analyse_recording(recording, config)
    assert analysis.t_start == 0.0
    assert analysis.model_max < 1e-5
    assert analysis.verdict is RunState.CONVERGED
    assert analysis.ended_at is RestingPlace.THETA_D
    assert analysis.timed_from is SettlingFrom.FIRST_SAMPLE  # loaded from the first sample
    assert analysis.consistent
    assert analysis.stability.theorem.holds
    assert 0.0 < analysis.settling_time < analysis.duration


def test_a_step_command_is_timed_from_the_command(paper_config):
    config = paper_config('paper_rig_stable')
    times = np.arange(0.0, 4.0, 0.002)
    recording = simulated(config, times, command(config), command_at=0.5011)
    analysis = analyse_recording(recording, config)
    assert analysis.timed_from is SettlingFrom.COMMAND
    assert 0.5011 <= analysis.t_start < 0.5011 + 0.002
    assert analysis.theta_start == pytest.approx(config.theta0, abs=1e-4)
    # Started from the recorded state at the first loaded sample: the model is exact.
    assert analysis.model_max < 1e-6
    assert analysis.verdict is RunState.CONVERGED


def test_a_run_that_ends_at_a_joint_limit(paper_config):
    # At rest on the wall by 1.5 s; a softer wall than the file's (a stiff contact makes
    # every second of the integration costly) changes nothing else.
    case = paper_config('paper_rig_unstable')
    config = config_from_parameters({**case.as_parameters(), 'dynamics.penalty_epsilon': 1e-2})
    times = np.arange(0.0, 2.2, 0.005)
    analysis = analyse_recording(simulated(config, times, command(config)), config)
    assert analysis.verdict is RunState.DIVERGED
    assert analysis.ended_at is RestingPlace.JOINT_LIMIT
    assert analysis.at_rest
    assert analysis.theta[-1] == pytest.approx(config.dynamics.theta_min, abs=1e-3)
    assert analysis.theta[-1] == pytest.approx(analysis.equilibria[0].theta, abs=1e-6)
    assert math.isnan(analysis.settling_time)
    assert analysis.stability.exact_verdict == 'unstable'
    assert analysis.model_max < 1e-4  # through the contact with the penalty wall


def test_no_effort_and_no_setpoints_take_the_commanders_tensions_and_the_release(
        paper_config):
    config = paper_config('paper_rig_stable')
    times = np.arange(0.0, 4.0, 0.002)
    recording = simulated(config, times, command(config), release_at=0.3, effort=False)
    recording.setpoint_received = np.zeros(0)
    recording.setpoints = np.zeros((0, 2))
    recording.theta_d_received = recording.theta_d_values = np.zeros(0)
    analysis = analyse_recording(recording, config)
    assert analysis.timed_from is SettlingFrom.RELEASE
    assert np.allclose(analysis.tensions, command(config))
    assert any('no setpoints' in note for note in analysis.notes)
    assert 0.3 < analysis.t_start < 0.6
    assert analysis.model_max < 1e-6
    assert analysis.verdict is RunState.CONVERGED


def test_a_ramp_of_setpoints_is_one_command_and_the_model_follows_it(paper_config):
    config = paper_config('paper_rig_stable')
    final = command(config)
    dt = 0.002
    times = np.arange(0.0, 3.0, dt)
    changes = [(0.2013 + 0.02 * k, final * (k + 1) / 10.0) for k in range(10)]
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    states, efforts = [], []
    pending = list(changes)
    for t in times:
        while pending and pending[0][0] <= t:
            at, tensions = pending.pop(0)
            rig.set_tensions(tensions, at)
        states.append(rig.advance(t))
        efforts.append(rig.torque())
    states = np.array(states)
    recording = Recording(times, states[:, 0], states[:, 1], np.array(efforts), times,
                          np.array([at for at, _ in changes]),
                          np.array([f for _, f in changes]), np.array([0.0]),
                          np.array([config.theta_d]))
    analysis = analyse_recording(recording, config)
    assert len(analysis.schedule.times) == 10
    assert analysis.timed_from is SettlingFrom.COMMAND
    assert analysis.t_start == pytest.approx(0.2013, abs=dt)
    # Each change placed to within a few per cent of a sample of when it acted.
    assert np.all(np.abs(analysis.schedule.times[1:] - [at for at, _ in changes[1:]])
                  < 0.05 * dt)
    assert analysis.model_max < 1e-4
    assert analysis.verdict is RunState.CONVERGED


def test_simulate_integrates_a_batch_of_parameter_sets_as_each_alone(paper_config):
    config = paper_config('paper_rig_stable')
    schedule = TensionSchedule(np.array([0.0, 0.5]), np.array([command(config),
                                                               0.9 * command(config)]))
    t = np.linspace(0.0, 1.0, 51)
    inertia = np.array([4e-3, 5e-3])
    batch = simulate(config.geometry, config.dynamics, schedule, t, config.theta0, 0.0,
                     inertia=inertia)
    for k, value in enumerate(inertia):
        alone = simulate(config.geometry, config.dynamics, schedule, t, config.theta0, 0.0,
                         inertia=value)
        assert alone.shape == t.shape
        assert np.max(np.abs(batch[k] - alone)) < 1e-8
    assert np.max(np.abs(batch[0] - batch[1])) > 1e-2


# --- the fit -----------------------------------------------------------------------------

@pytest.mark.parametrize('names,offset', [
    ((FitParameter.INERTIA, FitParameter.VISCOSITY), 0.0),
    ((FitParameter.INERTIA, FitParameter.VISCOSITY, FitParameter.ZERO_OFFSET), -0.02),
])
def test_the_fit_recovers_inertia_and_viscosity_within_its_errors(paper_config, names, offset):
    config = paper_config('paper_rig_stable')
    true_inertia, true_viscosity, noise = 5.5e-3, 0.125, 2e-4
    times = np.arange(0.0, 2.5, 0.005)
    # An encoder's record: no effort, timed from the release.
    recording = simulated(config, times, command(config), effort=False, inertia=true_inertia,
                          viscosity=true_viscosity)
    rng = np.random.default_rng(20261213)
    # An encoder zeroed off by -offset reads every angle that much low.
    recording.theta = recording.theta - offset + rng.normal(0.0, noise, len(times))
    analysis = analyse_recording(recording, config, fit=names)
    fit = analysis.fit
    assert fit.converged
    truth = {FitParameter.INERTIA: true_inertia, FitParameter.VISCOSITY: true_viscosity,
             FitParameter.ZERO_OFFSET: offset}
    for name in names:
        error = fit.errors[name]
        assert abs(fit.values[name] - truth[name]) < 3.0 * error, name
        # Sane errors: not zero, and far below the value.
        assert 0.0 < error < 0.05 * abs(truth[name]), name
    assert fit.rms_after < fit.rms_before
    assert fit.rms_after == pytest.approx(noise, rel=0.15)
    assert fit.residual_std == pytest.approx(noise, rel=0.15)


def _at_rest(config, noise, samples=200):
    """Return a record of the link at rest at theta_d under the command, noise in rad."""
    t = np.arange(samples) * 0.01
    theta = config.theta_d + np.random.default_rng(15).normal(0.0, noise, samples)
    schedule = TensionSchedule(np.array([-math.inf]), command(config)[None, :])
    return schedule, t, theta


def test_a_fit_on_fewer_than_ten_samples_an_unknown_is_refused(paper_config):
    config = paper_config('paper_rig_stable')
    names = (FitParameter.INERTIA, FitParameter.VISCOSITY, FitParameter.ZERO_OFFSET)
    schedule, t, theta = _at_rest(config, 1e-4, samples=49)  # 5 unknowns with the start state
    with pytest.raises(InvalidParameter, match=r'^--fit: .* are 5 unknowns: the fit needs 50 '
                                               'joint states .*, the run has 49$'):
        fit_rig(config.geometry, config.dynamics, schedule, t, theta, 0.0, names)


def test_a_fit_whose_jacobian_is_rank_deficient_is_refused(paper_config):
    # A link that never moves shows no inertia and no viscosity.
    config = paper_config('paper_rig_stable')
    schedule, t, theta = _at_rest(config, 0.0)
    with pytest.raises(InvalidParameter, match='^--fit: the record does not determine inertia '
                                               'and viscosity: the Jacobian of the fit is '
                                               'rank-deficient'):
        fit_rig(config.geometry, config.dynamics, schedule, t, theta, 0.0,
                (FitParameter.INERTIA, FitParameter.VISCOSITY))


def test_a_standard_error_above_its_value_is_warned_and_progress_is_told(paper_config):
    # Noise on a link at rest: the Jacobian has full rank, but the record barely
    # determines the parameters.
    config = paper_config('paper_rig_stable')
    schedule, t, theta = _at_rest(config, 1e-4)
    told = []
    fit = fit_rig(config.geometry, config.dynamics, schedule, t, theta, 0.0,
                  (FitParameter.INERTIA, FitParameter.VISCOSITY, FitParameter.ZERO_OFFSET),
                  progress=lambda integrations, rms: told.append((integrations, rms)))
    for name in (FitParameter.INERTIA, FitParameter.VISCOSITY):
        assert fit.errors[name] > fit.values[name]
        assert any(w.startswith(f'fit: the standard error of {name} (') for w in fit.warnings)
    assert len(fit.warnings) == 2  # not for the zero offset, which may well be zero
    counts = [count for count, _ in told]
    assert counts == list(range(1, len(counts) + 1)) and counts[-1] == fit.evaluations
    assert all(rms > 0.0 for _, rms in told)


def test_unusable_samples_are_dropped_with_a_note_of_count_and_stamps(paper_config):
    config = paper_config('paper_rig_stable')
    t = np.arange(1000) * 0.004
    theta, omega = np.full(1000, 0.1), np.zeros(1000)
    theta[::3] = np.nan
    theta[900:950] = 1e300  # finite, but no rig's (17 NaN among them)
    omega[961] = -2e3
    recording = Recording(t, theta, omega, np.full(1000, np.nan), t, np.zeros(0),
                          np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    usable, notes = usable_samples(recording, config.dynamics)
    assert notes == [
        'dropped 317 of 1000 joint states with a non-finite angle or velocity, stamped '
        '0.000 s to 3.996 s after the first',
        'dropped 51 of 1000 joint states with an angle outside [-7.33, 7.854] rad (a turn beyond '
        'the joint limits) or a speed above 1000 rad/s, stamped 3.600 s to 3.844 s after the '
        'first']
    assert len(usable.t) == 1000 - 317 - 51
    assert np.all(usable.theta == 0.1) and np.all(usable.omega == 0.0)
    assert len(usable.received) == len(usable.effort) == len(usable.t)
    recording.theta[:] = np.inf
    with pytest.raises(InvalidParameter, match="no usable joint state of 'joint1': dropped 1000"):
        usable_samples(recording, config.dynamics)


def test_fit_names_are_checked():
    assert parse_fit_names('inertia, viscosity') == (FitParameter.INERTIA,
                                                     FitParameter.VISCOSITY)
    for text, word in (('inertia,mass', "'mass'"), ('', 'none'), ('inertia,inertia', 'twice')):
        with pytest.raises(InvalidParameter, match=word) as raised:
            parse_fit_names(text)
        assert raised.value.parameter == '--fit'


def test_monitor_settings_come_from_the_parameter_file_or_the_monitors_defaults():
    defaults = MonitorSettings.from_parameters()
    assert (defaults.tolerance, defaults.settle_window) == (1e-3, 0.5)
    assert MonitorSettings.from_parameters({'tolerance': 2e-3}).tolerance == 2e-3
    with pytest.raises(InvalidParameter, match='tolerance'):
        MonitorSettings.from_parameters({'tolerance': 'wide'})


def test_setpoints_go_on_the_joint_clock_through_receive_times(paper_config):
    config = paper_config('paper_rig_stable')
    times = np.arange(0.0, 2.0, 0.01)
    recording = simulated(config, times, command(config), effort=False)
    recording.received = times + 1000.0  # the recorder's clock, far from the stamps'
    placed = recording.on_joint_clock(np.array([1000.5, 1000.505, 1003.0]))
    assert placed[0] == pytest.approx(0.5)
    assert placed[1] == pytest.approx(0.51)
    assert placed[2] == pytest.approx(times[-1] + 1003.0 - (times[-1] + 1000.0))


def test_a_target_outside_the_joint_range_is_refused(paper_config):
    config = paper_config('paper_rig_stable')
    times = np.arange(0.0, 1.0, 0.01)
    recording = simulated(config, times, command(config))
    recording.theta_d_values = np.array([3.0])
    with pytest.raises(InvalidParameter, match='theta_d'):
        analyse_recording(recording, config)


def test_a_rig_left_limp_has_no_command_to_analyse(paper_config):
    config = paper_config('paper_rig_stable')
    recording = simulated(config, np.arange(0.0, 1.0, 0.01), command(config), command_at=0.5)
    recording.setpoint_received = np.array([0.5, 0.8])
    recording.setpoints = np.array([command(config), [0.0, 0.0]])
    with pytest.raises(InvalidParameter, match='ended limp'):
        analyse_recording(recording, config)


def test_a_parameter_file_that_is_not_the_rigs_is_said(paper_config):
    # A bag of the simulation case analysed with the experiment's file: its efforts never
    # show the tensions as that geometry would, and the tensions do not balance there.
    simulation, rig = paper_config('paper_sim_stable'), paper_config('paper_rig_stable')
    recording = simulated(simulation, np.arange(0.0, 1.0, 0.01), command(simulation),
                          command_at=0.3)
    analysis = analyse_recording(recording, rig)
    notes = ' '.join(analysis.notes)
    assert 'do not balance at theta_d' in notes
    assert 'start of the run is not seen' in notes
    assert analysis.timed_from is SettlingFrom.FIRST_SAMPLE
    assert analysis.t_start == pytest.approx(0.3)
