"""The installed ``closed_loop_demo``: bad input, a real run, bags it cannot analyse, a stop."""

import os
import re
import signal
import subprocess

from conftest import executable, REPO, wait_until
from musculo_ros.bag.synthetic import write_joint_bag
from musculo_ros.core.wire import Status, STATUS_NAME
from musculo_ros.tools.analyze_bag import analyse_bag
from musculo_ros.tools.closed_loop_demo import agrees_live, CASES, conclude
import numpy as np
import pytest
from test_analyze_bag import rig_run, write_run  # noqa: F401 (a fixture)


def demo(*args, **popen):
    return subprocess.Popen([executable('closed_loop_demo'), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **popen)


@pytest.mark.parametrize('args,message', [
    (['missing.yaml'], 'params_file: cannot read missing.yaml: No such file or directory'),
    (['--real-time-factor', '-1'], '--real-time-factor: must lie in [0.01, 1000], got -1'),
    (['--rate', 'nan'], '--rate: must lie in [1, 10000] Hz, got nan'),
    (['--timeout', '0'], '--timeout: must be a positive number of seconds, got 0'),
    (['--view', '70000'], '--view: must be a TCP port in [1, 65535], got 70000'),
])
def test_bad_input_is_named_in_one_line_before_anything_starts(args, message):
    result = demo(*args)
    out, err = result.communicate(timeout=30)
    assert result.returncode == 2
    assert err.strip() == f'closed_loop_demo: error: {message}'
    assert out == ''


@pytest.mark.parametrize('content,message', [
    ('/**:\n  ros__parameters: [\n', 'is not valid YAML'),
    ('/**:\n  ros__parameters:\n    theta_d: 0.3\n', 'geometry.L0: is missing from'),
])
def test_a_malformed_case_file_is_named_in_one_line(tmp_path, config_dir, content, message):
    path = tmp_path / 'case.yaml'
    path.write_text(content)
    result = demo(str(config_dir / 'paper_rig_stable.yaml'), str(path))
    out, err = result.communicate(timeout=30)
    assert result.returncode == 2
    assert message in err and len(err.strip().splitlines()) == 1
    assert out == ''


def test_a_wrongly_typed_value_in_a_case_file_is_named(tmp_path, config_dir):
    path = tmp_path / 'case.yaml'
    path.write_text((config_dir / 'paper_rig_stable.yaml').read_text()
                    .replace('theta_d: 0.2617993877991494', 'theta_d: fifteen degrees'))
    result = demo(str(path))
    _, err = result.communicate(timeout=30)
    assert result.returncode == 2
    assert "theta_d: must be a floating-point number in rad, got 'fifteen degrees'" in err


@pytest.mark.node_processes
def test_one_case_runs_and_prints_its_own_run(config_dir, tmp_path):
    env = dict(os.environ, MUSCULO_ROS_LOG_DIR=str(tmp_path))
    result = demo(str(config_dir / 'paper_rig_stable.yaml'), env=env)
    out, err = result.communicate(timeout=180)
    assert result.returncode == 0, out + err
    run = re.search(r'paper_rig_stable:  \(run (paper_rig_stable-[0-9a-f]{8})/1\)', out)
    assert run, out
    assert 'converged to theta_d = 0.261799 rad' in out
    assert 'node exit codes [0, 0, 0]' in out
    assert out.strip().endswith('all cases behaved as the theory predicts')
    # The monitor of that run logged the same session.
    logs = [p.read_text() for p in tmp_path.glob('stability_monitor-*.log')]
    assert len(logs) == 1 and f'monitoring session {run.group(1)}' in logs[0]


@pytest.fixture(scope='module')
def recorded_demo(tmp_path_factory):
    """Run the demo once on its four cases, each recorded: ``(returncode, out, bags)``."""
    logs = tmp_path_factory.mktemp('demo-logs')
    bags = tmp_path_factory.mktemp('demo') / 'bags'
    env = dict(os.environ, MUSCULO_ROS_LOG_DIR=str(logs))
    result = demo('--bags', str(bags), env=env)
    out, err = result.communicate(timeout=900)
    return result.returncode, out + err, bags


@pytest.mark.node_processes
def test_a_recorded_case_ends_with_the_analysis_of_its_bag(recorded_demo):
    returncode, out, bags = recorded_demo
    assert returncode == 0, out
    assert out.count('node exit codes [0, 0, 0, 0]') == 4  # sim_rig, monitor, commander, recorder
    assert f'recorded     {bags / "paper_sim_stable"}' in out
    (row,) = [line for line in out.splitlines() if line.startswith('paper_sim_stable ')]
    columns = row.split()
    # theta_d, then the replay's verdict, the live monitor's and where the link rests.
    assert columns[1] == '+0.26180' and columns[7:10] == ['converged', 'converged', 'theta_d']
    # The recorder's bag, re-simulated, is the model that produced it.
    assert float(columns[10]) < 1e-6
    figures = bags / 'paper_sim_stable-figures'
    for name in ('analysis.json', 'potential.png', 'motion.png', 'rig.png'):
        assert f'  {figures / name}' in out
        assert (figures / name).stat().st_size > 0


@pytest.mark.parametrize('case', CASES)
@pytest.mark.node_processes
def test_each_demo_bag_replays_to_its_live_verdict(recorded_demo, config_dir, case):
    # The proof by the recording: the bag's own /diagnostics say what the monitor said live;
    # analyze_bag, replaying the bag's messages through the monitor's core, says the same.
    returncode, out, bags = recorded_demo
    assert 'disagree' not in out
    analysis = analyse_bag(str(bags / case), params_file=str(config_dir / f'{case}.yaml'))
    assert analysis.live is not None, out
    assert analysis.live_differences == []
    assert analysis.live.state is analysis.verdict
    assert analysis.live.run == analysis.replay.core.tracker.run == 1


def test_bags_of_an_earlier_run_are_never_overwritten(config_dir, tmp_path):
    (tmp_path / 'paper_sim_stable').mkdir()
    result = demo('--bags', str(tmp_path), str(config_dir / 'paper_sim_stable.yaml'))
    out, err = result.communicate(timeout=30)
    assert result.returncode == 2 and out == ''
    assert err.strip() == (f'closed_loop_demo: error: --bags: {tmp_path / "paper_sim_stable"} '
                           'exists; a bag is never overwritten')


def _limp_run_bag(path, joint_name='joint1'):
    # Two seconds of a limp rig at rest (what sim_rig records before a command), and
    # what its monitor said of it: waiting, no run.
    t = np.arange(0.0, 2.0, 0.01)
    waiting = {'session': 'limp', 'run': 'limp/0', 'state': 'waiting', 'settling_time': 'nan',
               'settling_from': 'first joint state', 'consistent': 'true',
               'resting_place': 'none'}
    return write_joint_bag(path, t, np.full(t.size, 0.17453292519943295), np.zeros(t.size),
                           np.zeros(t.size), joint_name=joint_name,
                           statuses=[Status(1.0, STATUS_NAME, 0, 'waiting', waiting)])


def test_a_bag_that_cannot_be_analysed_fails_the_demo_with_one_line_each(
        tmp_path, config_dir, capsys):
    # How the demo ends once its cases have run (main returns conclude(...)):
    # one good bag, and three the analysis cannot take: never written, joint
    # states of another joint, and a metadata.yaml that is not a bag's.
    cases = [str(config_dir / f'{name}.yaml') for name in (
        'paper_sim_stable', 'paper_sim_unstable', 'paper_rig_stable', 'paper_rig_unstable')]
    _limp_run_bag(tmp_path / 'paper_sim_stable')
    _limp_run_bag(tmp_path / 'paper_rig_stable', joint_name='elbow')
    _limp_run_bag(tmp_path / 'paper_rig_unstable')
    (tmp_path / 'paper_rig_unstable' / 'metadata.yaml').write_text(
        'rosbag2_bagfile_information: [')
    status = conclude(cases, tmp_path, failures=0)
    out, err = capsys.readouterr()
    assert status == 1
    errors = [line for line in out.splitlines() if ': error: ' in line]
    assert [line.split(': error: ')[0] for line in errors] == [
        f'analyze_bag {tmp_path / name}' for name in
        ('paper_sim_unstable', 'paper_rig_stable', 'paper_rig_unstable')]
    assert errors[0].endswith(f'{tmp_path / "paper_sim_unstable"}: no such file or directory')
    assert "has no valid sample of joint 'joint1' (joints seen: elbow)" in errors[1]
    assert errors[2].split(': error: ')[1].startswith(
        f'{tmp_path / "paper_rig_unstable"}: cannot be read as a rosbag2 bag: ')
    # The good bag is still analysed and shown.
    assert [line.split()[0] for line in out.splitlines()
            if line.startswith('paper_')] == ['paper_sim_stable']
    assert out.strip().splitlines()[-1] == '3 case(s) did not finish as predicted'
    assert 'Traceback' not in out + err


def test_the_demo_ends_with_status_0_when_every_bag_is_analysed(tmp_path, config_dir, capsys):
    # The counterpart of the test above: the same good bag alone fails nothing.
    _limp_run_bag(tmp_path / 'paper_sim_stable')
    assert conclude([str(config_dir / 'paper_sim_stable.yaml')], tmp_path, failures=0) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == \
        'all cases behaved as the theory predicts'


def test_a_bag_whose_replay_differs_from_its_live_monitor_fails_the_demo(
        tmp_path, config_dir, capsys):
    # The same limp bag, but its monitor said converged: the replay cannot say so.
    bag = _limp_run_bag(tmp_path / 'paper_sim_stable')
    reading = analyse_bag(str(bag), params_file=str(config_dir / 'paper_sim_stable.yaml'))
    assert reading.live_differences == []
    t = np.arange(0.0, 2.0, 0.01)
    converged = {'session': 'limp', 'run': 'limp/1', 'state': 'converged',
                 'settling_time': '0.5', 'settling_from': 'command', 'consistent': 'true',
                 'resting_place': 'none'}
    (tmp_path / 'other').mkdir()
    write_joint_bag(tmp_path / 'other' / 'paper_sim_stable', t,
                    np.full(t.size, 0.17453292519943295), np.zeros(t.size), np.zeros(t.size),
                    statuses=[Status(1.0, STATUS_NAME, 0, 'converged', converged)])
    assert conclude([str(config_dir / 'paper_sim_stable.yaml')], tmp_path / 'other',
                    failures=0) == 1
    out = capsys.readouterr().out
    (line,) = [line for line in out.splitlines() if 'disagree' in line]
    assert line.startswith(f'analyze_bag {tmp_path / "other" / "paper_sim_stable"}: the replay '
                           'of the bag and the live monitor disagree: converged after 0.500 s '
                           'from the command (run limp/1); the replay DIFFERS: states ')
    assert line.endswith('(200 joint states replayed)')
    assert out.strip().splitlines()[-1] == '1 case(s) did not finish as predicted'


def test_demo_sh_exits_with_the_demos_status_and_its_one_line(tmp_path):
    # scripts/demo.sh (make demo) runs the installed demo with a bag directory of
    # its own under log/demo-bags: whatever the demo refuses, the script exits
    # with the demo's status and its one line, and leaves no bag directory.
    done = subprocess.run(['bash', str(REPO / 'scripts' / 'demo.sh'), '--timeout', '0'],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip() == ('closed_loop_demo: error: --timeout: must be a positive '
                                   'number of seconds, got 0')
    assert done.stdout == ''
    assert not (tmp_path / 'log').exists()


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
@pytest.mark.node_processes
def test_a_stop_mid_run_stops_the_nodes_and_exits_with_the_signal(config_dir, tmp_path, sig):
    env = dict(os.environ, MUSCULO_ROS_LOG_DIR=str(tmp_path))
    result = demo(str(config_dir / 'paper_sim_stable.yaml'), env=env)
    # Mid-run: once the demo has started its first nodes.
    assert 'closed loop over DDS' in result.stdout.readline()
    assert wait_until(lambda: list(tmp_path.glob('stability_monitor-*.log')), 30.0)
    result.send_signal(sig)
    _, err = result.communicate(timeout=60)
    assert result.returncode == 128 + sig, err
    assert f'stopped by {signal.Signals(sig).name}; nodes stopped' in err
    assert 'Traceback' not in err
    logs = list(tmp_path.glob('*.log'))
    assert logs and all('Traceback' not in p.read_text() for p in logs)


@pytest.mark.node_processes
def test_with_view_each_case_has_its_live_view_and_the_demo_still_passes(config_dir, tmp_path):
    import socket
    with socket.socket() as probe:  # a port nobody holds, for the view's server
        probe.bind(('127.0.0.1', 0))
        port = probe.getsockname()[1]
    env = dict(os.environ, MUSCULO_ROS_LOG_DIR=str(tmp_path))
    result = demo(str(config_dir / 'paper_rig_stable.yaml'), '--view', str(port), env=env)
    out, err = result.communicate(timeout=180)
    assert result.returncode == 0, out + err
    assert f'paper_rig_stable: live view for Foxglove on ws://127.0.0.1:{port}' in out
    assert 'rig_view ended with status' not in out
    (log,) = [p.read_text() for p in tmp_path.glob('rig_view-*.log')]
    assert f'Foxglove view on ws://127.0.0.1:{port}' in log
    assert 'Traceback' not in log


def _lost_step_bag(path, run, replayed, **changes):
    """Write ``run`` with the status of a live monitor that lost its step, as ``changes`` say."""
    values = dict(replayed.replay.core.status('live')[2], joint_states_missed='12',
                  settling_from='first joint state after lost samples')
    values['settling_time'] = f'{float(values["settling_time"]) - 0.06:.9g}'
    values.update(changes)
    status = Status(3.5, STATUS_NAME, 0, values['state'], values)
    return write_run(path, run, statuses=[status])


def test_a_live_monitor_that_lost_the_step_passes_the_demo_with_its_line(
        rig_run, tmp_path, config_dir, capsys):  # noqa: F811 (the fixture imported)
    # The live monitor lost the samples at the step that the recorder kept: it timed the
    # run from after them. Its own count of losses explains it: said, and no failure.
    case = str(config_dir / 'paper_rig_stable.yaml')
    for name in ('clean', 'lost', 'diverged'):
        (tmp_path / name).mkdir()
    write_run(tmp_path / 'clean' / 'paper_rig_stable', rig_run)  # no status: to replay
    replayed = analyse_bag(str(tmp_path / 'clean' / 'paper_rig_stable'), params_file=case)
    _lost_step_bag(tmp_path / 'lost' / 'paper_rig_stable', rig_run, replayed)
    assert conclude([case], tmp_path / 'lost', failures=0) == 0
    out = capsys.readouterr().out
    (line,) = [line for line in out.splitlines() if 'lost joint states' in line]
    assert line.startswith(f'analyze_bag {tmp_path / "lost" / "paper_rig_stable"}: the replay '
                           'of the bag and the live monitor differ only as its lost joint '
                           'states explain: converged after ')
    assert '; the replay agrees, but the live monitor missed 12 joint states the recorder ' \
           'kept: settling_from command against first joint state after lost samples' in line
    assert out.strip().splitlines()[-1] == 'all cases behaved as the theory predicts'
    # The same losses do not explain another verdict: that fails the demo.
    _lost_step_bag(tmp_path / 'diverged' / 'paper_rig_stable', rig_run, replayed,
                   state='diverged', consistent='false')
    assert conclude([case], tmp_path / 'diverged', failures=0) == 1
    out = capsys.readouterr().out
    assert 'the replay of the bag and the live monitor disagree: diverged' in out
    analysis = analyse_bag(str(tmp_path / 'diverged' / 'paper_rig_stable'), params_file=case)
    assert not agrees_live(analysis) and analysis.live_explained == []
