"""
The nodes in closed loop over real DDS, as separate processes from the install tree.

Every test waits on a condition with a deadline while spinning an
observer node; none sleeps for a fixed time. The DDS domain of the run is
its own (conftest.py). What needs no DDS between processes is tested in
process, in test_sim_rig.py, test_commander.py and test_stability_monitor.py.
"""

import math
import random
import signal

from conftest import wait_until
from musculo_ros.core.model import internal_force
from musculo_ros.core.vocabulary import Level
from musculo_ros.nodes import topics
from musculo_ros.tools.analyze_bag import analyse_bag
from musculo_ros.tools.closed_loop import (NodeProcess, ros_arguments, run_case,
                                           run_hardware_path)
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
import rclpy
from sensor_msgs.msg import JointState
from test_dynamics import step_reference

# Every test here but the observer's own starts the nodes as processes over DDS.
pytestmark = pytest.mark.node_processes

# Wall-clock deadlines (s): generous, since a loaded CI machine is slow.
DISCOVERY = 20.0
RUN = 60.0
THETA_D = math.pi / 12
# RMS (rad) between a run recorded over CAN (counts, receive-time stamps, the
# estimated velocity at the release) and the model re-simulated from its release:
# 5e-4 rad measured here, on a loaded machine; with mu 30 % off it is 4e-3 rad.
MODEL_AGREEMENT = 2e-3
# Its maximum (rad): a few counts of 16384 (3.8e-4 rad each) and the stamps' jitter.
MODEL_MAX = 1.2e-3


@pytest.fixture
def processes(tmp_path):
    started = []

    def start(name, *args, **parameters):
        process = NodeProcess(name, ros_arguments(*args, **parameters), log_dir=tmp_path)
        started.append(process)
        return process
    yield start
    # SIGINT, as ros2 launch stops nodes: each leaves the DDS graph at once,
    # instead of when its peers notice the silence.
    for process in started:
        process.stop(signal.SIGINT)


def spin(observer, predicate, timeout=RUN):
    return observer.spin_until(predicate, timeout)


def converged_at(observer, target):
    """Return whether the monitor says converged to ``target`` and the rig is there."""
    return (observer.state() == 'converged' and observer.theta is not None
            and abs(float(observer.status['theta_d']) - target) < 1e-8
            and abs(observer.theta - target) < 1e-3)


def test_the_design_cards_three_commands_converge(observer, processes):
    # ros2 run musculo_ros sim_rig / commander --ros-args -p theta_d:=0.2618 / stability_monitor
    processes('sim_rig')
    processes('commander', theta_d=0.2618)
    processes('stability_monitor', session='card')
    observer.reset('card')
    assert spin(observer, lambda: converged_at(observer, 0.2618))
    assert observer.status['consistent'] == 'true'
    assert observer.status['theorem_holds'] == 'true'
    assert observer.level == Level.OK


def expected_settling_time(case, theta_d, tolerance=1e-3, horizon=10.0):
    """
    Return when an independent solution of eq:peq enters the band for good.

    The limp rig rests at theta(0) until the step, so the settling time from
    the step is that of the reference solution with the tensions on from t = 0.
    """
    times = np.linspace(0.0, horizon, 100001)
    outside = np.abs(step_reference(case)(times) - theta_d) >= tolerance
    assert not outside[-1]
    return times[np.flatnonzero(outside)[-1] + 1]


def forge_statuses_of_an_earlier_run(observer):
    """Publish, every 50 ms, a verdict of another session: a late one from an earlier run."""
    forger = topics.publisher(observer, topics.DIAGNOSTICS)
    forged = {'session': 'earlier', 'run': 'earlier/1', 'state': 'diverged',
              'consistent': 'false', 'theta': '-1', 'theta_d': '0.1'}
    observer.create_timer(0.05, lambda: forger.publish(topics.diagnostics_message(
        observer.get_clock().now().to_msg(), Level.ERROR, 'diverged', forged)))


@pytest.mark.parametrize('case', ['paper_sim_stable', 'paper_rig_stable'])
def test_stable_paper_cases_converge_timed_from_the_step(observer, config_dir, paper_config,
                                                         tmp_path, case):
    # While the case runs, another session's verdict keeps arriving: the runner
    # must ignore it and report its own monitor's (the demo's defect, on purpose).
    forge_statuses_of_an_earlier_run(observer)
    result = run_case(observer, config_dir / f'{case}.yaml', timeout=RUN, log_dir=tmp_path)
    assert result['ignored_statuses'] > 0
    assert result['finished'] and result['state'] == 'converged'
    assert result['run'] == f'{result["session"]}/1'
    assert abs(float(result['theta']) - THETA_D) < 1e-3
    assert result['consistent'] == 'true'
    assert result['exact_verdict'] == 'asymptotically_stable'
    assert result['exit_codes'] == [0, 0, 0]
    # Timed from the step input the monitor saw arrive: the time an independent
    # solution takes, to the 10 ms of the sample grid on either side (the step
    # falls between two samples, and so does the entry into the band).
    assert result['settling_from'] == 'command'
    expected = expected_settling_time(case, paper_config(case).theta_d)
    assert abs(float(result['settling_time']) - expected) <= 0.02 + 1e-9


@pytest.mark.parametrize('case,limit', [('paper_sim_unstable', -math.pi / 180),
                                        ('paper_rig_unstable', -math.pi / 3)])
def test_unstable_paper_cases_end_on_the_lower_limit(observer, config_dir, tmp_path, case,
                                                     limit):
    result = run_case(observer, config_dir / f'{case}.yaml', timeout=RUN, log_dir=tmp_path)
    assert result['finished'] and result['state'] == 'diverged'
    assert result['exact_verdict'] == 'unstable'
    assert result['consistent'] == 'true'
    assert result['resting_place'] == 'joint_limit'
    assert float(result['theta']) < limit  # resting on the penalty, past the limit
    assert result['exit_codes'] == [0, 0, 0]


def _set_parameter(observer, node, name, value):
    """Set a parameter through the node's real set_parameters service (resent if lost)."""
    request = SetParameters.Request(parameters=[Parameter(
        name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
    response = observer.call(SetParameters, f'/{node}/set_parameters', request, DISCOVERY)
    assert response is not None, f'no response from /{node}/set_parameters'
    return response.results[0]


def test_live_theta_d_change_over_the_parameter_service(observer, processes):
    processes('sim_rig', real_time_factor=5.0, publish_clock=True, rate=100.0)
    processes('commander', use_sim_time=True, control__max_tension=15.0)
    processes('stability_monitor', use_sim_time=True, session='live')
    observer.reset('live')
    assert spin(observer, lambda: converged_at(observer, THETA_D))
    first_run = observer.status['run']
    result = _set_parameter(observer, 'commander', 'theta_d', 0.5)
    assert result.successful, result.reason
    assert spin(observer, lambda: converged_at(observer, 0.5))
    assert observer.status['run'] != first_run  # a new command is a new run
    before = list(observer.setpoint)
    # Outside the joint range, and a target whose F2 would exceed max_tension (15 N).
    for bad, reason in ((2.0, 'theta_d: must lie inside the joint range'),
                        (-1.0, 'exceeds control.max_tension')):
        result = _set_parameter(observer, 'commander', 'theta_d', bad)
        assert not result.successful
        assert reason in result.reason
    count = observer.setpoints
    assert spin(observer, lambda: observer.setpoints > count + 5, DISCOVERY)
    assert observer.setpoint == before
    assert observer.theta_d == 0.5


def test_start_up_only_parameters_are_read_only_over_the_service(observer, processes):
    processes('sim_rig')
    result = _set_parameter(observer, 'sim_rig', 'real_time_factor', 5.0)
    assert not result.successful and 'read-only' in result.reason


def test_monitor_reports_stale_and_a_new_run_when_the_rig_restarts(observer, processes):
    sim = processes('sim_rig', real_time_factor=5.0, publish_clock=True, rate=100.0)
    processes('commander', use_sim_time=True)
    processes('stability_monitor', use_sim_time=True, stale_timeout=1.0, session='restart')
    observer.reset('restart')
    assert spin(observer, lambda: converged_at(observer, THETA_D))
    first_run = observer.status['run']
    assert sim.stop(signal.SIGKILL) != 0
    assert spin(observer, lambda: observer.state() == 'stale', DISCOVERY)
    assert observer.level == Level.ERROR
    processes('sim_rig', real_time_factor=5.0, publish_clock=True, rate=100.0)
    assert spin(observer, lambda: converged_at(observer, THETA_D)
                and observer.status['run'] != first_run)
    assert observer.status['consistent'] == 'true'


def _process_state(pid):
    """Return the state letter of process ``pid`` (/proc/<pid>/stat: 'T' when stopped)."""
    with open(f'/proc/{pid}/stat') as stat:
        return stat.read().rsplit(')', 1)[1].split()[0]


# Loaded joint states the monitor must find queued when it resumes (half a
# second of them at 100 Hz and a real-time factor of 5; its queue holds 1000).
STALLED_SAMPLES = 250


def test_a_monitor_stalled_at_the_step_still_times_it_from_the_command(observer, processes,
                                                                       config_dir, paper_config):
    # Stopped as soon as the step input is seen, and kept stopped while the
    # rig publishes 250 loaded joint states: the monitor finds them queued when
    # it resumes, the first loaded ones included, and times the settling from
    # the command as if it had never stopped.
    case = 'paper_sim_stable'
    params = config_dir / f'{case}.yaml'
    processes('sim_rig', params, publish_clock=True, real_time_factor=5.0, rate=100.0)
    monitor = processes('stability_monitor', params, use_sim_time=True, session='stalled')
    observer.reset('stalled')
    assert spin(observer, lambda: observer.status is not None
                and observer.status['theta'] != 'nan', DISCOVERY)
    processes('commander', params, use_sim_time=True)
    assert spin(observer, lambda: observer.setpoint is not None, DISCOVERY)
    monitor.process.send_signal(signal.SIGSTOP)
    try:
        seen_before_stop = len(observer.trajectory)
        assert wait_until(lambda: _process_state(monitor.process.pid) == 'T')

        def loaded_since_the_stop():
            return sum(1 for sample in observer.trajectory[seen_before_stop:] if sample[3])
        assert spin(observer, lambda: loaded_since_the_stop() >= STALLED_SAMPLES, DISCOVERY)
        # Still stopped over all of them: the stall really spanned the step's samples.
        assert _process_state(monitor.process.pid) == 'T'
    finally:
        monitor.process.send_signal(signal.SIGCONT)
    assert spin(observer, lambda: observer.state() == 'converged')
    assert observer.status['settling_from'] == 'command'
    # The time an independent solution takes, to the 10 ms of the sample grid.
    expected = expected_settling_time(case, paper_config(case).theta_d)
    assert abs(float(observer.status['settling_time']) - expected) <= 0.02 + 1e-9


def test_ramp_starts_when_the_commander_joins_a_running_clock(observer, processes,
                                                              paper_config):
    processes('sim_rig', real_time_factor=2.0, publish_clock=True, rate=100.0)
    assert spin(observer, lambda: observer.clock is not None and observer.clock > 2.0,
                DISCOVERY)
    processes('commander', use_sim_time=True, ramp_time=10.0)  # 5 s of wall time
    assert spin(observer, lambda: observer.setpoint is not None, DISCOVERY)
    first = list(observer.setpoint)
    assert spin(observer, lambda: observer.setpoint[1] > first[1] + 1e-9, DISCOVERY)
    config = paper_config('paper_rig_stable')  # the defaults
    full = internal_force(config.geometry, THETA_D, 7.84)
    assert first[0] < 7.84 and first[1] < full[1]
    assert spin(observer, lambda: np.allclose(observer.setpoint, full, rtol=1e-12), RUN)


def test_the_observer_drops_malformed_messages_and_keeps_listening(observer):
    probe = rclpy.create_node('probe', context=observer.context)
    try:
        states = topics.publisher(probe, topics.JOINT_STATES)
        assert spin(observer, lambda: states.get_subscription_count() > 0, DISCOVERY)
        states.publish(JointState(name=['joint1']))  # no position: once an IndexError
        states.publish(topics.joint_state_message(0.5, 'joint1', 0.25, 0.0, 0.0))
        assert spin(observer, lambda: observer.joint_states == 1, DISCOVERY)
        assert observer.malformed == 1 and observer.theta == 0.25
    finally:
        probe.destroy_node()


# --- the hardware path: sim_rig as a CAN encoder, encoder_driver, on udp_multicast -------

@pytest.fixture
def can_bus():
    """Return a python-can udp_multicast bus of this test's own, on loopback (hop limit 0)."""
    draw = random.SystemRandom()
    return f'239.74.{draw.randint(1, 254)}.{draw.randint(1, 254)}', \
        f'port={draw.randint(20000, 60000)},hop_limit=0'


def test_the_hardware_path_converges_timed_from_the_release(observer, config_dir, tmp_path,
                                                            can_bus):
    params = config_dir / 'paper_sim_stable.yaml'
    result = run_hardware_path(observer, params, *can_bus, timeout=RUN, log_dir=tmp_path,
                               record=tmp_path / 'bag', storage='sqlite3')
    assert result['finished'], result
    assert result['state'] == 'converged'
    assert result['settling_from'] == 'release'
    assert result['consistent'] == 'true'
    assert abs(float(result['error'])) < 1e-3
    assert result['joint_state_publishers'] == '/encoder_driver'
    assert result['efforts'] == 0  # from the encoder: no effort
    assert result['exit_codes'] == [0, 0, 0, 0, 0]  # the recorder last
    # The bag of the run, as a real rig's: no effort, timed from the release.
    analysis = analyse_bag(str(tmp_path / 'bag'), params_file=str(params))
    assert (analysis.timed_from.value, analysis.verdict.value, analysis.ended_at.value) == (
        'release', 'converged', 'theta_d')
    assert analysis.storage == 'sqlite3'
    # Timed, as the monitor times it, from the departure: the last sample at the held
    # angle, which is theta0 read by the encoder (to one count of its 16384).
    assert abs(analysis.theta_start - analysis.config.theta0) <= 2.0 * math.pi / 16384
    assert analysis.model_rms < MODEL_AGREEMENT
    # The model starts where the run really starts: at rest at the held count, at the
    # release instant the departure tells, after the departure's own sample at most.
    assert analysis.release is not None
    assert analysis.release.instant <= analysis.t[1]
    print('model from the release: rms', analysis.model_rms, 'max', analysis.model_max,
          'release', analysis.release)
    assert analysis.model_max < MODEL_MAX
    # The proof by the recording: its replay says what the live monitor said.
    assert analysis.live is not None
    assert analysis.live_differences == []
    assert analysis.live.state is analysis.verdict


def test_the_hardware_path_diverges_on_the_unstable_case(observer, config_dir, tmp_path,
                                                         can_bus):
    result = run_hardware_path(observer, config_dir / 'paper_sim_unstable.yaml', *can_bus,
                               timeout=RUN, log_dir=tmp_path)
    assert result['finished'], result
    assert result['state'] == 'diverged'
    assert result['settling_from'] == 'release'
    assert result['resting_place'] == 'joint_limit'
    assert result['exit_codes'] == [0, 0, 0, 0]


@pytest.mark.parametrize('stray', ['stray_rig', 'sim_rig'])
def test_two_sources_of_joint_states_are_an_error_naming_both(observer, processes, stray):
    # A stray rig by another name, or one more sim_rig left running.
    processes('sim_rig', rate=100.0)
    processes('sim_rig', rate=100.0, node_name=stray)
    processes('stability_monitor', session='two')
    observer.reset('two')
    expected = ' '.join(sorted(['/sim_rig', f'/{stray}']))
    assert spin(observer, lambda: observer.level == Level.ERROR
                and observer.status['joint_state_publishers'] == expected)
    assert '2 publishers of /joint_states' in observer.message
    assert f'/{stray}' in observer.message
