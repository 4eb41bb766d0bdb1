"""
The live view for Foxglove without ROS: the SDK's WebSocket server, and an MCAP file.

:class:`FoxgloveView` serves the :class:`musculo_ros.core.rig_scene.RigScene`
that rig_view draws as a ``foxglove.SceneUpdate`` on :data:`SCENE_TOPIC`
(line primitives for the base, the muscles, the virtual links, the link
and its ghost; spheres for the routing points; a text) and the values
on the JSON channels :data:`THETA_TOPIC`, :data:`THETA_D_TOPIC`,
:data:`TENSIONS_TOPIC` and :data:`MONITOR_TOPIC`, through the SDK's
own server (``foxglove.start_server``: the Foxglove WebSocket protocol,
on rig_view's ``foxglove_host`` and ``foxglove_port``, whose defaults are
what the Foxglove app connects to) and, when asked, into an MCAP file through the SDK's writer. The
protocol and the encodings are the SDK's; nothing here speaks them.
"""

from typing import Any, Dict, List, Optional

import foxglove
from foxglove.channels import SceneUpdateChannel
from foxglove.messages import (Color, LinePrimitive, LinePrimitiveLineType, Point3, Pose,
                               Quaternion, SceneEntity, SceneEntityDeletion,
                               SceneEntityDeletionType, SceneUpdate, SpherePrimitive,
                               TextPrimitive, Timestamp, Vector3)
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import SPECS
from musculo_ros.core.rig_scene import Primitive, RigScene, Shape

SCENE_TOPIC = '/rig_scene'
THETA_TOPIC = '/rig/theta'
THETA_D_TOPIC = '/rig/theta_d'
TENSIONS_TOPIC = '/rig/tensions'
MONITOR_TOPIC = '/rig/monitor'
SERVER_NAME = 'musculo_ros rig_view'

_NUMBER = {'type': 'number'}
# The JSON schemas of the value channels (SI units; null: not known yet).
SCHEMAS = {
    THETA_TOPIC: {'title': 'musculo_ros.Theta', 'type': 'object',
                  'properties': {'theta': _NUMBER}},
    THETA_D_TOPIC: {'title': 'musculo_ros.ThetaD', 'type': 'object',
                    'properties': {'theta_d': _NUMBER}},
    TENSIONS_TOPIC: {'title': 'musculo_ros.Tensions', 'type': 'object',
                     'properties': {'F1': _NUMBER, 'F2': _NUMBER}},
    MONITOR_TOPIC: {'title': 'musculo_ros.Monitor', 'type': 'object',
                    'properties': {'state': {'type': 'string'}, 'stale': {'type': 'boolean'}}},
}
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def _colour(colour) -> Color:
    return Color(r=colour.r, g=colour.g, b=colour.b, a=colour.a)


def _point(xyz) -> Point3:
    return Point3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _pose(xyz=(0.0, 0.0, 0.0)) -> Pose:
    return Pose(position=Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                orientation=_IDENTITY)


def _entity(primitive: Primitive, frame: str, timestamp: Timestamp) -> SceneEntity:
    """Return the SceneEntity ``<namespace>/<marker id>`` of one primitive."""
    spheres: List[SpherePrimitive] = []
    texts: List[TextPrimitive] = []
    lines: List[LinePrimitive] = []
    if primitive.shape is Shape.SPHERES:
        size = Vector3(x=primitive.size, y=primitive.size, z=primitive.size)
        colours = (primitive.colours * len(primitive.points) if len(primitive.colours) == 1
                   else primitive.colours)
        spheres = [SpherePrimitive(pose=_pose(point), size=size, color=_colour(colour))
                   for point, colour in zip(primitive.points, colours)]
    elif primitive.shape is Shape.TEXT:
        texts = [TextPrimitive(pose=_pose(primitive.points[0]), billboard=True,
                               font_size=primitive.size, color=_colour(primitive.colours[0]),
                               text=primitive.text)]
    else:
        kind = (LinePrimitiveLineType.LineStrip if primitive.shape is Shape.LINE_STRIP
                else LinePrimitiveLineType.LineList)
        lines = [LinePrimitive(type=kind, pose=_pose(), thickness=primitive.size,
                               points=[_point(p) for p in primitive.points],
                               color=_colour(primitive.colours[0]))]
    return SceneEntity(timestamp=timestamp, frame_id=frame,
                       id=f'{primitive.namespace}/{primitive.marker_id}',
                       spheres=spheres, texts=texts, lines=lines)


def scene_update(scene: RigScene, time_ns: int, delete_all: bool = False) -> SceneUpdate:
    """
    Return the SceneUpdate of ``scene`` at ``time_ns`` (ns since the epoch).

    A primitive that is not visible is a deletion of its entity;
    ``delete_all`` first removes every entity (the view's first update).
    """
    timestamp = Timestamp(time_ns // 1_000_000_000, time_ns % 1_000_000_000)
    deletions = []
    if delete_all:
        deletions.append(SceneEntityDeletion(timestamp=timestamp,
                                             type=SceneEntityDeletionType.All))
    entities = []
    for primitive in scene.primitives:
        if primitive.visible:
            entities.append(_entity(primitive, scene.frame, timestamp))
        else:
            deletions.append(SceneEntityDeletion(
                timestamp=timestamp, type=SceneEntityDeletionType.MatchingId,
                id=f'{primitive.namespace}/{primitive.marker_id}'))
    return SceneUpdate(deletions=deletions, entities=entities)


class FoxgloveView:
    """
    A Foxglove WebSocket server (and MCAP file) showing the rig's scenes as they come.

    ``port`` 0 takes any free port (:attr:`port` says which). ``mcap_path``
    (empty: none) is a new MCAP file that gets every scene too. Raises
    :class:`InvalidParameter` naming ``foxglove_port`` or ``foxglove_mcap``
    when the server cannot listen or the file cannot be created.
    """

    def __init__(self, host: str = SPECS['foxglove_host'].default,
                 port: int = SPECS['foxglove_port'].default, mcap_path: str = ''):
        self._context = foxglove.Context()
        self._mcap = None
        if mcap_path:
            try:
                self._mcap = foxglove.open_mcap(mcap_path, context=self._context)
            except Exception as error:  # the SDK raises its own errors (FoxgloveError)
                raise InvalidParameter('foxglove_mcap',
                                       f'cannot create {mcap_path}: {error}') from None
        try:
            self._server = foxglove.start_server(name=SERVER_NAME, host=host, port=port,
                                                 context=self._context)
        except Exception as error:
            self._close_mcap()
            raise InvalidParameter('foxglove_port', f'cannot listen on {host}:{port}: '
                                                    f'{error}') from None
        self._scene = SceneUpdateChannel(SCENE_TOPIC, context=self._context)
        self._values = {topic: foxglove.Channel(topic, schema=schema, context=self._context)
                        for topic, schema in SCHEMAS.items()}
        self._first = True
        self.scenes_sent = 0  # SceneUpdates logged to a sink: for the tests

    @property
    def port(self) -> int:
        """Return the TCP port the server listens on."""
        return self._server.port

    def log(self, scene: RigScene, time_ns: int) -> None:
        """
        Send ``scene`` and its values, stamped ``time_ns`` (ns since the epoch).

        A channel that no client subscribes to and no MCAP file takes is
        skipped, message and all: a SceneUpdate built for nobody cost about
        as much as filling the MarkerArray.
        """
        if self._scene.has_sinks():
            self._scene.log(scene_update(scene, time_ns, delete_all=self._first),
                            log_time=time_ns)
            self._first = False
            self.scenes_sent += 1
        tensions: Optional[tuple] = scene.tensions
        messages: Dict[str, Dict[str, Any]] = {
            THETA_TOPIC: {'theta': scene.theta},
            THETA_D_TOPIC: {'theta_d': scene.theta_d},
            TENSIONS_TOPIC: {'F1': None if tensions is None else tensions[0],
                             'F2': None if tensions is None else tensions[1]},
            MONITOR_TOPIC: {'state': scene.monitor_state or 'unknown', 'stale': scene.stale},
        }
        for topic, message in messages.items():
            if self._values[topic].has_sinks():
                self._values[topic].log(message, log_time=time_ns)

    def _close_mcap(self) -> None:
        if self._mcap is not None:
            self._mcap.close()
            self._mcap = None

    def close(self) -> None:
        """Stop the server and finish the MCAP file."""
        self._server.stop()
        self._close_mcap()
