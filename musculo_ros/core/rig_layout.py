"""
Where the parts of the rig are in the plane at a joint angle theta: the figures' geometry.

The paper gives the rig (fig:target_system) only through the segment
lengths q_ij(theta) of the introduction (fdef with eq:defaijbijcij), so
the positions here are derived from those formulas, in metres:

* The joint is the origin. The base runs from it along the negative x
  axis to ``(-L0, 0)``; y points to muscle 1's side. The link leaves the
  joint at the angle theta from the +x axis (theta = 0: straight on,
  counter-clockwise positive): ``e = (cos theta, sin theta)`` along it,
  ``n = (-sin theta, cos theta)`` across it.
* q_11 is the distance of ``P11 = (-(L0 - b1), d1)`` from
  ``P12 = ell_1 u`` with ``u = (-sin(theta/2), cos(theta/2))``: the
  virtual link ell_1 stands across the base at theta = 0 and turns by
  theta/2 (the paper: "we let the virtual links rotate by half of the
  rotation angle of Link L_1").
* The link's frame is the base's mirrored in the virtual-link line:
  the reflection ``M v = 2 (v . u) u - v`` takes ``(-1, 0)`` to ``e``
  and ``(0, 1)`` to ``n``, and fixes P12. So ``P13 = r1 e + s1 n``
  (the mirror image of the base point ``(-r1, s1)``) lies at
  ``|(-r1, s1) - ell_1 u|`` from P12, which is q_12.
* Muscle 2 lies on the other side, with its virtual link opposite the
  first on one line through the joint: ``P21 = (-(L0 - b2), -d2)``,
  ``P22 = -ell_2 u``, ``P23 = r2 e - s2 n``; their distances are q_21
  and q_22 as written in the introduction (q_21's angle
  ``pi + (pi + theta)/2`` and q_22's ``(pi - theta)/2`` are this u
  turned by pi).

So ``b_i`` is measured from the far end of the base towards the joint
(the guide pulley P_i1 lies ``L0 - b_i`` from the joint, beyond the base
end where ``b_i < 0``, as in Example 1 at kappa = 30 mm), ``d_i`` off the
base line, ``r_i`` along the link and ``s_i`` across it. A test checks
that every drawn segment is ``RigGeometry.segment_lengths`` to 1e-12 m.
The link's length L_1 enters no q_ij, so it is not part of the layout:
:meth:`RigLayout.link_end` takes it as an argument. Everything is
vectorised over theta. No ROS, no matplotlib.
"""

from dataclasses import dataclass

from musculo_ros.core.model import FloatArray, RigGeometry
import numpy as np
import numpy.typing as npt

# With no link length given, the link is drawn this many times the farther
# insertion's distance r_i along it: L_1 enters no q_ij (a drawing choice,
# shared by the figures, the URDF and the live view).
LINK_LENGTH_FACTOR = 1.5


def drawn_link_length(geometry: RigGeometry) -> float:
    """Return the length (m) the link L_1 is drawn with: LINK_LENGTH_FACTOR times max r_i."""
    return LINK_LENGTH_FACTOR * max(geometry.r1, geometry.r2)


@dataclass(frozen=True)
class RigLayout:
    """
    Positions (m) of the rig at the angles ``theta``; ``...`` is theta's shape.

    ``routing_points[..., i - 1, j - 1, :]`` is P_ij (x, y): shape (..., 2, 3, 2).
    ``base_end`` and ``joint`` are fixed, shape (2,). ``link_direction`` e,
    ``link_normal`` n and ``virtual_link_direction`` u are unit vectors,
    shape (..., 2). ``base_feet[i - 1]`` is the foot of P_i1 on the base
    line, ``link_feet[..., i - 1, :]`` that of P_i3 on the link's axis
    (``r_i e``): where the pulley and insertion mounts stand.
    """

    theta: np.ndarray
    joint: np.ndarray
    base_end: np.ndarray
    link_direction: np.ndarray
    link_normal: np.ndarray
    virtual_link_direction: np.ndarray
    routing_points: np.ndarray
    base_feet: np.ndarray
    link_feet: np.ndarray

    def muscle_path(self, muscle: int) -> FloatArray:
        """Return P_i1, P_i2, P_i3 of muscle ``muscle`` (1 or 2), shape (..., 3, 2)."""
        if muscle not in (1, 2):
            raise ValueError(f'muscle must be 1 or 2, got {muscle!r}')
        return self.routing_points[..., muscle - 1, :, :]

    def segment_vectors(self) -> FloatArray:
        """Return P_i(j+1) - P_ij in the order of model.SEGMENTS, shape (..., 4, 2)."""
        points = self.routing_points
        pieces = points[..., :, 1:, :] - points[..., :, :-1, :]  # (..., 2 muscles, 2, 2)
        return pieces.reshape(pieces.shape[:-3] + (4, 2))

    def segment_lengths(self) -> FloatArray:
        """Return the drawn lengths |P_ij P_i(j+1)| in metres, shape (..., 4)."""
        vectors = self.segment_vectors()
        return np.hypot(vectors[..., 0], vectors[..., 1])

    def link_end(self, link_length: float) -> FloatArray:
        """Return the tip of a link of length ``link_length`` (m), ``L_1 e``, shape (..., 2)."""
        return float(link_length) * self.link_direction

    def virtual_link_ends(self) -> FloatArray:
        """Return P12 and P22, the ends of the virtual links ell_1, ell_2, shape (..., 2, 2)."""
        return self.routing_points[..., :, 1, :]


def rig_layout(geometry: RigGeometry, theta: npt.ArrayLike) -> RigLayout:
    """
    Lay the rig of ``geometry`` (a ``RigGeometry``) out at ``theta`` (rad, any shape).

    Returns a :class:`RigLayout`; the construction is in the module docstring.
    """
    g = geometry
    theta = np.asarray(theta, dtype=float)
    half = theta / 2.0
    virtual = np.stack([-np.sin(half), np.cos(half)], axis=-1)
    along = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    across = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
    base_feet = np.array([[-(g.L0 - g.b1), 0.0], [-(g.L0 - g.b2), 0.0]])
    pulley_1 = np.broadcast_to(np.array([-(g.L0 - g.b1), g.d1]), along.shape)
    pulley_2 = np.broadcast_to(np.array([-(g.L0 - g.b2), -g.d2]), along.shape)
    muscle_1 = np.stack([pulley_1, g.l1 * virtual, g.r1 * along + g.s1 * across], axis=-2)
    muscle_2 = np.stack([pulley_2, -g.l2 * virtual, g.r2 * along - g.s2 * across], axis=-2)
    return RigLayout(
        theta=theta, joint=np.zeros(2), base_end=np.array([-g.L0, 0.0]),
        link_direction=along, link_normal=across, virtual_link_direction=virtual,
        routing_points=np.stack([muscle_1, muscle_2], axis=-3), base_feet=base_feet,
        link_feet=np.stack([g.r1 * along, g.r2 * along], axis=-2))
