"""
The rig as a URDF: what robot_state_publisher, RViz and Foxglove draw the rigid parts from.

One source: the URDF is written here from a :class:`RigConfig`, through
:func:`musculo_ros.core.rig_layout.rig_layout` for every point, so it can
never disagree with ``q_ij``. A template in a core module rather than a
xacro file: the geometry comes through the package's one parameter parser
(:func:`musculo_ros.core.config.config_from_parameters`, which checks
eq:assum1 and eq:assum2), which a xacro file would bypass with xacro
arguments of its own; and this needs neither ROS nor xacro, so the
PyPI-only set-up and the tests write the very same file.

Frames (REP 103: x forward, y left, z up, metres, radians; REP 105 has
no mobile frames here, so ``rig_base`` is the fixed frame):

* ``rig_base``: the joint at the origin, the base along -x to
  ``(-L0, 0)``, y to muscle 1's side (as in rig_layout). Fixed children
  ``guide_pulley_1`` at P11 and ``guide_pulley_2`` at P21.
* ``joint1``: revolute about +z (theta counter-clockwise seen from +z,
  theta = 0 along +x), limits ``dynamics.theta_min``/``theta_max``;
  child ``link1`` with fixed children ``insertion_1`` (P13),
  ``insertion_2`` (P23) and ``link1_tip`` (the drawn end of L_1).
* ``virtual_joint_1`` and ``virtual_joint_2``: the virtual links ell_1,
  ell_2 of the paper, which the real rig replicates with gears ("we let
  the virtual links rotate by half of the rotation angle of Link L_1"):
  revolute about +z, ``<mimic joint="joint1" multiplier="0.5"/>``,
  the same 0.5 as the theta/2 of fdef in :mod:`musculo_ros.core.model`.
  At theta = 0 ell_1 points along +y and ell_2 along -y; their ends are
  the frames ``routing_point_1`` (P12) and ``routing_point_2`` (P22).
"""

import math
from typing import Optional

from musculo_ros.core.config import RIG_PARAMETERS, RigConfig
from musculo_ros.core.node_parameters import JOINT_NAME as JOINT_NAME_SPEC
from musculo_ros.core.rig_layout import drawn_link_length, rig_layout
import numpy as np
import numpy.typing as npt

ROBOT_NAME = 'musculo_rig'
BASE_FRAME = 'rig_base'
# The joint as the nodes name it in /joint_states (their joint_name).
JOINT_NAME = JOINT_NAME_SPEC.default
LINK_FRAME = 'link1'
# The mimic multiplier of both virtual joints: theta/2 of fdef.
VIRTUAL_LINK_MULTIPLIER = 0.5
# Frame of each point P_ij, by (muscle i, index j).
POINT_FRAMES = {(1, 1): 'guide_pulley_1', (2, 1): 'guide_pulley_2',
                (1, 2): 'routing_point_1', (2, 2): 'routing_point_2',
                (1, 3): 'insertion_1', (2, 3): 'insertion_2'}
VIRTUAL_JOINTS = ('virtual_joint_1', 'virtual_joint_2')
VIRTUAL_LINKS = ('virtual_link_1', 'virtual_link_2')
TIP_FRAME = 'link1_tip'
# Sizes of what is drawn (m): bar width, pulley and point radii.
BAR_WIDTH = 0.008
POINT_RADIUS = 0.006
# URDF needs a velocity limit on a revolute joint; nothing of the rig sets one,
# so it is the bound the package puts on any joint velocity (omega0's range).
_OMEGA = next(spec for spec in RIG_PARAMETERS if spec.name == 'omega0')
assert _OMEGA.maximum is not None
_OMEGA_MAX: float = _OMEGA.maximum
# Angles at which the largest torque the tensions can make is sought.
_EFFORT_SAMPLES = 2001


def _number(value: float) -> str:
    # repr: the shortest text that reads back as the same double.
    return repr(float(value))


def _xyz(values: npt.ArrayLike) -> str:
    return ' '.join(_number(v) for v in np.asarray(values, dtype=float))


def joint_effort_limit(config: RigConfig) -> float:
    """
    Return the largest |tau| (N m) that tensions up to ``control.max_tension`` make in range.

    max over theta of (|dq_1/dtheta| + |dq_2/dtheta|) F_max, on a grid of
    the joint range: the effort limit that URDF asks of a revolute joint.
    """
    theta = np.linspace(config.dynamics.theta_min, config.dynamics.theta_max, _EFFORT_SAMPLES)
    arms = np.abs(config.geometry.moment_arms(theta)).sum(axis=-1)
    return float(arms.max() * config.control.max_tension)


def _visual_bar(start: npt.ArrayLike, end: npt.ArrayLike, material: str) -> str:
    """Return a <visual> box from ``start`` to ``end`` (x, y) in the link's plane z = 0."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    middle = 0.5 * (start + end)
    length = float(np.hypot(*(end - start)))
    yaw = math.atan2(end[1] - start[1], end[0] - start[0])
    return (f'    <visual>\n'
            f'      <origin xyz="{_xyz((middle[0], middle[1], 0.0))}" '
            f'rpy="0.0 0.0 {_number(yaw)}"/>\n'
            f'      <geometry><box size="{_xyz((length, BAR_WIDTH, BAR_WIDTH))}"/></geometry>\n'
            f'      <material name="{material}"/>\n'
            f'    </visual>\n')


def _visual_point(material: str) -> str:
    return (f'    <visual>\n'
            f'      <geometry><sphere radius="{_number(POINT_RADIUS)}"/></geometry>\n'
            f'      <material name="{material}"/>\n'
            f'    </visual>\n')


def _fixed(name: str, parent: str, xy: npt.ArrayLike, material: str) -> str:
    """Return a link ``name`` on a fixed joint at ``xy`` of ``parent``, drawn as a point."""
    x, y = np.asarray(xy, dtype=float)
    return (f'  <link name="{name}">\n{_visual_point(material)}  </link>\n'
            f'  <joint name="{name}_joint" type="fixed">\n'
            f'    <parent link="{parent}"/>\n    <child link="{name}"/>\n'
            f'    <origin xyz="{_xyz((x, y, 0.0))}" rpy="0.0 0.0 0.0"/>\n'
            f'  </joint>\n')


def _revolute(name: str, child: str, yaw: float, lower: float, upper: float, effort: float,
              mimic: Optional[str] = None) -> str:
    # mimic: the joint this one follows, VIRTUAL_LINK_MULTIPLIER times as far.
    mimic_line = (f'    <mimic joint="{mimic}" multiplier="'
                  f'{_number(VIRTUAL_LINK_MULTIPLIER)}" offset="0.0"/>\n' if mimic else '')
    return (f'  <joint name="{name}" type="revolute">\n'
            f'    <parent link="{BASE_FRAME}"/>\n    <child link="{child}"/>\n'
            f'    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 {_number(yaw)}"/>\n'
            f'    <axis xyz="0.0 0.0 1.0"/>\n'
            f'    <limit lower="{_number(lower)}" upper="{_number(upper)}" '
            f'effort="{_number(effort)}" velocity="{_number(_OMEGA_MAX)}"/>\n'
            f'{mimic_line}'
            f'  </joint>\n')


def rig_urdf(config: RigConfig, link_length: Optional[float] = None,
             joint_name: str = JOINT_NAME) -> str:
    """
    Return the URDF (XML text) of the rig of ``config``; the frames are in the module docstring.

    ``link_length`` (m) is where ``link1_tip`` and the drawn link end;
    by default :func:`musculo_ros.core.rig_layout.drawn_link_length`
    (L_1 enters no q_ij). ``joint_name``: the revolute joint's name, as
    in ``/joint_states`` (the nodes' ``joint_name``).
    """
    geometry, dynamics = config.geometry, config.dynamics
    if link_length is None:
        link_length = drawn_link_length(geometry)
    # Every point at theta = 0, in the frame of the part that carries it.
    layout = rig_layout(geometry, 0.0)
    points = layout.routing_points
    effort = joint_effort_limit(config)
    half_min, half_max = (VIRTUAL_LINK_MULTIPLIER * dynamics.theta_min,
                          VIRTUAL_LINK_MULTIPLIER * dynamics.theta_max)
    parts = [
        '<?xml version="1.0"?>\n',
        f'<!-- Written by musculo_ros.core.rig_description from the geometry parameters:\n'
        f'     {", ".join(f"{k} = {v!r} m" for k, v in geometry.as_dict().items())}'
        f' -->\n',
        f'<robot name="{ROBOT_NAME}">\n',
        '  <material name="base"><color rgba="0.35 0.35 0.35 1.0"/></material>\n',
        '  <material name="link"><color rgba="0.1 0.1 0.1 1.0"/></material>\n',
        '  <material name="virtual_link"><color rgba="0.6 0.6 0.6 1.0"/></material>\n',
        '  <material name="muscle_1"><color rgba="0.85 0.1 0.1 1.0"/></material>\n',
        '  <material name="muscle_2"><color rgba="0.1 0.2 0.85 1.0"/></material>\n',
        f'  <link name="{BASE_FRAME}">\n',
        _visual_bar(layout.joint, layout.base_end, 'base'),
        *(_visual_bar(layout.base_feet[i], points[i, 0], 'base') for i in range(2)),
        '  </link>\n',
        _fixed(POINT_FRAMES[1, 1], BASE_FRAME, points[0, 0], 'muscle_1'),
        _fixed(POINT_FRAMES[2, 1], BASE_FRAME, points[1, 0], 'muscle_2'),
        _revolute(joint_name, LINK_FRAME, 0.0, dynamics.theta_min, dynamics.theta_max, effort),
        f'  <link name="{LINK_FRAME}">\n',
        _visual_bar((0.0, 0.0), (link_length, 0.0), 'link'),
        '  </link>\n',
        # At theta = 0 the link frame is the base's: P13, P23 as laid out there.
        _fixed(POINT_FRAMES[1, 3], LINK_FRAME, points[0, 2], 'muscle_1'),
        _fixed(POINT_FRAMES[2, 3], LINK_FRAME, points[1, 2], 'muscle_2'),
        _fixed(TIP_FRAME, LINK_FRAME, (link_length, 0.0), 'link'),
    ]
    for index, (length, point) in enumerate(((geometry.l1, points[0, 1]),
                                             (geometry.l2, points[1, 1]))):
        yaw = math.atan2(point[1], point[0])  # +pi/2 for ell_1, -pi/2 for ell_2
        parts += [
            _revolute(VIRTUAL_JOINTS[index], VIRTUAL_LINKS[index], yaw, half_min, half_max,
                      effort, mimic=joint_name),
            f'  <link name="{VIRTUAL_LINKS[index]}">\n',
            _visual_bar((0.0, 0.0), (length, 0.0), 'virtual_link'),
            '  </link>\n',
            _fixed(POINT_FRAMES[index + 1, 2], VIRTUAL_LINKS[index], (length, 0.0),
                   f'muscle_{index + 1}'),
        ]
    parts.append('</robot>\n')
    return ''.join(parts)
