"""
The nodes over real DDS, as separate processes started from the install tree.

Every test waits on a condition with a deadline while spinning an
observer node; none sleeps for a fixed time. The DDS domain of the run is
its own (conftest.py).
"""

import math
import signal

from conftest import PAPER_CASES
from musculo_ros.closed_loop import NodeProcess, Observer, ros_arguments, run_case
from musculo_ros.config import default_parameters
from musculo_ros.model import internal_force, RigGeometry
from musculo_ros.topics import setpoint_message
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
import rclpy
from std_msgs.msg import Float64MultiArray
from test_dynamics import reference_solution

# Wall-clock deadlines (s): generous, since a loaded CI machine is slow.
DISCOVERY = 20.0
RUN = 60.0
THETA_D = math.pi / 12


@pytest.fixture
def observer():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Observer(context=context)
    yield node
    node.destroy_node()
    rclpy.shutdown(context=context)


@pytest.fixture
def processes(tmp_path):
    started = []

    def start(name, *args, **parameters):
        process = NodeProcess(name, ros_arguments(*args, **parameters), log_dir=tmp_path)
        started.append(process)
        return process
    yield start
    for process in started:
        process.stop(signal.SIGKILL)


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
    processes('stability_monitor')
    assert spin(observer, lambda: converged_at(observer, 0.2618))
    assert observer.status['consistent'] == 'true'
    assert observer.status['theorem_holds'] == 'true'
    assert observer.level == 0  # OK


def test_stable_paper_case_converges(observer, config_dir, tmp_path):
    result = run_case(observer, config_dir / 'paper_sim_stable.yaml', real_time_factor=5.0,
                      rate=200.0, timeout=RUN, log_dir=tmp_path)
    assert result['state'] == 'converged'
    assert abs(float(result['theta']) - THETA_D) < 1e-3
    assert result['consistent'] == 'true'
    assert result['exact_verdict'] == 'asymptotically_stable'
    assert result['exit_codes'] == [0, 0, 0]
    # The settling time of the linearisation's slow mode, from pi/18 to 1e-3 rad
    # (4.87 s), timed from the step input the monitor saw arrive.
    assert result['settling_from'] == 'command'
    assert 4.5 < float(result['settling_time']) < 5.2


def test_a_monitor_stalled_at_the_step_times_it_from_the_command(observer, processes, config_dir):
    # Stopped for half a second (500 samples) just as the commander starts, the
    # monitor finds every joint state queued when it resumes, the first loaded
    # ones included: the settling time is the 4.87 s of the slow mode, not less.
    params = config_dir / 'paper_sim_stable.yaml'
    processes('sim_rig', params, publish_clock=True, real_time_factor=5.0, rate=200.0)
    monitor = processes('stability_monitor', params, use_sim_time=True)
    assert spin(observer, lambda: observer.status is not None
                and observer.status['theta'] != 'nan', DISCOVERY)
    processes('commander', params, use_sim_time=True)
    assert spin(observer, lambda: observer.setpoint is not None, DISCOVERY)
    monitor.process.send_signal(signal.SIGSTOP)
    try:
        observer.spin_until(lambda: False, 0.5)
    finally:
        monitor.process.send_signal(signal.SIGCONT)
    assert spin(observer, lambda: observer.state() == 'converged')
    assert observer.status['settling_from'] == 'command'
    assert 4.5 < float(observer.status['settling_time']) < 5.2


def test_unstable_paper_case_ends_on_the_lower_limit(observer, config_dir, tmp_path):
    result = run_case(observer, config_dir / 'paper_sim_unstable.yaml', real_time_factor=10.0,
                      rate=100.0, timeout=RUN, log_dir=tmp_path)
    assert result['state'] == 'diverged'
    assert result['exact_verdict'] == 'unstable'
    assert result['consistent'] == 'true'
    assert result['resting_place'] == 'joint_limit'
    assert float(result['theta']) < -math.pi / 180  # resting on the penalty
    assert result['exit_codes'] == [0, 0, 0]


def _set_parameter(observer, node, name, value):
    client = observer.create_client(SetParameters, f'/{node}/set_parameters')
    try:
        assert spin(observer, client.service_is_ready, DISCOVERY)
        request = SetParameters.Request(parameters=[Parameter(
            name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                            double_value=value))])
        future = client.call_async(request)
        assert spin(observer, future.done, DISCOVERY)
        return future.result().results[0]
    finally:
        observer.destroy_client(client)


def test_live_theta_d_change_and_refusal(observer, processes):
    processes('sim_rig', real_time_factor=5.0, publish_clock=True, rate=200.0)
    processes('commander', use_sim_time=True, control__max_tension=15.0)
    processes('stability_monitor', use_sim_time=True)
    assert spin(observer, lambda: converged_at(observer, THETA_D))
    result = _set_parameter(observer, 'commander', 'theta_d', 0.5)
    assert result.successful, result.reason
    assert spin(observer, lambda: converged_at(observer, 0.5))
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
    assert abs(observer.theta - 0.5) < 1e-3


def test_start_up_only_parameters_are_read_only(observer, processes):
    processes('sim_rig')
    processes('commander')
    result = _set_parameter(observer, 'sim_rig', 'real_time_factor', 5.0)
    assert not result.successful and 'read-only' in result.reason
    result = _set_parameter(observer, 'commander', 'geometry.d1', 0.2)
    assert not result.successful and 'read-only' in result.reason


def test_ramp_starts_when_the_commander_joins_a_running_clock(observer, processes):
    processes('sim_rig', real_time_factor=2.0, publish_clock=True, rate=100.0)
    assert spin(observer, lambda: observer.clock is not None and observer.clock > 2.0,
                DISCOVERY)
    processes('commander', use_sim_time=True, ramp_time=10.0)  # 5 s of wall time
    assert spin(observer, lambda: observer.setpoint is not None, DISCOVERY)
    first = list(observer.setpoint)
    assert spin(observer, lambda: observer.setpoint[1] > first[1] + 1e-9, DISCOVERY)
    full = internal_force(RigGeometry(**{k.split('.')[1]: v for k, v in
                                         default_parameters().items()
                                         if k.startswith('geometry.')}), THETA_D, 7.84)
    assert first[0] < 7.84 and first[1] < full[1]
    assert spin(observer, lambda: np.allclose(observer.setpoint, full, rtol=1e-12), RUN)


def test_monitor_warns_when_nodes_disagree_on_the_rig(observer, processes, config_dir):
    processes('commander', config_dir / 'paper_sim_unstable.yaml')
    monitor = processes('stability_monitor')  # the default rig: another geometry
    assert spin(observer, lambda: 'same parameter file' in monitor.output(), RUN)
    assert observer.state() in (None, 'waiting')


def test_monitor_reports_stale_and_recovers(observer, processes):
    sim = processes('sim_rig', real_time_factor=5.0, publish_clock=True, rate=200.0)
    processes('commander', use_sim_time=True)
    processes('stability_monitor', use_sim_time=True, stale_timeout=1.0)
    assert spin(observer, lambda: converged_at(observer, THETA_D))
    assert sim.stop(signal.SIGKILL) != 0
    assert spin(observer, lambda: observer.state() == 'stale', 1.0 + DISCOVERY / 4)
    assert observer.level == 2  # ERROR
    observer.reset()
    processes('sim_rig', real_time_factor=5.0, publish_clock=True, rate=200.0)
    assert spin(observer, lambda: converged_at(observer, THETA_D))
    assert observer.status['consistent'] == 'true'


@pytest.mark.parametrize('case', PAPER_CASES)
def test_published_angle_matches_the_reference(observer, processes, paper_config, config_dir,
                                               case):
    config = paper_config(case)
    forces = internal_force(config.geometry, config.theta_d, config.control.muscle1_tension)
    processes('sim_rig', config_dir / f'{case}.yaml', publish_clock=True, real_time_factor=2.0,
              rate=500.0, initial_tensions=[float(f) for f in forces])
    assert spin(observer, lambda: observer.trajectory and observer.trajectory[-1][0] >= 10.0)
    stamps, positions = np.array([(t, p) for t, p, _, _ in observer.trajectory if t <= 10.0]).T
    reference = reference_solution(config, [(0.0, forces)], 10.0)
    assert np.max(np.abs(positions - reference(stamps))) < 1e-6
    # Gaps in what a subscriber sees are fine; the published times are sim time.
    assert np.all(np.diff(stamps) > 0)
    if case.endswith('unstable'):
        assert np.any(positions < config.dynamics.theta_min)  # contact was exercised


def test_malformed_setpoints_neither_crash_nor_move_the_rig(observer, processes):
    sim = processes('sim_rig', theta0=0.1, rate=200.0)
    publisher = observer.create_publisher(Float64MultiArray, 'tension_setpoints', 10)
    assert spin(observer, lambda: observer.joint_state is not None
                and publisher.get_subscription_count() > 0, DISCOVERY)
    bad = [Float64MultiArray(data=[1.0]), Float64MultiArray(data=[1.0, 2.0, 3.0]),
           Float64MultiArray(data=[math.nan, 1.0]), Float64MultiArray(data=[1.0, -2.0]),
           Float64MultiArray(data=[math.inf, 1.0])]
    for message in bad:
        publisher.publish(message)
    count = observer.joint_states
    assert spin(observer, lambda: observer.joint_states > count + 100, DISCOVERY)
    assert observer.theta == 0.1
    assert observer.joint_state.effort[0] == 0.0
    output = sim.output()
    assert 'dropped a setpoint on /tension_setpoints: data' in output
    # Throttled: five bad messages in a burst give one warning, not five.
    assert output.count('dropped a setpoint') < len(bad)
    # And it keeps working: a good setpoint moves the rig.
    publisher.publish(setpoint_message([7.84, 7.0]))
    assert spin(observer, lambda: observer.theta != 0.1, DISCOVERY)
    assert sim.process.poll() is None


@pytest.mark.parametrize('name', ['sim_rig', 'commander', 'stability_monitor'])
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_clean_shutdown_on_signals(observer, processes, name, sig):
    node = processes(name)
    # Wait until the node is up and talking before stopping it.
    seen = {'sim_rig': lambda: observer.joint_state is not None,
            'commander': lambda: observer.setpoint is not None,
            'stability_monitor': lambda: observer.status is not None}[name]
    assert spin(observer, seen, DISCOVERY)
    assert node.stop(sig) == 0
    assert 'Traceback' not in node.output()


@pytest.mark.parametrize('name,arguments,message', [
    ('commander', {'theta_d': 2.0}, 'theta_d: must lie inside the joint range'),
    ('commander', {'theta_d': 5.0}, 'theta_d: '),
    ('commander', {'control__max_tension': 7.5}, 'control.max_tension'),
    ('sim_rig', {'rate': 'fast'}, "rate: must be of type double (write 1.0, not 1), got 'fast'"),
    ('commander', {'publish_rate': 0.001}, 'publish_rate: must lie in [0.1, 1000] Hz, got 0.001'),
    ('sim_rig', {'geometry__b1': 0.3}, 'geometry.b1: eq:assum2'),
    ('sim_rig', {'initial_tensions': [1.0, -2.0]}, 'initial_tensions: must be 2 finite'),
    ('stability_monitor', {'tolerance': -1.0}, 'tolerance: '),
])
def test_bad_parameters_end_the_node_with_one_line(processes, name, arguments, message):
    node = processes(name, **arguments)
    assert node.process.wait(DISCOVERY) == 2
    output = node.output()
    assert message in output
    assert 'Traceback' not in output
    assert len(output.strip().splitlines()) == 1, output


def test_a_ramped_command_is_one_run(observer, processes):
    processes('sim_rig', real_time_factor=5.0, publish_clock=True, rate=200.0)
    monitor = processes('stability_monitor', use_sim_time=True)
    assert spin(observer, lambda: observer.status is not None
                and observer.status['theta'] != 'nan', DISCOVERY)
    processes('commander', use_sim_time=True, ramp_time=1.0)
    assert spin(observer, lambda: converged_at(observer, THETA_D))
    assert observer.status['consistent'] == 'true'
    assert observer.status['settling_from'] == 'command'
    # One analysis for the whole ramp (50 setpoints of one direction), not one each.
    assert monitor.output().count('theta_d = ') == 1
