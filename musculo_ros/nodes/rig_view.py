"""
``rig_view``: the rig drawn live, for RViz and Foxglove.

    ros2 run musculo_ros rig_view [--ros-args --params-file <case>.yaml -p foxglove:=true]

Subscribes to ``/joint_states``, ``/tension_setpoints``, ``/theta_d`` and
``/diagnostics`` (the monitor's status), and publishes
``visualization_msgs/MarkerArray`` on ``/rig_markers`` in frame ``rig_base``:
the muscles as line strips through their routing points, wider with more
tension, the routing points as spheres, the base, the virtual links, the
link, a translucent ghost at theta_d and a text with theta, theta_d and
the monitor's state. It draws only at the ticks of a steady timer at
``view_rate``, when something changed: at most ``view_rate`` updates a
second of the wall whatever the input rates and the node's clock; the
first one begins with ``DELETEALL``. No joint state for ``stale_timeout`` (wall clock): all grey,
and the text says stale. Malformed messages are dropped with one
throttled warning naming the field, as every node of the package does.
Joint states are not taken one callback each: the view draws only the
newest, so at each drawing it takes all that are queued (a
:class:`musculo_ros.nodes.node_support.PolledSubscription`, the wire
contract's depth of 1000) and reads them from their bytes
(:mod:`musculo_ros.core.joint_state_bytes`), each held to the wire
contract. At 1 kHz a callback for each, even on
serialized messages, cost rclpy more than all of the view's own work
(``bench/bench_rig_view.py`` measures that floor).

It also publishes the URDF of :mod:`musculo_ros.core.rig_description` on
``/robot_description`` (``std_msgs/String``, transient local, as
robot_state_publisher does) unless ``publish_description`` is false: the
launch file leaves that to robot_state_publisher, which also needs it for
the TF of the rigid parts. With ``foxglove`` the same scene goes to a
Foxglove WebSocket server (:mod:`musculo_ros.nodes.foxglove_view`), for a
machine with no ROS installation to watch it on. The scene itself is
computed in :mod:`musculo_ros.core.rig_scene`; this node only wires it up.
"""

import sys
import time

from geometry_msgs.msg import Point
from musculo_ros.core.joint_state_bytes import JointStateBytes
from musculo_ros.core.node_parameters import RIG_VIEW_PARAMETERS
from musculo_ros.core.rig_description import rig_urdf
from musculo_ros.core.rig_layout import drawn_link_length
from musculo_ros.core.rig_scene import rig_scene, RigScene, Shape
from musculo_ros.nodes import topics
from musculo_ros.nodes.node_support import declare_rig, PolledSubscription, run
from rclpy.clock import Clock, ClockType
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

# The view's own topics (the rest of the wire contract is in topics.py).
RIG_MARKERS = 'rig_markers'
ROBOT_DESCRIPTION = 'robot_description'
MARKERS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# As robot_state_publisher publishes it: latched, so RViz started later gets it.
ROBOT_DESCRIPTION_QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                                   reliability=ReliabilityPolicy.RELIABLE)

_MARKER_TYPES = {Shape.LINE_STRIP: Marker.LINE_STRIP, Shape.LINE_LIST: Marker.LINE_LIST,
                 Shape.SPHERES: Marker.SPHERE_LIST, Shape.TEXT: Marker.TEXT_VIEW_FACING}


def _set_colour(target: ColorRGBA, colour) -> None:
    target.r, target.g, target.b, target.a = (float(colour.r), float(colour.g), float(colour.b),
                                              float(colour.a))


def _fill_marker(marker: Marker, primitive, frame: str, stamp) -> None:
    """Set ``marker`` to ``primitive``, reusing its points and colours where it has as many."""
    marker.header.frame_id = frame
    marker.header.stamp = stamp
    marker.ns, marker.id = primitive.namespace, primitive.marker_id
    if not primitive.visible:
        marker.action = Marker.DELETE
        return
    marker.action = Marker.ADD
    marker.type = _MARKER_TYPES[primitive.shape]
    marker.pose.orientation.w = 1.0
    _set_colour(marker.color, primitive.colours[0])
    if primitive.shape is Shape.TEXT:
        x, y, z = primitive.points[0]
        marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = (
            float(x), float(y), float(z))
        marker.scale.z = float(primitive.size)  # a text's height
        marker.text = primitive.text
        return
    if len(marker.points) != len(primitive.points):
        marker.points = [Point() for _ in primitive.points]
    for point, (x, y, z) in zip(marker.points, primitive.points):
        point.x, point.y, point.z = float(x), float(y), float(z)
    size = float(primitive.size)
    if primitive.shape is Shape.SPHERES:
        marker.scale.x = marker.scale.y = marker.scale.z = size
    else:
        marker.scale.x = size  # a line's width
    if len(primitive.colours) > 1:
        if len(marker.colors) != len(primitive.colours):
            marker.colors = [ColorRGBA() for _ in primitive.colours]
        for target, colour in zip(marker.colors, primitive.colours):
            _set_colour(target, colour)


class MarkerRefill:
    """
    The MarkerArray of a scene, refilled in place for each scene and published at once.

    Building a dozen markers anew, with their points, is most of what a
    drawing costs; publishing copies the message, so the next fill may
    reuse it (as :class:`musculo_ros.nodes.topics.JointStateRefill` does).
    """

    def __init__(self):
        self._markers = {}
        self._clear = Marker(action=Marker.DELETEALL)

    def fill(self, scene: RigScene, stamp, delete_all: bool = False) -> MarkerArray:
        """
        Return the MarkerArray of ``scene``, every marker stamped ``stamp``.

        ``delete_all``: begin with a ``DELETEALL`` marker, which clears what
        an earlier view left in RViz before the new markers are added.
        """
        array = MarkerArray()
        if delete_all:
            self._clear.header.frame_id, self._clear.header.stamp = scene.frame, stamp
            array.markers.append(self._clear)
        for primitive in scene.primitives:
            key = (primitive.namespace, primitive.marker_id)
            marker = self._markers.get(key)
            if marker is None:  # a new Marker costs as much as filling all of them
                marker = self._markers[key] = Marker()
            _fill_marker(marker, primitive, scene.frame, stamp)
            array.markers.append(marker)
        return array


class RigView(Node):
    """Draws the rig as it moves, at most view_rate times a second."""

    executable = 'rig_view'
    # node_support.run spins it with rclpy's EventsExecutor: its timers cost less
    # than the SingleThreadedExecutor's wait-set rebuilds, view_rate times a second.
    executor_class = EventsExecutor

    def __init__(self, **options):
        # options (context, parameter_overrides, ...) are for in-process tests.
        super().__init__('rig_view', **options)
        config, values = declare_rig(self, RIG_VIEW_PARAMETERS)
        self._geometry = config.geometry
        self._max_tension = config.control.max_tension
        self._link_length = drawn_link_length(config.geometry)
        self._joint_name = values['joint_name']
        self._stale_timeout = values['stale_timeout']
        self._refill = MarkerRefill()
        self._foxglove = None
        if values['foxglove']:
            # Imported only here: the SDK starts threads of its own when loaded.
            from musculo_ros.nodes.foxglove_view import FoxgloveView
            self._foxglove = FoxgloveView(values['foxglove_host'], values['foxglove_port'],
                                          values['foxglove_mcap'])
            self.get_logger().info(f'Foxglove view on ws://{values["foxglove_host"]}:'
                                   f'{self._foxglove.port}')
        self._theta = self._theta_d = self._tensions = self._monitor_state = None
        self._last_joint_state = None  # steady-clock seconds
        self._stale = False
        self._dirty = False
        self._first = True
        self.published = 0  # MarkerArrays sent: for tests and the benchmark
        self._markers = self.create_publisher(MarkerArray, RIG_MARKERS, MARKERS_QOS)
        if values['publish_description']:
            self._description = self.create_publisher(String, ROBOT_DESCRIPTION,
                                                      ROBOT_DESCRIPTION_QOS)
            self._description.publish(String(data=rig_urdf(config,
                                                           joint_name=self._joint_name)))
        # Joint states are taken queued and serialized at each drawing (see the module):
        # at 1 kHz a callback for each costs more than the rest of the view.
        joint_state_type, joint_state_qos = topics.contract(topics.JOINT_STATES)
        self._joint_states = JointStateBytes(
            self._joint_name, lambda data: deserialize_message(data, joint_state_type),
            serialize_message)
        self._joint_state_queue = PolledSubscription(self, joint_state_type,
                                                     topics.JOINT_STATES, joint_state_qos)
        topics.subscription(self, topics.TENSION_SETPOINTS, self._on_setpoint)
        topics.subscription(self, topics.THETA_D, self._on_theta_d)
        topics.subscription(self, topics.DIAGNOSTICS, self._on_diagnostics)
        # The only drawing is at this timer's ticks: at most view_rate a second of
        # the steady clock, whatever the input rates and the node's clock (sim time
        # may run faster than the wall), and staleness shows when /clock stops with
        # the joint states.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / values['view_rate'], self._tick, clock=steady)

    # --- inputs --------------------------------------------------------------

    def _drop(self, topic, error):
        self.get_logger().warning(topics.dropped_text(topic, error),
                                  throttle_duration_sec=topics.WARN_THROTTLE)

    def _take_joint_states(self):
        # Every one queued is held to the contract; the newest accepted is drawn.
        taken = False
        for data in self._joint_state_queue.take_all():
            try:
                self._theta = self._joint_states.position(data)
            except ValueError as error:
                self._drop(topics.JOINT_STATES, error)
                continue
            taken = True
        if taken:
            self._last_joint_state = time.monotonic()
            self._stale = False
            self._dirty = True

    def _on_setpoint(self, message):
        try:
            self._tensions = topics.parse_setpoint(message)
        except ValueError as error:
            return self._drop(topics.TENSION_SETPOINTS, error)
        self._changed()

    def _on_theta_d(self, message):
        try:
            self._theta_d = topics.parse_theta_d(message)
        except ValueError as error:
            return self._drop(topics.THETA_D, error)
        self._changed()

    def _on_diagnostics(self, message):
        for _level, _text, values in topics.parse_statuses(message):
            if 'state' not in values:
                self._drop('a status on /diagnostics', f"values: no key 'state' in "
                                                       f'{topics.STATUS_NAME}')
                continue
            self._monitor_state = values['state']
            self._changed()

    # --- output --------------------------------------------------------------

    def _changed(self):
        self._dirty = True  # drawn at the next tick

    def _tick(self):
        self._take_joint_states()
        if (self._last_joint_state is not None and not self._stale
                and time.monotonic() - self._last_joint_state > self._stale_timeout):
            self._stale = True
            self._dirty = True
        if self._dirty and self._theta is not None:
            self._draw()

    def scene(self) -> RigScene:
        """Return the scene as it stands (there must have been a joint state)."""
        return rig_scene(self._geometry, self._link_length, self._max_tension, self._theta,
                         self._theta_d, self._tensions, self._monitor_state,
                         self._stale_timeout if self._stale else None)

    def _draw(self):
        scene = self.scene()
        stamp = self.get_clock().now().to_msg()
        self._markers.publish(self._refill.fill(scene, stamp, delete_all=self._first))
        if self._foxglove is not None:
            self._foxglove.log(scene, time.time_ns())
        self._first = self._dirty = False
        self.published += 1

    def destroy_node(self):
        self._joint_state_queue.destroy()
        if self._foxglove is not None:
            self._foxglove.close()
            self._foxglove = None
        return super().destroy_node()


def main(args=None):
    return run(RigView, args)


if __name__ == '__main__':
    sys.exit(main())
