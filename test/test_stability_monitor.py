"""``stability_monitor`` in process: what it publishes for what it is fed."""

import math

from conftest import Inbox
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.model import commanded_tensions, internal_force
from musculo_ros.core.monitor_rules import status_of_session
from musculo_ros.core.vocabulary import text
from musculo_ros.nodes import topics
from musculo_ros.nodes.stability_monitor import StabilityMonitor
import pytest
from sensor_msgs.msg import JointState


class Feeder:
    """A probe that plays the rig and the commander to a monitor in process."""

    def __init__(self, in_process, **parameters):
        self.harness = in_process
        self.monitor = in_process.node(StabilityMonitor, diagnostic_rate=10.0, **parameters)
        probe = in_process.probe()
        self.statuses = Inbox(probe, topics.DIAGNOSTICS)
        self.joint_states = topics.publisher(probe, topics.JOINT_STATES)
        self.setpoints = topics.publisher(probe, topics.TENSION_SETPOINTS)
        self.theta_d = topics.publisher(probe, topics.THETA_D)
        assert in_process.spin_until(lambda: len(self.statuses) > 0
                                     and self.joint_states.get_subscription_count() > 0
                                     and self.setpoints.get_subscription_count() > 0)

    def status(self):
        """Return (level, message, values) of the newest status."""
        return topics.parse_statuses(self.statuses.last)[0]

    def values(self):
        return self.status()[2]

    def command(self, theta_d, tensions):
        self.theta_d.publish(topics.theta_d_message(theta_d))
        self.setpoints.publish(topics.setpoint_message(tensions))

    def play(self, rig, start, stop, rate=100.0):
        """Publish the rig's states at k / rate for k in [start, stop), spinning as we go."""
        for k in range(start, stop):
            t = k / rate
            theta, omega = rig.advance(t)
            self.joint_states.publish(topics.joint_state_message(t, 'joint1', theta, omega,
                                                                 rig.torque()))
            self.harness.executor.spin_once(timeout_sec=0.0)

    def spin_until_values(self, predicate):
        return self.harness.spin_until(lambda: predicate(self.values()))


def test_a_ramp_is_one_run_and_settles_from_the_command(in_process, paper_config, capfd):
    config = paper_config('paper_sim_stable')
    feeder = Feeder(in_process, **_rig_parameters(config))
    forces = internal_force(config.geometry, config.theta_d, 7.84)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    feeder.play(rig, 0, 50)
    # A ramp up over 0.5 s: ten setpoints of one direction, each applied by the
    # rig between two samples and heard by the monitor there too.
    for step in range(10):
        tensions = forces * (step + 1) / 10
        rig.set_tensions(tensions, at_time=(49.5 + 5 * step) / 100)
        feeder.command(config.theta_d, tensions)
        feeder.play(rig, 50 + 5 * step, 55 + 5 * step)
    feeder.play(rig, 100, 800)
    assert feeder.spin_until_values(lambda v: v['state'] == 'converged')
    values = feeder.values()
    assert values['run'] == f'{feeder.monitor.session}/1'
    assert values['settling_from'] == 'command'
    assert capfd.readouterr().err.count('run 1: theta_d = ') == 1


def _rig_parameters(config):
    return {name.replace('.', '__'): value for name, value in config.as_parameters().items()
            if name != 'analysis.theta0'}


def test_each_new_command_is_a_new_run(in_process, paper_config):
    config = paper_config('paper_rig_stable')
    feeder = Feeder(in_process, session='trial-7')
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    for run, theta_d in enumerate((math.pi / 12, 0.4), start=1):
        forces = internal_force(config.geometry, theta_d, 7.84)
        feeder.command(theta_d, forces)
        assert feeder.spin_until_values(lambda v, run=run: v['run'] == f'trial-7/{run}')
        rig.set_tensions(forces, at_time=rig.time)
        start = round(rig.time * 100) + 1
        feeder.play(rig, start, start + 400)
        assert feeder.spin_until_values(lambda v: v['state'] == 'converged')
        values = feeder.values()
        assert status_of_session(values, 'trial-7')
        assert float(values['theta_d']) == pytest.approx(theta_d, abs=1e-8)
        assert float(values['run_started']) >= start / 100 - 0.01


def test_nodes_on_different_parameter_files_give_an_error_status(in_process, paper_config):
    # The commander runs the simulation's unstable case; this monitor the default rig.
    other = paper_config('paper_sim_unstable')
    feeder = Feeder(in_process)
    forces = internal_force(other.geometry, other.theta_d, 7.84)

    def mismatch_reported():
        feeder.command(other.theta_d, forces)  # republished, as the commander does
        level, message, values = feeder.status()
        return level == 2 and values['parameter_mismatch'] == 'true'
    assert in_process.spin_until(mismatch_reported)
    level, message, values = feeder.status()
    assert 'same parameter file' in message
    assert values['state'] == 'waiting'


def test_malformed_joint_states_are_dropped_and_the_monitor_goes_on(in_process, paper_config,
                                                                    capfd):
    config = paper_config('paper_rig_stable')
    feeder = Feeder(in_process)
    bad = [JointState(name=['joint1']), JointState(name=['other'], position=[0.1],
                                                   velocity=[0.0]),
           JointState(name=['joint1'], position=[math.nan], velocity=[0.0])]
    for message in bad:
        feeder.joint_states.publish(message)
    rig = PenalisedRig(config.geometry, config.dynamics, 0.1, 0.0)
    feeder.play(rig, 0, 20)
    assert feeder.spin_until_values(lambda v: v['theta'] == text(0.1))
    output = capfd.readouterr().err
    assert 'dropped a joint state: position: 0 values' in output
    assert output.count('dropped a joint state') < len(bad)  # throttled


def test_a_divergence_is_logged_with_where_the_link_rests(in_process, paper_config, capfd):
    config = paper_config('paper_sim_unstable')
    feeder = Feeder(in_process, **_rig_parameters(config))
    tensions = commanded_tensions(config.geometry, config.theta_d,
                                  config.control.muscle1_tension, config.control.max_tension)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    feeder.play(rig, 0, 50)
    rig.set_tensions(tensions, at_time=0.495)
    feeder.command(config.theta_d, tensions)
    feeder.play(rig, 50, 3000)  # 30 s of the rig: it comes to rest on its lower limit
    assert feeder.spin_until_values(lambda v: v['state'] == 'diverged')
    (line,) = [line for line in capfd.readouterr().err.splitlines() if '-> diverged' in line]
    # Where it rests, said in words ('resting at elsewhere' was the bare value).
    assert line.endswith(' rad, resting at a joint limit'), line


def test_the_status_counts_the_joint_states_the_monitor_missed_at_the_step(
        in_process, paper_config):
    config = paper_config('paper_sim_stable')
    feeder = Feeder(in_process, **_rig_parameters(config))
    forces = internal_force(config.geometry, config.theta_d, 7.84)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    feeder.play(rig, 0, 50)
    rig.set_tensions(forces, at_time=0.495)
    feeder.command(config.theta_d, forces)
    # The samples of 0.50 to 0.59 s never reach the monitor (the rig still makes them).
    rig.advance(0.59)
    feeder.play(rig, 60, 800)
    assert feeder.spin_until_values(lambda v: v['state'] == 'converged')
    values = feeder.values()
    assert values['settling_from'] == 'first joint state after lost samples'
    assert values['joint_states_missed'] == '10'


def test_the_monitor_keeps_joint_states_deeper_than_the_topic(in_process):
    # Busy for seconds (a loaded machine), it still finds the samples of a step.
    monitor = in_process.node(StabilityMonitor)
    (joint_states,) = [s for s in monitor.subscriptions if s.topic_name == '/joint_states']
    assert joint_states.qos_profile.depth == topics.MONITOR_JOINT_STATE_DEPTH
    assert topics.MONITOR_JOINT_STATE_DEPTH > topics.JOINT_STATE_DEPTH
    assert joint_states.qos_profile.reliability == topics.JOINT_STATES_QOS.reliability
