"""``rig_view`` in process and as a process: markers, the latched URDF, the rate, staleness."""

import math
import signal
import time

from conftest import DEADLINE, wait_until
from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.rig_description import rig_urdf
from musculo_ros.core.rig_scene import MUSCLES, STALE_COLOUR
from musculo_ros.nodes import topics
from musculo_ros.nodes.rig_view import (MARKERS_QOS, RIG_MARKERS, RigView, ROBOT_DESCRIPTION,
                                        ROBOT_DESCRIPTION_QOS)
from musculo_ros.tools.closed_loop import NodeProcess, ros_arguments
import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

VIEW_RATE = 30.0


class Viewer:
    """A probe that feeds a rig_view in process and keeps the MarkerArrays it sends."""

    def __init__(self, in_process, **parameters):
        self.harness = in_process
        self.view = in_process.node(RigView, **parameters)
        probe = in_process.probe()
        self.arrays = []
        probe.create_subscription(MarkerArray, RIG_MARKERS, self.arrays.append, MARKERS_QOS)
        self.joint_states = topics.publisher(probe, topics.JOINT_STATES)
        self.setpoints = topics.publisher(probe, topics.TENSION_SETPOINTS)
        self.theta_d = topics.publisher(probe, topics.THETA_D)
        self.diagnostics = topics.publisher(probe, topics.DIAGNOSTICS)
        self.markers_seen = lambda: self.view._markers.get_subscription_count() > 0
        assert in_process.spin_until(lambda: self.joint_states.get_subscription_count() > 0
                                     and self.setpoints.get_subscription_count() > 0
                                     and self.theta_d.get_subscription_count() > 0
                                     and self.diagnostics.get_subscription_count() > 0
                                     and self.markers_seen())

    def joint_state(self, t, theta):
        self.joint_states.publish(topics.joint_state_message(t, 'joint1', theta, 0.0))

    def spin_until(self, predicate):
        return self.harness.spin_until(predicate)


def _markers(array, namespace, id_):
    return [m for m in array.markers if (m.ns, m.id) == (namespace, id_)]


def _text(array):
    (text,) = _markers(array, 'text', 0)
    return text.text


def _stamp(marker):
    return marker.header.stamp.sec + 1e-9 * marker.header.stamp.nanosec


def test_the_muscles_are_drawn_as_the_model_has_them_at_the_theta_sent(in_process):
    viewer = Viewer(in_process)
    geometry = config_from_parameters({}).geometry
    for k, theta in enumerate(np.linspace(-0.9, 1.4, 5)):
        viewer.joint_state(0.01 * k, theta)
        assert viewer.spin_until(lambda: viewer.arrays and f'{theta:+.4f} rad'
                                 in _text(viewer.arrays[-1]))
        array = viewer.arrays[-1]
        drawn = []
        for namespace, id_ in MUSCLES:
            (strip,) = _markers(array, namespace, id_)
            assert strip.type == Marker.LINE_STRIP and strip.header.frame_id == 'rig_base'
            points = np.array([[p.x, p.y, p.z] for p in strip.points])
            drawn += list(np.linalg.norm(np.diff(points, axis=0), axis=1))
        np.testing.assert_allclose(drawn, geometry.segment_lengths(theta), rtol=0.0, atol=1e-12)


def test_the_first_array_clears_old_markers_and_ids_stay_the_same(in_process):
    viewer = Viewer(in_process)
    viewer.theta_d.publish(topics.theta_d_message(0.2618))
    viewer.setpoints.publish(topics.setpoint_message((7.84, 5.0)))
    for k in range(3):
        viewer.joint_state(0.01 * k, 0.1 * k)
        count = len(viewer.arrays)
        assert viewer.spin_until(lambda: len(viewer.arrays) > count)
    first, *later = viewer.arrays
    assert first.markers[0].action == Marker.DELETEALL
    keys = [tuple((m.ns, m.id) for m in array.markers if m.action != Marker.DELETEALL)
            for array in viewer.arrays]
    assert all(key == keys[0] for key in keys)
    assert all(m.action != Marker.DELETEALL for array in later for m in array.markers)


def test_the_marker_rate_stays_at_most_view_rate_under_1_khz_joint_states(in_process):
    viewer = Viewer(in_process, view_rate=VIEW_RATE)
    # Joint states 1 ms apart in their stamps, ten at a time and as fast as the
    # probe can send them, until the view has sent a good number of arrays.
    sent, deadline = 0, time.monotonic() + DEADLINE
    began = time.monotonic()
    while len(viewer.arrays) < 12 and time.monotonic() < deadline:
        for _ in range(10):
            viewer.joint_state(1e-3 * sent, 0.3 * math.sin(1e-3 * sent))
            sent += 1
        in_process.executor.spin_once(timeout_sec=0.001)
    assert len(viewer.arrays) >= 12
    assert viewer.spin_until(lambda: viewer.view.published == len(viewer.arrays))
    took = time.monotonic() - began
    # The view draws only at the ticks of its view_rate timer on the steady clock:
    # at most one array a tick, counted here over the wall time it took.
    assert len(viewer.arrays) <= math.floor(took * VIEW_RATE) + 1
    # Each stamped on the node's own clock, in the order sent.
    stamps = [_stamp(array.markers[-1]) for array in viewer.arrays]
    assert np.all(np.diff(stamps) > 0.0)
    assert sent > 10 * len(viewer.arrays), 'the joint states did not outpace the view'


def test_joint_states_from_an_rclpy_publisher_are_read_from_their_bytes(in_process):
    # The view takes them serialized (core/joint_state_bytes): all but the first of a
    # steady stream should cost no deserialization.
    viewer = Viewer(in_process)
    for k in range(100):
        viewer.joint_state(1e-3 * k, 0.3 + 1e-3 * k)
    assert viewer.spin_until(lambda: viewer.arrays and '+0.3990 rad' in _text(viewer.arrays[-1]))
    reader = viewer.view._joint_states
    assert reader.read_from_bytes + reader.parsed == 100
    assert reader.read_from_bytes >= 90


def test_without_joint_states_for_stale_timeout_the_markers_turn_grey(in_process):
    viewer = Viewer(in_process, stale_timeout=0.2)
    viewer.theta_d.publish(topics.theta_d_message(0.2618))
    viewer.joint_state(0.0, 0.1)
    assert viewer.spin_until(lambda: viewer.arrays and 'stale' not in _text(viewer.arrays[-1]))
    (fresh,) = _markers(viewer.arrays[-1], *MUSCLES[0])
    assert fresh.color.r > 0.8  # muscle 1 red while the data is live
    assert viewer.spin_until(lambda: 'stale' in _text(viewer.arrays[-1]))
    stale = viewer.arrays[-1]
    assert 'stale: no joint state for 0.2 s' in _text(stale)
    for marker in stale.markers:
        for colour in [marker.color, *marker.colors]:
            # ColorRGBA holds float32.
            assert np.allclose((colour.r, colour.g, colour.b), STALE_COLOUR[:3], atol=1e-7), \
                marker.ns
    # A joint state brings the colours back.
    viewer.joint_state(1.0, 0.1)
    assert viewer.spin_until(lambda: 'stale' not in _text(viewer.arrays[-1]))


def test_the_monitor_state_from_diagnostics_is_in_the_text(in_process):
    viewer = Viewer(in_process)
    viewer.joint_state(0.0, 0.0)
    viewer.diagnostics.publish(topics.diagnostics_message(
        topics.stamp(0.0), 0, 'converging', {'state': 'converging', 'theta': '0'}))
    assert viewer.spin_until(lambda: viewer.arrays
                             and 'monitor: converging' in _text(viewer.arrays[-1]))


def test_malformed_joint_states_are_dropped_with_a_warning_and_the_view_goes_on(
        in_process, capfd):
    viewer = Viewer(in_process)
    bad = (JointState(name=['other'], position=[0.1], velocity=[0.0]),
           JointState(name=['joint1'], position=[math.nan], velocity=[0.0]))
    for message in bad:
        viewer.joint_states.publish(message)
    viewer.joint_state(0.0, 0.321)
    assert viewer.spin_until(lambda: viewer.arrays
                             and '+0.3210 rad' in _text(viewer.arrays[-1]))
    assert all('nan' not in _text(array) for array in viewer.arrays)
    output = capfd.readouterr().err
    assert "dropped a joint state: name: no joint 'joint1' in ['other']" in output
    assert output.count('dropped a joint state') < len(bad)  # throttled, as every node's


def test_a_theta_d_that_is_not_finite_is_dropped_with_a_warning(in_process, capfd):
    viewer = Viewer(in_process)
    viewer.theta_d.publish(topics.theta_d_message(math.inf))
    viewer.joint_state(0.0, 0.5)
    assert viewer.spin_until(lambda: viewer.arrays
                             and '+0.5000 rad' in _text(viewer.arrays[-1]))
    output = []

    def warned():
        output.append(capfd.readouterr().err)
        return 'dropped a message on /theta_d: data: theta_d must be finite' in ''.join(output)
    assert viewer.spin_until(warned)
    viewer.joint_state(0.01, 0.6)
    assert viewer.spin_until(lambda: '+0.6000 rad' in _text(viewer.arrays[-1]))
    assert 'theta_d = (none yet)' in _text(viewer.arrays[-1])


def test_the_robot_description_is_latched_for_a_late_subscriber(in_process):
    viewer = Viewer(in_process)
    viewer.joint_state(0.0, 0.0)
    assert viewer.spin_until(lambda: viewer.arrays)  # the view has long published it
    late = in_process.probe('late_subscriber')
    received = []
    late.create_subscription(String, ROBOT_DESCRIPTION, received.append, ROBOT_DESCRIPTION_QOS)
    assert viewer.spin_until(lambda: received)
    assert received[0].data == rig_urdf(config_from_parameters({}))


@pytest.mark.node_processes
def test_a_geometry_against_eq_assum1_ends_the_node_with_one_line(tmp_path):
    # l1 = sqrt(r1^2 + s1^2): P13 could meet P12.
    node = NodeProcess('rig_view', ros_arguments(geometry__l1=math.hypot(0.035, 0.035)),
                       log_dir=tmp_path)
    assert wait_until(lambda: node.process.poll() is not None)
    assert node.stop(signal.SIGKILL) == 2
    output = node.output().strip()
    assert output.startswith('rig_view: error: geometry.l1: eq:assum1 needs'), output
    assert len(output.splitlines()) == 1, output


@pytest.mark.node_processes
def test_with_foxglove_the_node_serves_the_view_and_still_stops_cleanly(tmp_path):
    node = NodeProcess('rig_view', ros_arguments(foxglove=True, foxglove_port=0,
                                                 foxglove_mcap=str(tmp_path / 'view.mcap')),
                       log_dir=tmp_path)
    try:
        assert wait_until(lambda: 'Foxglove view on ws://127.0.0.1:' in node.output()
                          or node.process.poll() is not None), node.output()
        assert node.process.poll() is None, node.output()
    finally:
        code = node.stop(signal.SIGINT, 30.0)
    assert code == 0, node.output()
    assert not node.hung and 'Traceback' not in node.output()
    assert (tmp_path / 'view.mcap').stat().st_size > 0  # finished by the SDK's writer


@pytest.mark.node_processes
def test_the_installed_node_draws_and_turns_stale_on_its_own_executor(in_process, tmp_path):
    # The executable spins with rclpy's EventsExecutor (node_support.run), not the
    # harness's: its subscriptions and its steady timer must work there too.
    node = NodeProcess('rig_view', ros_arguments(stale_timeout=0.3), log_dir=tmp_path)
    try:
        probe = in_process.probe()
        arrays = []
        probe.create_subscription(MarkerArray, RIG_MARKERS, arrays.append, MARKERS_QOS)
        joint_states = topics.publisher(probe, topics.JOINT_STATES)
        assert in_process.spin_until(lambda: joint_states.get_subscription_count() > 0
                                     and probe.count_publishers(f'/{RIG_MARKERS}') > 0), \
            node.output()

        def drawn():
            joint_states.publish(topics.joint_state_message(0.0, 'joint1', 0.4321, 0.0))
            return arrays and '+0.4321 rad' in _text(arrays[-1])
        assert in_process.spin_until(drawn), node.output()
        assert in_process.spin_until(lambda: 'stale' in _text(arrays[-1])), node.output()
    finally:
        assert node.stop(signal.SIGINT, 30.0) == 0, node.output()
    assert 'Traceback' not in node.output()
