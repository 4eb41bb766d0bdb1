"""The rig fitted to recorded runs: one trial, several trials at once, and what is refused."""

import dataclasses

from musculo_ros.bag.synthetic import write_joint_bag
from musculo_ros.can.sim_encoder import counts_of
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.encoder import EncoderScaling, VelocityEstimator
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.fit import (check_one_arrangement, fit_rig, FitParameter, parse_fit_names,
                                  Trial, trial_of, usable_samples)
from musculo_ros.core.integration import TensionSchedule
from musculo_ros.core.model import commanded_tensions
from musculo_ros.core.recorded_run import Recording
from musculo_ros.tools import analyze_bag
import numpy as np
import pytest

# The rig the released trials come from: the stable experiment with a heavier link and
# less damping than its parameter file says.
INERTIA_FACTOR, VISCOSITY_FACTOR = 1.2, 0.8
# Held here (rad), released: a long fall, a medium one, and a small step of 0.06 rad to
# theta_d, which alone shows the viscosity but hardly the inertia.
HELD_ANGLES = (-0.87, -0.4, 0.20)
BOTH = (FitParameter.INERTIA, FitParameter.VISCOSITY)


def command(config):
    return commanded_tensions(config.geometry, config.theta_d, config.control.muscle1_tension,
                              config.control.max_tension)


def true_dynamics(config):
    return dataclasses.replace(config.dynamics,
                               inertia=INERTIA_FACTOR * config.dynamics.inertia,
                               viscosity=VISCOSITY_FACTOR * config.dynamics.viscosity)


def write_released_bag(path, config, held, release_at=0.2, duration=3.0, period=0.005,
                       tensions=None, theta_d=None):
    """
    Write the bag an encoder's record gives of the link held at ``held`` and released.

    The rig of :func:`true_dynamics` under v(theta_d) (or ``tensions``, then
    also a setpoint of them in the bag), read at 1/``period`` Hz by an
    encoder of 16384 counts (quantised down, as sim_rig's CAN encoder
    does) with the driver's velocity estimate; no effort. ``theta_d`` puts
    a target in the bag.
    """
    rig = PenalisedRig(config.geometry, true_dynamics(config), held, 0.0)
    rig.set_tensions(command(config) if tensions is None else tensions)
    rig.hold()
    scaling, velocity = EncoderScaling(16384), VelocityEstimator(50.0)
    times = np.arange(0.0, duration, period)
    theta, omega = [], []
    for t in times:
        if rig.held and t >= release_at:
            rig.release(release_at)
        angle = scaling.angle(counts_of(rig.advance(t)[0], scaling, signed=True))
        theta.append(angle)
        omega.append(velocity(t, angle))
    return write_joint_bag(path, times, np.array(theta), np.array(omega), None,
                           setpoints=[] if tensions is None else [(0.1, tensions)],
                           theta_d=[] if theta_d is None else [(0.0, theta_d)])


@pytest.fixture(scope='module')
def released_bags(tmp_path_factory, config_dir):
    """Three releases of one rig from different angles, and its parameter file."""
    from musculo_ros.core.config import config_from_file
    params = config_dir / 'paper_rig_stable.yaml'
    config = config_from_file(str(params))
    directory = tmp_path_factory.mktemp('released')
    bags = [write_released_bag(directory / f'held_{k}', config, held, release_at=0.2 + 0.0013 * k)
            for k, held in enumerate(HELD_ANGLES)]
    return bags, params, config


def test_a_joint_fit_recovers_the_rig_better_than_the_worst_single_fit(released_bags):
    bags, params, config = released_bags
    truth = true_dynamics(config)
    true = {FitParameter.INERTIA: truth.inertia, FitParameter.VISCOSITY: truth.viscosity}

    def errors(fit):
        return {p: abs(fit.values[p] / true[p] - 1.0) for p in BOTH}
    single = [errors(analyze_bag.analyse_bag(bag, params_file=params, fit=BOTH).fit)
              for bag in bags]
    analyses, joint = analyze_bag.analyse_bags(bags, params_file=params, fit=BOTH)
    assert joint.converged and len(joint.trials) == 3
    assert all(a.fit is None for a in analyses)  # one fit, of all of them
    for name, error in errors(joint).items():
        worst = max(e[name] for e in single)
        assert error < worst, name
        assert error < 0.02, name
    # Each trial keeps its own start: timed from the departure, at its held angle.
    for held, trial in zip(HELD_ANGLES, joint.trials):
        assert abs(trial.start_theta - held) < 1e-3
        assert trial.rms_after < trial.rms_before
        assert trial.rms_after < 3.8e-4  # within a count of the encoder
    document = joint.as_dict()
    assert [t['trial'] for t in document['trials']] == [str(b) for b in bags]
    assert 'start_theta_rad' not in document  # a start per trial, not one


def test_a_joint_fit_counts_every_trials_start_among_its_unknowns(released_bags):
    bags, params, config = released_bags
    analyses, _ = analyze_bag.analyse_bags(bags[:2], params_file=params)
    trials = [dataclasses.replace(trial_of(a), t=trial_of(a).t[:24], theta=trial_of(a).theta[:24])
              for a in analyses]
    # Two parameters and two start states of two trials: 6 unknowns, 48 samples.
    with pytest.raises(InvalidParameter, match=r'^--fit: inertia, viscosity and the start states '
                                               r'\(theta, omega\) of 2 trials are 6 unknowns: '
                                               r"the fit needs 60 joint states from the runs' "
                                               'starts, the runs have 48$'):
        fit_rig(config.geometry, config.dynamics, trials, BOTH)


def test_runs_of_another_arrangement_are_refused_naming_what_differs(released_bags):
    bags, params, _ = released_bags
    analyses, _ = analyze_bag.analyse_bags(bags[:2], params_file=params)
    check_one_arrangement(analyses)  # one arrangement: no refusal
    first, second = analyses
    scaled = dataclasses.replace(second, tensions=tuple(1.1 * x for x in second.tensions))
    with pytest.raises(InvalidParameter, match=r'^.*held_1: tensions \(8\.624, .*\) N differ '
                                               r"from .*held_0's \(7\.84, .*\) N: several runs "
                                               'must be trials of one arrangement$'):
        check_one_arrangement([first, scaled])
    moved = dataclasses.replace(second, theta_d=0.3)
    with pytest.raises(InvalidParameter, match=r"theta_d 0\.3 rad differs from .*held_0's "
                                               r'0\.261799 rad'):
        check_one_arrangement([first, moved])


def _at_rest(config, noise, samples=200):
    """Return the trial of the link at rest at theta_d under the command, noise in rad."""
    t = np.arange(samples) * 0.01
    theta = config.theta_d + np.random.default_rng(15).normal(0.0, noise, samples)
    return Trial(TensionSchedule.constant(command(config)), t, theta, float(theta[0]), 0.0)


def test_a_fit_on_fewer_than_ten_samples_an_unknown_is_refused(paper_config):
    config = paper_config('paper_rig_stable')
    names = (FitParameter.INERTIA, FitParameter.VISCOSITY, FitParameter.ZERO_OFFSET)
    trial = _at_rest(config, 1e-4, samples=49)  # 5 unknowns with the start state
    with pytest.raises(InvalidParameter, match=r'^--fit: .* are 5 unknowns: the fit needs 50 '
                                               'joint states .*, the run has 49$'):
        fit_rig(config.geometry, config.dynamics, [trial], names)


def test_a_fit_whose_jacobian_is_rank_deficient_is_refused(paper_config):
    # A link that never moves shows no inertia and no viscosity.
    config = paper_config('paper_rig_stable')
    with pytest.raises(InvalidParameter, match='^--fit: the record does not determine inertia '
                                               'and viscosity: the Jacobian of the fit is '
                                               'rank-deficient'):
        fit_rig(config.geometry, config.dynamics, [_at_rest(config, 0.0)], BOTH)


def test_a_standard_error_above_its_value_is_warned_and_progress_is_told(paper_config):
    # Noise on a link at rest: the Jacobian has full rank, but the record barely
    # determines the parameters.
    config = paper_config('paper_rig_stable')
    told = []
    fit = fit_rig(config.geometry, config.dynamics, [_at_rest(config, 1e-4)],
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
