"""
The live view of the rig as drawing primitives: what rig_view sends to RViz and Foxglove.

:func:`rig_scene` lays the rig out at the measured theta with
:func:`musculo_ros.core.rig_layout.rig_layout` (so every drawn muscle
segment is ``q_ij(theta)``) and returns a :class:`RigScene`: the muscles as
line strips P_i1 -> P_i2 -> P_i3 whose width grows with the tension, the
routing points as spheres, the base, the virtual links, the link, a
translucent ghost of the link at theta_d and a text with theta, theta_d
and the monitor's state. Each primitive has a fixed namespace and id, so
a viewer replaces it in place. Stale data (no joint state for
``stale_timeout``) is drawn all grey and says so.

No ROS, no Foxglove: the sinks (:mod:`musculo_ros.nodes.rig_view`,
:mod:`musculo_ros.nodes.foxglove_view`) only translate the primitives.
Points are (x, y, z) in metres in the frame ``rig_base`` of the URDF
(:mod:`musculo_ros.core.rig_description`), z = 0.
"""

from dataclasses import dataclass
import enum
import functools
from typing import NamedTuple, Optional, Sequence, Tuple

from musculo_ros.core.model import RigGeometry
from musculo_ros.core.rig_description import BASE_FRAME
from musculo_ros.core.rig_layout import rig_layout
import numpy as np
import numpy.typing as npt


class Colour(NamedTuple):
    """An RGBA colour, each part in [0, 1]."""

    r: float
    g: float
    b: float
    a: float


class Shape(enum.Enum):
    """What a primitive is drawn as (the shapes both RViz and Foxglove have)."""

    LINE_STRIP = 'line_strip'   # a polyline through the points
    LINE_LIST = 'line_list'     # a segment per pair of points
    SPHERES = 'spheres'         # a sphere at each point
    TEXT = 'text'               # the text, at the first point, facing the viewer


# Muscle 1 red and muscle 2 blue, as in the paper's figure of the rig.
MUSCLE_COLOURS = (Colour(0.85, 0.1, 0.1, 1.0), Colour(0.1, 0.2, 0.85, 1.0))
BASE_COLOUR = Colour(0.35, 0.35, 0.35, 1.0)
LINK_COLOUR = Colour(0.1, 0.1, 0.1, 1.0)
VIRTUAL_LINK_COLOUR = Colour(0.6, 0.6, 0.6, 1.0)
TEXT_COLOUR = Colour(0.1, 0.1, 0.1, 1.0)
STALE_COLOUR = Colour(0.6, 0.6, 0.6, 1.0)
# The ghost at theta_d: the link's colour, translucent.
GHOST_ALPHA = 0.3
# Line widths and sizes (m). A muscle is MUSCLE_WIDTH[0] wide with no
# tension and MUSCLE_WIDTH[1] at control.max_tension (linear between).
MUSCLE_WIDTH = (0.001, 0.006)
LINK_WIDTH = 0.008
BASE_WIDTH = 0.008
VIRTUAL_LINK_WIDTH = 0.003
POINT_DIAMETER = 0.012
TEXT_HEIGHT = 0.02

# Namespaces and ids of the primitives: stable, so that each update replaces them.
BASE = ('base', 0)
MUSCLES = (('muscles', 1), ('muscles', 2))
ROUTING_POINTS = ('routing_points', 0)
VIRTUAL_LINKS = ('virtual_links', 0)
LINK = ('link', 0)
GHOST = ('ghost', 0)
TEXT = ('text', 0)


@dataclass(frozen=True)
class Primitive:
    """
    One thing drawn: namespace and marker id, shape, points (n, 3) in m, colours, size.

    ``colours`` holds one colour for the whole primitive or one per point.
    ``size`` is the line width, the sphere diameter or the text height (m).
    ``visible`` False: the viewer removes it (the ghost before any theta_d).
    """

    namespace: str
    marker_id: int
    shape: Shape
    points: np.ndarray
    colours: Tuple[Colour, ...]
    size: float
    text: str = ''
    visible: bool = True


@dataclass(frozen=True)
class RigScene:
    """What the view shows at one moment, and the values it was made of."""

    frame: str
    theta: float
    theta_d: Optional[float]
    tensions: Optional[Tuple[float, float]]
    monitor_state: Optional[str]
    stale: bool
    primitives: Tuple[Primitive, ...]

    def primitive(self, namespace: str, marker_id: int) -> Primitive:
        """Return the primitive ``namespace``/``marker_id``."""
        return next(p for p in self.primitives
                    if (p.namespace, p.marker_id) == (namespace, marker_id))


def _xyz(points: npt.ArrayLike) -> np.ndarray:
    """Return the (x, y) points as (n, 3) with z = 0, read-only (scenes may share them)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    xyz = np.zeros((len(points), 3))
    xyz[:, :2] = points
    xyz.flags.writeable = False
    return xyz


# The parts that do not move with theta, kept for the next scene: the view draws
# thirty a second, and laying the ghost out again each time was a third of a scene.
@functools.lru_cache(maxsize=8)
def _base_points(geometry: RigGeometry) -> np.ndarray:
    layout = rig_layout(geometry, 0.0)
    pulleys = layout.routing_points[:, 0]
    return _xyz([layout.joint, layout.base_end, layout.base_feet[0], pulleys[0],
                 layout.base_feet[1], pulleys[1]])


@functools.lru_cache(maxsize=8)
def _ghost_points(geometry: RigGeometry, link_length: float, theta_d: float) -> np.ndarray:
    ghost = rig_layout(geometry, theta_d)
    return _xyz([ghost.joint, ghost.link_end(link_length)])


def muscle_width(tension: Optional[float], max_tension: float) -> float:
    """Return the drawn width (m) of a muscle at ``tension`` (N; None: not known yet)."""
    if tension is None:
        return MUSCLE_WIDTH[0]
    share = min(max(tension / max_tension, 0.0), 1.0)
    return MUSCLE_WIDTH[0] + share * (MUSCLE_WIDTH[1] - MUSCLE_WIDTH[0])


def scene_text(theta: float, theta_d: Optional[float], monitor_state: Optional[str],
               stale_for: Optional[float]) -> str:
    """Return the text of the view: theta, theta_d, the monitor's state, or stale."""
    lines = [f'theta   = {theta:+.4f} rad',
             'theta_d = ' + ('(none yet)' if theta_d is None else f'{theta_d:+.4f} rad'),
             f'monitor: {monitor_state or "(no status yet)"}']
    if stale_for is not None:
        lines.append(f'stale: no joint state for {stale_for:g} s')
    return '\n'.join(lines)


def rig_scene(geometry: RigGeometry, link_length: float, max_tension: float, theta: float,
              theta_d: Optional[float] = None, tensions: Optional[Sequence[float]] = None,
              monitor_state: Optional[str] = None,
              stale_for: Optional[float] = None) -> RigScene:
    """
    Return the :class:`RigScene` of the rig at ``theta`` (rad).

    ``theta_d`` (rad) draws the ghost, ``tensions`` (F1, F2) in N set the
    muscles' widths (scaled to ``max_tension``), ``monitor_state`` is the
    monitor's ``state`` for the text. ``stale_for`` (s), when given, marks
    the data stale: everything grey, and the text says for how long.
    """
    stale = stale_for is not None
    layout = rig_layout(geometry, float(theta))
    points = layout.routing_points  # (2 muscles, 3, 2)

    def colour(normal: Colour) -> Colour:
        return STALE_COLOUR._replace(a=normal.a) if stale else normal

    forces = None if tensions is None else (float(tensions[0]), float(tensions[1]))
    primitives = [
        Primitive(*BASE, Shape.LINE_LIST, _base_points(geometry), (colour(BASE_COLOUR),),
                  BASE_WIDTH),
    ]
    for index in range(2):
        primitives.append(Primitive(
            *MUSCLES[index], Shape.LINE_STRIP, _xyz(points[index]),
            (colour(MUSCLE_COLOURS[index]),),
            muscle_width(None if forces is None else forces[index], max_tension)))
    primitives += [
        Primitive(*ROUTING_POINTS, Shape.SPHERES, _xyz(points.reshape(6, 2)),
                  tuple(colour(MUSCLE_COLOURS[i]) for i in (0, 0, 0, 1, 1, 1)), POINT_DIAMETER),
        Primitive(*VIRTUAL_LINKS, Shape.LINE_LIST,
                  _xyz([layout.joint, points[0, 1], layout.joint, points[1, 1]]),
                  (colour(VIRTUAL_LINK_COLOUR),), VIRTUAL_LINK_WIDTH),
        Primitive(*LINK, Shape.LINE_STRIP, _xyz([layout.joint, layout.link_end(link_length)]),
                  (colour(LINK_COLOUR),), LINK_WIDTH),
    ]
    if theta_d is None:
        ghost_points, visible = _xyz([layout.joint, layout.joint]), False
    else:
        ghost_points, visible = _ghost_points(geometry, float(link_length), float(theta_d)), True
    primitives.append(Primitive(*GHOST, Shape.LINE_STRIP, ghost_points,
                                (colour(LINK_COLOUR._replace(a=GHOST_ALPHA)),), LINK_WIDTH,
                                visible=visible))
    # The text above the base's far end, clear of the link's sweep.
    corner = _xyz([layout.base_end[0], max(geometry.d1, geometry.d2) + 2.0 * TEXT_HEIGHT])
    primitives.append(Primitive(*TEXT, Shape.TEXT, corner, (colour(TEXT_COLOUR),), TEXT_HEIGHT,
                                text=scene_text(theta, theta_d, monitor_state, stale_for)))
    return RigScene(BASE_FRAME, float(theta), theta_d, forces, monitor_state, stale,
                    tuple(primitives))
