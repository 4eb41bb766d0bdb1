"""
The rig as a MuJoCo model (MJCF), the peer simulator of ``bench/bench_mujoco.py``.

:func:`rig_mjcf` writes the one-link, two-muscle rig of the paper as an
MJCF document, from a :class:`~musculo_ros.core.model.RigGeometry` and the
dynamics of eq:peq; :func:`rig_model` compiles it (MuJoCo is imported
only there). The parts:

- **The link**: hinge ``theta`` about -z, so that a point ``(0, l)`` of a
  body turned by an angle ``phi`` is at ``l (sin phi, cos phi)``: the
  ``(sin, cos)`` of fdef. Viscous damping ``mu`` (MuJoCo's joint damping).
- **The virtual link** at theta/2: a second hinge ``phi`` on the same axis,
  tied to the first by a joint equality ``phi = theta / 2`` (polycoef
  ``0 0.5``). MuJoCo's equalities are soft: the constraint is solved with
  an impedance below 1 and a reference acceleration, so ``phi`` strays
  from theta/2 a little; bench_mujoco measures what that costs.
- **Inertia**: the paper's ``I`` is the moment of inertia about the joint
  (``dynamics.inertia``, the ``I`` of eq:peq). With ``phi = theta / 2`` the
  virtual link adds ``I_v / 4`` to it, so the link gets
  ``I - I_v / 4`` and the sum is exactly ``I``. ``I_v`` is a share of
  ``I`` (``virtual_inertia_share``) rather than a speck: a body of tiny
  inertia pulled by the tendons would make the equality stiff.
- **Routing points** as sites: ``P_i1`` on the base at ``(a_i1, c_i1)``,
  ``P_i2`` on the virtual link at ``(0, l_i)`` and ``P_i3`` on the link at
  ``(-a_i2, c_i2)`` (eq:defaijbijcij), so that the distances are fdef's
  ``q_i1`` and ``q_i2``; each muscle a spatial tendon through its three
  sites, of length ``q_i = q_i1 + q_i2``.
- **Tensions**: a motor on each tendon, gear 1, ``ctrl = -F_i`` (a positive
  actuator force lengthens a tendon; a muscle pulls).
- **Joint limits**: the penalty of eq:peq exactly, as two affine-bias
  actuators on the link joint, ``(theta_max - theta) / eps`` clamped to
  ``<= 0`` and ``(theta_min - theta) / eps`` clamped to ``>= 0`` (their
  force ranges). MuJoCo's own joint limits are a different law: a soft
  unilateral constraint whose force follows the reference acceleration
  ``-b v - k r`` mixed with the unconstrained acceleration by the impedance
  ``d``, ``a = (1 - d) a0 + d (-b v - k r)``, with damping and a force
  that depends on the rest of the dynamics, not the spring
  ``(theta - theta_max)^+ / eps`` of eq:peq.
- No gravity (the paper's model has none), no contacts.
"""

from __future__ import annotations

from collections.abc import Sequence
import math
from typing import Any, TYPE_CHECKING

from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import FloatArray, RigGeometry
import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from musculo_ros.core.config import Dynamics

# Integrators this module writes, by their MJCF names.
INTEGRATORS = ('RK4', 'implicitfast', 'Euler', 'implicit')
# The equality's impedance: MuJoCo's largest (mjMAXIMP), so that at most
# 1e-4 of the unconstrained acceleration of phi - theta/2 leaks through.
EQUALITY_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
# A force range wide enough never to clamp the penalty of eq:peq (N m).
_UNBOUNDED_TORQUE = 1e10


def _number(value: float) -> str:
    return repr(float(value))


def _point(x: float, y: float) -> str:
    return f'{_number(x)} {_number(y)} 0'


def rig_mjcf(geometry: RigGeometry, dynamics: Dynamics, timestep: float, integrator: str = 'RK4',
             virtual_inertia_share: float = 0.5, equality_timeconst: float | None = None,
             equality_solimp: Sequence[float] = EQUALITY_SOLIMP) -> str:
    """
    Return the MJCF document (a str) of the rig; see the module docstring.

    ``timestep`` in s; ``integrator`` one of :data:`INTEGRATORS`;
    ``virtual_inertia_share`` the virtual link's ``I_v`` as a share of
    ``I`` in (0, 4); ``equality_timeconst`` the time constant of the
    equality in s (default: twice the time step, MuJoCo's smallest) and
    ``equality_solimp`` its five impedance parameters (default
    :data:`EQUALITY_SOLIMP`).
    The controls are ``(-F1, -F2)``, the tensions in N, negated.
    """
    if not timestep > 0.0 or not math.isfinite(timestep):
        raise InvalidParameter('timestep', f'must be a positive time in s, got {timestep!r}')
    if integrator not in INTEGRATORS:
        raise InvalidParameter('integrator', f'must be one of {", ".join(INTEGRATORS)}, '
                                             f'got {integrator!r}')
    if not 0.0 < virtual_inertia_share < 4.0:
        raise InvalidParameter('virtual_inertia_share',
                               f'must be in (0, 4) (a share of I), got {virtual_inertia_share!r}')
    timeconst = 2.0 * timestep if equality_timeconst is None else equality_timeconst
    inertia = dynamics.inertia
    virtual_inertia = virtual_inertia_share * inertia
    link_inertia = inertia - virtual_inertia / 4.0
    a, _, c = geometry.coefficients()
    lengths = (geometry.l1, geometry.l2)
    eps = dynamics.penalty_epsilon
    solimp = ' '.join(_number(value) for value in equality_solimp)

    def body_inertial(moment: float) -> str:
        # A point mass would have no rotational inertia: the inertia is the
        # body's moment about the hinge axis z (the body frame sits on the joint).
        return (f'<inertial pos="0 0 0" mass="1" '
                f'diaginertia="{_number(moment)} {_number(moment)} {_number(moment)}"/>')

    sites_base = ''.join(
        f'<site name="P{i}1" pos="{_point(a[2 * (i - 1)], c[2 * (i - 1)])}"/>' for i in (1, 2))
    sites_virtual = ''.join(
        f'<site name="P{i}2" pos="{_point(0.0, lengths[i - 1])}"/>' for i in (1, 2))
    sites_link = ''.join(
        f'<site name="P{i}3" pos="{_point(-a[2 * i - 1], c[2 * i - 1])}"/>' for i in (1, 2))
    tendons = ''.join(
        f'<spatial name="muscle{i}"><site site="P{i}1"/><site site="P{i}2"/>'
        f'<site site="P{i}3"/></spatial>' for i in (1, 2))
    return f"""<mujoco model="musculo_ros_rig">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_number(timestep)}" integrator="{integrator}" gravity="0 0 0">
    <flag contact="disable"/>
  </option>
  <worldbody>
    {sites_base}
    <body name="virtual_link">
      {body_inertial(virtual_inertia)}
      <joint name="phi" type="hinge" axis="0 0 -1"/>
      {sites_virtual}
    </body>
    <body name="link">
      {body_inertial(link_inertia)}
      <joint name="theta" type="hinge" axis="0 0 -1" damping="{_number(dynamics.viscosity)}"/>
      {sites_link}
    </body>
  </worldbody>
  <equality>
    <joint joint1="phi" joint2="theta" polycoef="0 0.5 0 0 0"
           solref="{_number(timeconst)} 1" solimp="{solimp}"/>
  </equality>
  <tendon>
    {tendons}
  </tendon>
  <actuator>
    <motor name="tension1" tendon="muscle1" gear="1"/>
    <motor name="tension2" tendon="muscle2" gear="1"/>
    <general name="limit_max" joint="theta" gainprm="0" biastype="affine"
             biasprm="{_number(dynamics.theta_max / eps)} {_number(-1.0 / eps)} 0"
             forcerange="{_number(-_UNBOUNDED_TORQUE)} 0"/>
    <general name="limit_min" joint="theta" gainprm="0" biastype="affine"
             biasprm="{_number(dynamics.theta_min / eps)} {_number(-1.0 / eps)} 0"
             forcerange="0 {_number(_UNBOUNDED_TORQUE)}"/>
  </actuator>
</mujoco>
"""


def rig_model(geometry: RigGeometry, dynamics: Dynamics, timestep: float,
              integrator: str = 'RK4', **options: Any) -> Any:
    """Return the compiled ``mujoco.MjModel`` of :func:`rig_mjcf` (same arguments)."""
    import mujoco  # only here: the rest of the package does without MuJoCo
    return mujoco.MjModel.from_xml_string(
        rig_mjcf(geometry, dynamics, timestep, integrator, **options))


def controls(tensions: npt.ArrayLike) -> FloatArray:
    """Return the actuator controls for tensions ``(F1, F2)`` in N: ``(-F1, -F2, 0, 0)``."""
    tensions = np.asarray(tensions, dtype=float)
    return np.concatenate([-tensions, np.zeros(tensions.shape[:-1] + (2,))], axis=-1)


def joint_positions(theta: npt.ArrayLike) -> FloatArray:
    """Return MuJoCo's ``qpos`` ``(phi, theta)`` with the virtual link on theta/2, (..., 2)."""
    theta = np.asarray(theta, dtype=float)
    return np.stack([theta / 2.0, theta], axis=-1)


def joint_velocities(omega: npt.ArrayLike) -> FloatArray:
    """Return MuJoCo's ``qvel`` ``(phi', theta')`` on the constraint, shape (..., 2)."""
    omega = np.asarray(omega, dtype=float)
    return np.stack([omega / 2.0, omega], axis=-1)
