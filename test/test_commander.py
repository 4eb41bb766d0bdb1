"""``commander`` in process: its setpoints, and what may be set at run time."""

from conftest import Inbox
from musculo_ros.core.model import internal_force
from musculo_ros.nodes import topics
from musculo_ros.nodes.commander import Commander
import numpy as np
import pytest
from rclpy.parameter import Parameter


@pytest.fixture
def commander(in_process):
    node = in_process.node(Commander, publish_rate=100.0)
    probe = in_process.probe()
    node.setpoints = Inbox(probe, topics.TENSION_SETPOINTS)
    node.targets = Inbox(probe, topics.THETA_D)
    assert in_process.spin_until(lambda: len(node.setpoints) > 0 and len(node.targets) > 0)
    return node


def _last(inbox):
    return np.array(topics.parse_setpoint(inbox.last))


def test_publishes_v_theta_d_and_the_latched_target(commander, paper_config):
    config = paper_config('paper_rig_stable')
    assert np.allclose(_last(commander.setpoints),
                       internal_force(config.geometry, config.theta_d, 7.84), rtol=1e-12)
    assert topics.parse_theta_d(commander.targets.last) == config.theta_d


def test_muscle1_tension_set_live_rescales_the_setpoint(in_process, commander, paper_config):
    config = paper_config('paper_rig_stable')
    result = commander.set_parameters([Parameter('control.muscle1_tension', value=5.0)])[0]
    assert result.successful, result.reason
    expected = internal_force(config.geometry, config.theta_d, 5.0)
    assert in_process.spin_until(lambda: np.allclose(_last(commander.setpoints), expected,
                                                     rtol=1e-12))


def test_over_limit_tension_is_refused_and_the_setpoint_stays(in_process, commander):
    before = _last(commander.setpoints)
    result = commander.set_parameters([Parameter('control.max_tension', value=7.9)])[0]
    assert result.successful  # 7.9 N still covers (7.84, 7.03) N
    result = commander.set_parameters([Parameter('theta_d', value=-0.9)])[0]
    assert not result.successful
    assert 'exceeds control.max_tension' in result.reason
    count = len(commander.setpoints)
    assert in_process.spin_until(lambda: len(commander.setpoints) > count + 5)
    assert np.array_equal(_last(commander.setpoints), before)


def test_publish_rate_set_live_changes_the_timer(commander):
    result = commander.set_parameters([Parameter('publish_rate', value=20.0)])[0]
    assert result.successful, result.reason
    assert commander._timer.timer_period_ns == 50_000_000


def test_ramp_time_set_live_blends_to_the_next_target(in_process, commander, paper_config):
    config = paper_config('paper_rig_stable')
    start = _last(commander.setpoints)
    result = commander.set_parameters([Parameter('ramp_time', value=30.0),
                                       Parameter('theta_d', value=0.4)])[0]
    assert result.successful, result.reason
    target = internal_force(config.geometry, 0.4, 7.84)
    count = len(commander.setpoints)
    assert in_process.spin_until(lambda: len(commander.setpoints) > count + 3)
    # Over 30 s, the setpoints seen so far lie between the two targets: F1 is
    # the same for both (control.muscle1_tension), F2 has gone a little way.
    assert target[1] != pytest.approx(start[1])
    for message in commander.setpoints.messages[count:]:
        now = np.array(topics.parse_setpoint(message))
        assert now[0] == pytest.approx(7.84, rel=1e-12)
        # (At the start of the blend, F2 is the start to rounding.)
        assert -1e-12 <= (now[1] - start[1]) / (target[1] - start[1]) < 0.5
    # The new target went out too (another topic: it may arrive a little later).
    assert in_process.spin_until(lambda: topics.parse_theta_d(commander.targets.last) == 0.4)


def test_read_only_parameters_refuse_a_live_change(commander):
    result = commander.set_parameters([Parameter('geometry.d1', value=0.2)])[0]
    assert not result.successful and 'read-only' in result.reason


def test_the_weights_to_hang_are_logged_and_on_diagnostics(in_process, paper_config, capfd):
    node = in_process.node(Commander, publish_rate=100.0)
    statuses = []
    topics.subscription(in_process.probe(), topics.DIAGNOSTICS, lambda m: statuses.extend(
        topics.parse_statuses(m, name=topics.COMMANDER_STATUS_NAME)))
    assert in_process.spin_until(lambda: statuses)
    config = paper_config('paper_rig_stable')
    grams = 1e3 * internal_force(config.geometry, config.theta_d, 7.84) / 9.80665
    level, message, values = statuses[-1]
    assert values['actuation'] == 'weights'
    assert float(values['muscle1_mass_g']) == pytest.approx(grams[0], abs=0.05)
    assert float(values['muscle2_mass_g']) == pytest.approx(grams[1], abs=0.05)
    assert f'hang {grams[0]:.1f} g on line 1 and {grams[1]:.1f} g on line 2' in \
        capfd.readouterr().err
    node.set_parameters([Parameter('theta_d', value=0.3)])
    assert in_process.spin_until(lambda: float(statuses[-1][2]['theta_d']) == 0.3)
    moved = 1e3 * internal_force(config.geometry, 0.3, 7.84) / 9.80665
    assert float(statuses[-1][2]['muscle2_mass_g']) == pytest.approx(moved[1], abs=0.05)


def test_with_actuators_no_weights_are_asked_for(in_process, capfd):
    in_process.node(Commander, control__actuation='actuators')
    assert 'hang' not in capfd.readouterr().err
