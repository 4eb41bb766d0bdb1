"""``analyze_bag``: the command line, its outputs, the written parameter file, bad input."""

import dataclasses
import json
import re
import subprocess

from conftest import executable
from musculo_ros.bag.synthetic import write_joint_bag
from musculo_ros.core.config import config_from_file, load_parameter_file
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.model import commanded_tensions, joint_torque
from musculo_ros.core.vocabulary import RestingPlace
from musculo_ros.core.wire import Status, STATUS_NAME
from musculo_ros.tools import analyze_bag
import numpy as np
import pytest
from test_fit import HELD_ANGLES, write_released_bag

TRUE_INERTIA, TRUE_VISCOSITY = 5.0e-3, 0.12


@pytest.fixture(scope='module')
def rig_run(config_dir):
    """Simulate a sim_rig-like run of the stable rig case, another inertia and damping."""
    config = config_from_file(str(config_dir / 'paper_rig_stable.yaml'))
    tensions = commanded_tensions(config.geometry, config.theta_d,
                                  config.control.muscle1_tension, config.control.max_tension)
    dynamics = config.dynamics.__class__(**{**config.dynamics.__dict__,
                                            'inertia': TRUE_INERTIA,
                                            'viscosity': TRUE_VISCOSITY})
    rig = PenalisedRig(config.geometry, dynamics, config.theta0, 0.0)
    times = np.arange(0.0, 3.6, 0.005)
    states = []
    for t in times:
        if rig.time < 0.2 <= t:
            rig.set_tensions(tensions, 0.2)
        states.append(rig.advance(t))
    states = np.array(states)
    theta = states[:, 0] + np.random.default_rng(7).normal(0.0, 1e-4, len(times))
    # A rig that publishes noisy angles, and the torque at the angles it publishes.
    loaded = times >= 0.2
    efforts = np.where(loaded, joint_torque(config.geometry, theta, tensions), 0.0)
    return {'t': times, 'theta': theta, 'omega': states[:, 1], 'effort': efforts,
            'setpoints': [(0.2 + 0.02 * k, tensions) for k in range(170)],
            'theta_d': [(0.0, config.theta_d)]}


def write_run(path, run, samples=slice(None), statuses=(), **changes):
    """Write ``run`` (the arrays of :func:`rig_run`, some replaced) as a bag at ``path``."""
    arrays = {name: np.array(run[name][samples]) for name in ('t', 'theta', 'omega', 'effort')}
    arrays.update(changes)
    return write_joint_bag(path, arrays['t'], arrays['theta'], arrays['omega'],
                           arrays['effort'], setpoints=run['setpoints'], theta_d=run['theta_d'],
                           storage='sqlite3', statuses=statuses)


@pytest.fixture(scope='module')
def rig_bag(tmp_path_factory, rig_run):
    """Write the bag of :func:`rig_run`."""
    return write_run(tmp_path_factory.mktemp('bags') / 'rig', rig_run)


def run(argv, capsys):
    code = analyze_bag.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_the_text_summary(rig_bag, config_dir, capsys):
    code, out, err = run([rig_bag, '--params-file', config_dir / 'paper_rig_stable.yaml'],
                         capsys)
    assert code == 0, err
    assert 'timed from the command' in out
    assert 'verdict      converged' in out
    assert 'deviation RMS' in out
    assert 'by the monitor (|theta - theta_d| < 0.001 rad for 0.5 s' in out
    assert 'live         no status of the stability monitor in the bag' in out
    assert err == ''


def test_a_live_verdict_that_differs_from_the_replay_is_said(rig_run, config_dir, tmp_path,
                                                             capsys):
    # The live monitor of this bag said diverged: the replay of the same messages converges.
    values = {'session': 'live', 'run': 'live/1', 'state': 'diverged', 'settling_time': 'nan',
              'settling_from': 'command', 'consistent': 'false', 'resting_place': 'elsewhere'}
    bag = write_run(tmp_path / 'bag', rig_run,
                    statuses=[Status(3.0, STATUS_NAME, 2, 'diverged', values)])
    params = config_dir / 'paper_rig_stable.yaml'
    code, out, err = run([bag, '--params-file', params], capsys)
    assert code == 0, err
    (line,) = [line for line in out.splitlines() if line.startswith('  live ')]
    assert line.startswith('  live         diverged (run live/1); the replay DIFFERS: states ')
    assert 'state converged against diverged' in line
    analysis = analyze_bag.analyse_bag(str(bag), params_file=str(params))
    assert analysis.live.state.value == 'diverged' and analysis.verdict.value == 'converged'
    document = analysis.as_dict()
    assert document['live']['state'] == 'diverged'
    assert 'consistent true against false' in document['live_differences']
    row = analyze_bag.format_table([analysis], ['bag']).splitlines()[2].split()
    assert row[7:9] == ['converged', 'diverged']


def test_json_and_out_directory_hold_the_same_summary(rig_bag, config_dir, tmp_path, capsys):
    out_dir = tmp_path / 'new' / 'dir'
    code, out, err = run([rig_bag, '--params-file', config_dir / 'paper_rig_stable.yaml',
                          '--json', '--out', out_dir], capsys)
    assert code == 0, err
    document = json.loads(out)
    written = json.loads((out_dir / analyze_bag.SUMMARY_FILE).read_text())
    document.pop('written_params')
    assert document.pop('written') == [str(out_dir / name) for name in (
        analyze_bag.SUMMARY_FILE, *analyze_bag.FIGURE_FILES)]
    assert written == document
    for name in analyze_bag.FIGURE_FILES:
        assert (out_dir / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert document['verdict'] == 'converged'
    assert document['timed_from'] == 'command'
    assert 0.2 <= document['run_start_stamp_s'] <= 0.205
    assert document['storage'] == 'sqlite3'
    assert 0.0 < document['settling_time_s'] < document['duration_s']
    assert document['theta_d_source'] == '/theta_d'
    # The wrong inertia and damping show: more than the noise apart.
    assert document['model']['rms_deviation_rad'] > 1e-3


def test_fit_and_write_params(rig_bag, config_dir, tmp_path, capsys):
    out_file = tmp_path / 'fitted.yaml'
    code, out, err = run([rig_bag, '--params-file', config_dir / 'paper_rig_stable.yaml',
                          '--fit', 'inertia,viscosity,zero_offset', '--write-params', out_file,
                          '--json'], capsys)
    assert code == 0, err
    fit = json.loads(out)['fit']
    for name, truth in (('inertia', TRUE_INERTIA), ('viscosity', TRUE_VISCOSITY),
                        ('zero_offset', 0.0)):
        value = fit['parameters'][name]
        assert abs(value['value'] - truth) < 3.0 * value['standard_error'], name
    assert fit['rms_deviation_after_rad'] < 2e-4 < fit['rms_deviation_before_rad']
    fitted = config_from_file(str(out_file))
    assert fitted.dynamics.inertia == fit['parameters']['inertia']['value']
    assert fitted.dynamics.viscosity == fit['parameters']['viscosity']['value']
    original = config_from_file(str(config_dir / 'paper_rig_stable.yaml'))
    assert fitted.geometry == original.geometry
    assert fitted.theta_d == original.theta_d
    # No encoder.zero_offset in the input file: the offset is left to the user, in a comment.
    assert 'encoder.zero_offset' not in load_parameter_file(str(out_file))
    assert 'add it to encoder.zero_offset' in out_file.read_text()
    # Never over an existing file.
    code, out, err = run([rig_bag, '--params-file', config_dir / 'paper_rig_stable.yaml',
                          '--fit', 'inertia', '--write-params', out_file], capsys)
    assert code == 2
    assert err.strip() == f'analyze_bag: error: --write-params: {out_file} exists: not overwritten'


def test_a_fitted_zero_offset_moves_the_encoders_zero_offset(rig_bag, config_dir, tmp_path,
                                                             capsys):
    params = tmp_path / 'with_encoder.yaml'
    params.write_text((config_dir / 'paper_rig_stable.yaml').read_text()
                      + '    encoder:\n      zero_offset: 1.5\n')
    out_file = tmp_path / 'fitted.yaml'
    code, out, err = run([rig_bag, '--params-file', params, '--fit',
                          'inertia,viscosity,zero_offset', '--write-params', out_file, '--json'],
                         capsys)
    assert code == 0, err
    offset = json.loads(out)['fit']['parameters']['zero_offset']['value']
    assert load_parameter_file(str(out_file))['encoder.zero_offset'] == pytest.approx(
        1.5 + offset, abs=1e-15)


def test_the_summary_table_of_several_runs(rig_bag, config_dir):
    analyses = [analyze_bag.analyse_bag(rig_bag, params_file=config_dir / 'paper_rig_stable.yaml'),
                analyze_bag.analyse_bag(rig_bag, config=config_from_file(
                    str(config_dir / 'paper_rig_stable.yaml')))]
    table = analyze_bag.format_table(analyses, labels=['first', 'second'])
    lines = table.splitlines()
    assert len(lines) == 4
    assert lines[2].startswith('first') and lines[3].startswith('second')
    assert lines[2].split()[1:] == lines[3].split()[1:]
    assert 'converged' in lines[2]


def test_absurd_angles_are_dropped_with_a_note_and_every_output_is_json(
        rig_run, config_dir, tmp_path, capsys):
    theta = rig_run['theta'].copy()
    theta[500:] = 1e300  # finite, but no rig's angle
    bag = write_run(tmp_path / 'absurd', rig_run, theta=theta)
    out_dir = tmp_path / 'out'
    code, out, err = run([bag, '--params-file', config_dir / 'paper_rig_stable.yaml', '--json',
                          '--out', out_dir], capsys)
    assert code == 0, err
    document = json.loads(out)
    assert document['samples'] < 500
    assert ('dropped 220 of 720 joint states with an angle outside [-7.33, 7.854] rad (a turn '
            'beyond the joint limits) or a speed above 1000 rad/s, stamped 2.500 s to 3.595 s '
            'after the first') in document['notes']
    written = json.loads((out_dir / analyze_bag.SUMMARY_FILE).read_text())
    assert written['notes'] == document['notes']
    # Written through temporary files renamed into place: none is left.
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(
        (analyze_bag.SUMMARY_FILE, *analyze_bag.FIGURE_FILES))


def test_non_finite_samples_are_dropped_with_one_note(rig_run, config_dir, tmp_path, capsys):
    theta = rig_run['theta'].copy()
    theta[::3] = np.nan
    bag = write_run(tmp_path / 'holes', rig_run, theta=theta)
    code, out, err = run([bag, '--params-file', config_dir / 'paper_rig_stable.yaml'], capsys)
    assert code == 0, err
    notes = [line for line in out.splitlines() if line.startswith('  note')]
    assert ('  note         dropped 240 of 720 joint states with a non-finite angle or velocity, '
            'stamped 0.000 s to 3.585 s after the first') in notes
    assert len([n for n in notes if 'dropped' in n]) == 1


def test_every_output_path_is_checked_before_any_work(rig_bag, config_dir, tmp_path, capsys):
    existing = tmp_path / 'existing_file'
    existing.write_text('mine\n')
    new_params = tmp_path / 'new.yaml'
    for argv, message in (
            (['--out', existing], f'--out: {existing} exists and is not a directory'),
            (['--out', existing / 'sub'], f'--out: cannot create {existing / "sub"}: '
                                          f'{existing} is not a directory'),
            (['--write-params', tmp_path / 'none' / 'x.yaml'],
             f'--write-params: cannot write {tmp_path / "none" / "x.yaml"}: no directory '
             f'{tmp_path / "none"}')):
        code, out, err = run([rig_bag, '--params-file', config_dir / 'paper_rig_stable.yaml',
                              '--fit', 'inertia', '--write-params', new_params, *argv], capsys)
        assert code == 2
        assert err == f'analyze_bag: error: {message}\n'
        assert not new_params.exists()  # nothing written before the refusal
    assert existing.read_text() == 'mine\n'


def test_a_fit_on_too_few_samples_is_refused(rig_run, config_dir, tmp_path, capsys):
    # The run starts at 0.2 s (the command): three joint states of it.
    bag = write_run(tmp_path / 'short', rig_run, samples=slice(0, 43))
    code, out, err = run([bag, '--params-file', config_dir / 'paper_rig_stable.yaml', '--fit',
                          'inertia,viscosity,zero_offset'], capsys)
    assert code == 2
    assert err == ('analyze_bag: error: --fit: inertia, viscosity, zero_offset and the start '
                   'state (theta, omega) are 5 unknowns: the fit needs 50 joint states from '
                   "the run's start, the run has 3\n")


@pytest.mark.parametrize('case', ['missing', 'not_a_bag', 'bad_fit', 'no_joint',
                                  'write_without_fit', 'bad_params'])
def test_bad_input_is_one_line_and_status_2(rig_bag, tmp_path, config_dir, capsys, case):
    argv = {
        'missing': [tmp_path / 'nothing'],
        'not_a_bag': [config_dir / 'paper_rig_stable.yaml'],
        'bad_fit': [rig_bag, '--fit', 'inertia,mass'],
        'no_joint': [rig_bag, '--joint-name', 'elbow'],
        'write_without_fit': [rig_bag, '--write-params', tmp_path / 'out.yaml'],
        'bad_params': [rig_bag, '--params-file', tmp_path / 'none.yaml'],
    }[case]
    code, out, err = run(argv, capsys)
    assert code == 2
    assert out == ''
    assert len(err.splitlines()) == 1 and err.startswith('analyze_bag: error: ')
    assert 'Traceback' not in err


def test_the_installed_executable(rig_bag, config_dir, tmp_path):
    done = subprocess.run([executable('analyze_bag'), str(rig_bag), '--params-file',
                           str(config_dir / 'paper_rig_stable.yaml'), '--json'],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)['verdict'] == 'converged'
    broken = subprocess.run([executable('analyze_bag'), str(tmp_path / 'nothing')],
                            capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert broken.returncode == 2
    assert broken.stderr.strip() == f'analyze_bag: error: {tmp_path / "nothing"}: ' \
                                    'no such file or directory'


@pytest.mark.parametrize('place, words', [(RestingPlace.THETA_D, 'resting at theta_d'),
                                          (RestingPlace.JOINT_LIMIT, 'resting at a joint limit'),
                                          (RestingPlace.ELSEWHERE,
                                           'resting away from any equilibrium')])
def test_the_summary_says_in_words_where_the_link_rests(rig_bag, config_dir, place, words):
    analysis = analyze_bag.analyse_bag(rig_bag, params_file=config_dir / 'paper_rig_stable.yaml')
    assert analysis.at_rest and analysis.ended_at is RestingPlace.THETA_D
    # The place of another run, in the summary of this one: 'resting at elsewhere' was the
    # value put in a sentence.
    summary = analyze_bag.format_summary(dataclasses.replace(analysis, ended_at=place))
    (verdict,) = [line for line in summary.splitlines() if line.lstrip().startswith('verdict')]
    assert verdict.split(' (prediction')[0].endswith(f'converged, {words}'), verdict


# --- several bags: trials of one arrangement ---------------------------------------------

@pytest.fixture(scope='module')
def trials(tmp_path_factory, config_dir):
    """Three releases of one rig (test_fit's), in one directory."""
    config = config_from_file(str(config_dir / 'paper_rig_stable.yaml'))
    directory = tmp_path_factory.mktemp('trials')
    return [write_released_bag(directory / f'held_{k}', config, held, release_at=0.2 + 0.0013 * k)
            for k, held in enumerate(HELD_ANGLES)]


def test_several_bags_give_one_table_a_joint_fit_and_an_overlay(
        trials, config_dir, tmp_path, capsys):
    out_dir, params_out = tmp_path / 'out', tmp_path / 'fitted.yaml'
    code, out, err = run([*trials, '--params-file', config_dir / 'paper_rig_stable.yaml',
                          '--fit', 'inertia,viscosity', '--out', out_dir,
                          '--write-params', params_out], capsys)
    assert code == 0, err
    lines = out.splitlines()
    assert len([line for line in lines if line.startswith('analyze_bag: ')]) == 3  # summaries
    header = next(k for k, line in enumerate(lines) if line.startswith('run '))
    rows = lines[header + 2:header + 5]
    assert [row.split()[0] for row in rows] == [str(bag)[-24:] for bag in trials]
    assert any(line.startswith('joint fit of 3 trials') for line in lines)
    assert len([line for line in lines if line.startswith('  trial ')]) == 3
    assert (out_dir / analyze_bag.OVERLAY_FILE).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    for bag in trials:
        assert (out_dir / bag.name / analyze_bag.SUMMARY_FILE).is_file()
    joint = json.loads((out_dir / analyze_bag.JOINT_FIT_FILE).read_text())
    assert joint['bags'] == [str(bag) for bag in trials]
    assert len(joint['trials']) == 3
    # The parameter file written is the joint fit's.
    fitted = config_from_file(str(params_out))
    assert fitted.dynamics.inertia == joint['parameters']['inertia']['value']
    assert fitted.dynamics.viscosity == joint['parameters']['viscosity']['value']
    assert 'of every bag at once' in params_out.read_text().splitlines()[0]


def test_several_bags_as_json(trials, config_dir, capsys):
    code, out, err = run([*trials[:2], '--params-file', config_dir / 'paper_rig_stable.yaml',
                          '--json'], capsys)
    assert code == 0, err
    document = json.loads(out)
    assert [bag['bag'] for bag in document['bags']] == [str(bag) for bag in trials[:2]]
    assert document['joint_fit'] is None
    assert all(bag['fit'] is None for bag in document['bags'])


@pytest.mark.parametrize('other, differs', [
    # Another co-contraction holding the same theta_d: another stiffness.
    ('stiffer', r"tensions \(9, .*\) N differ from .*held_0's \(7\.84, .*\) N"),
    # The monitor's words (monitor_rules.unbalanced_text), its formats.
    ('unbalanced', r'tensions \(8\.0000, 7\.4000\) N do not balance at theta_d = 0\.261799 rad '
                   'for this geometry'),
    ('target', r"theta_d 0\.3 rad differs from .*held_0's 0\.261799 rad"),
])
def test_bags_of_another_arrangement_are_refused_in_one_line(trials, config_dir, tmp_path, capsys,
                                                             other, differs):
    config = config_from_file(str(config_dir / 'paper_rig_stable.yaml'))
    changes = {'stiffer': {'tensions': commanded_tensions(config.geometry, config.theta_d, 9.0,
                                                          config.control.max_tension)},
               'unbalanced': {'tensions': (8.0, 7.4)}, 'target': {'theta_d': 0.3}}[other]
    bag = write_released_bag(tmp_path / 'other', config, -0.6, **changes)
    code, out, err = run([trials[0], bag, '--params-file', config_dir / 'paper_rig_stable.yaml',
                          '--fit', 'inertia,viscosity'], capsys)
    assert code == 2
    assert out == ''
    assert len(err.splitlines()) == 1
    assert re.match(rf'^analyze_bag: error: {re.escape(str(bag))}: {differs}.*: several runs '
                    'must be trials of one arrangement$', err.strip()), err


def test_bags_of_one_name_are_refused_with_out(trials, config_dir, tmp_path, capsys):
    twin = tmp_path / 'elsewhere' / trials[0].name
    twin.parent.mkdir()
    twin.symlink_to(trials[0])
    code, out, err = run([trials[0], twin, '--out', tmp_path / 'out'], capsys)
    assert code == 2
    assert err == (f'analyze_bag: error: --out: bags {trials[0]} and {twin} are both named '
                   f'{trials[0].name}: their outputs would share {tmp_path / "out" / "held_0"}\n')
    assert not (tmp_path / 'out').exists()


def test_a_live_monitor_that_lost_the_step_is_explained_in_the_json(rig_run, rig_bag,
                                                                    config_dir, tmp_path):
    # What the live monitor of this bag would say had it lost the samples at the step:
    # the replay's own last status, timed from after lost samples, settled later.
    params = str(config_dir / 'paper_rig_stable.yaml')
    replayed = analyze_bag.analyse_bag(str(rig_bag), params_file=params)
    values = dict(replayed.replay.core.status('live')[2], joint_states_missed='12',
                  settling_from='first joint state after lost samples')
    values['settling_time'] = f'{float(values["settling_time"]) - 0.06:.9g}'
    bag = write_run(tmp_path / 'bag', rig_run,
                    statuses=[Status(3.5, STATUS_NAME, 0, 'converged', values)])
    document = json.loads(json.dumps(analyze_bag.analyse_bag(str(bag), params_file=params)
                                     .as_dict()))
    assert document['live_differences'] == []
    assert [d.split()[0] for d in document['live_explained']] == ['settling_from',
                                                                  'settling_time']
    assert document['live_explanation'].startswith(
        'the live monitor missed 12 joint states the recorder kept: settling_from command '
        'against first joint state after lost samples; settling_time ')
    assert document['live']['joint_states_missed'] == 12
    assert document['joint_states_missed'] == 0
    # Another verdict besides is a difference, losses or not.
    values.update(state='diverged', consistent='false')
    bag = write_run(tmp_path / 'other', rig_run,
                    statuses=[Status(3.5, STATUS_NAME, 2, 'diverged', values)])
    analysis = analyze_bag.analyse_bag(str(bag), params_file=params)
    assert analysis.live_explained == [] and analysis.live_explanation is None
    assert 'state converged against diverged' in analysis.live_differences
