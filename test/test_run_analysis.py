"""The measures, the model comparison and the fit of a recorded run, on arrays."""

from dataclasses import replace
import math

from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.fit import FitParameter
from musculo_ros.core.model import commanded_tensions
from musculo_ros.core.observation import MonitorSettings
from musculo_ros.core.recorded_run import Recording
from musculo_ros.core.run_analysis import analyse_recording
from musculo_ros.core.vocabulary import RestingPlace, RunState, SettlingFrom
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


# --- the whole analysis, against signals with known answers -------------------------------

def test_a_constructed_approach_through_the_whole_analysis(paper_config):
    # An exponential approach (no effort, no setpoints: an encoder, weights by hand) is
    # timed from the release: from the last sample at the held angle before the first
    # one 0.01 rad from it.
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
    # Timed from the departure, the last sample at the held angle: here the first.
    assert analysis.t_start == 0.0
    remaining = config.theta_d - analysis.theta_start
    expected = tau * math.log(step / (0.02 * remaining)) - analysis.t_start
    assert abs(analysis.step_settling_time - expected) <= dt
    assert analysis.overshoot == 0.0
    assert analysis.verdict is RunState.CONVERGED
    assert analysis.ended_at is RestingPlace.THETA_D
    assert abs(analysis.final_error) < 1e-6
    # The monitor's band (1e-3 rad) is narrower than 2 % of this step (22 mrad).
    assert analysis.settling_time > analysis.step_settling_time


# --- the model against itself ------------------------------------------------------------

def test_the_paper_stable_simulation_matches_the_model_and_converges(paper_config):
    config = paper_config('paper_sim_stable')
    times = np.arange(0.0, 12.0, 0.01)
    # Loaded from t = 0 (sim_rig's initial_tensions); the commander's setpoint comes later.
    # The monitor, hearing it at 1.5 s, times the run from the last joint state it had then.
    recording = simulated(config, times, command(config), setpoint_at=1.5)
    analysis = analyse_recording(recording, config)
    assert 1.5 - 0.01 <= analysis.t_start <= 1.5
    assert analysis.model_max < 1e-5
    assert analysis.verdict is RunState.CONVERGED
    assert analysis.ended_at is RestingPlace.THETA_D
    assert analysis.timed_from is SettlingFrom.FIRST_SAMPLE  # loaded from the first sample
    assert analysis.consistent
    assert analysis.stability.theorem.holds
    assert 0.0 < analysis.settling_time < analysis.duration
    assert 0.0 < analysis.step_settling_time < analysis.duration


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
    assert math.isnan(analysis.step_settling_time)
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
    # Exact readings (no encoder counts): resolution 0.
    exact = replace(MonitorSettings.from_parameters(), resolution=0.0)
    analysis = analyse_recording(recording, config, exact)
    assert analysis.timed_from is SettlingFrom.RELEASE
    assert np.allclose(analysis.tensions, command(config))
    assert any('no setpoints' in note for note in analysis.notes)
    # Timed from the departure: the last sample at the held angle, at the release.
    assert analysis.t_start == pytest.approx(0.3, abs=0.002)
    assert analysis.model_max < 1e-6
    assert analysis.verdict is RunState.CONVERGED


@pytest.mark.parametrize('phase', (0.0, 0.25, 0.5, 0.75))
def test_a_release_read_in_encoder_counts_starts_the_model_at_rest_at_the_release(
        paper_config, phase):
    config = paper_config('paper_rig_stable')
    period = 0.005
    times = np.arange(0.0, 3.0, period)
    release_at = 0.3 + phase * period
    recording = simulated(config, times, command(config), release_at=release_at, effort=False)
    settings = MonitorSettings.from_parameters()  # 16384 counts a revolution
    q = settings.resolution
    recording.theta = q * np.floor(recording.theta / q)  # as the encoder reads (counts_of)
    analysis = analyse_recording(recording, config, settings)
    assert analysis.timed_from is SettlingFrom.RELEASE
    # The departure: the last sample within one count of the held reading.
    assert release_at - period < analysis.t_start < release_at + 2 * period
    released = analysis.release
    assert released.resolution == q
    assert released.angle == pytest.approx(recording.theta[0] + q / 2)
    assert analysis.t_start + released.instant == pytest.approx(release_at, abs=1e-3)
    # Against the readings, off by up to a count: within a few counts at the most.
    assert analysis.model_max < 3 * q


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


def test_monitor_settings_come_from_the_parameter_file_or_the_monitors_defaults():
    defaults = MonitorSettings.from_parameters()
    assert (defaults.tolerance, defaults.settle_window) == (1e-3, 0.5)
    assert MonitorSettings.from_parameters({'tolerance': 2e-3}).tolerance == 2e-3
    with pytest.raises(InvalidParameter, match='tolerance'):
        MonitorSettings.from_parameters({'tolerance': 'wide'})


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
