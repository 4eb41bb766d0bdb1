"""
The rig model: muscle paths through the routing points, moment arms, forces.

The one-link, two-muscle system of the paper's introduction and section 3.
Every function is vectorised over arrays of joint angles ``theta`` (rad);
lengths are in metres, tensions in newtons, torques in newton metres.

Segment order everywhere is ``(1,1), (1,2), (2,1), (2,2)``: segment
``(i, j)`` is the piece ``P_ij P_i(j+1)`` of muscle ``i``.
"""

from collections.abc import Mapping
from dataclasses import dataclass, fields
import math
from typing import Any, ClassVar, Literal, overload, TYPE_CHECKING

from musculo_ros.core.errors import InvalidParameter
import numpy as np
import numpy.typing as npt

# Arrays of floats (lengths, angles, tensions, torques): what every function returns.
FloatArray = npt.NDArray[np.floating[Any]]

SEGMENTS = ((1, 1), (1, 2), (2, 1), (2, 2))
# The fields of RigGeometry that are signed offsets; every other one is a length > 0.
SIGNED_FIELDS = ('b1', 'b2')

# Relative gap below which sqrt(a^2 + c^2) and |b| count as equal (eq:assum1):
# closer than this the segment length passes through zero and f'' blows up.
_ASSUM1_RELATIVE_GAP = 1e-9


@dataclass(frozen=True)
class RigGeometry:
    """
    The eleven lengths of the rig, in metres, validated on creation.

    ``l1`` and ``l2`` are the virtual links (the paper's ell_1, ell_2).
    ``b1`` and ``b2`` are offsets along the base and may be of either sign:
    the paper calls every length positive, yet its own Example 1 with
    kappa = 30 mm and L0 = 70 mm needs ``b2 = L0 - 2 sqrt(2) kappa < 0``.
    What the theory needs of them is ``L0 - b_i > 0`` (eq:assum2).
    """

    L0: float
    b1: float
    b2: float
    d1: float
    d2: float
    l1: float
    l2: float
    r1: float
    r2: float
    s1: float
    s2: float
    if TYPE_CHECKING:  # each instance's, set in __post_init__; no field of the dataclass
        _fdef_constants: ClassVar[tuple[FloatArray, FloatArray, FloatArray]]

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InvalidParameter(
                    f'geometry.{field.name}',
                    f'must be a number in metres, got {value!r}')
            if not math.isfinite(value):
                raise InvalidParameter(f'geometry.{field.name}', f'must be finite, got {value}')
            if field.name not in SIGNED_FIELDS and value <= 0.0:
                raise InvalidParameter(
                    f'geometry.{field.name}', f'must be a positive length in metres, got {value}')
        # eq:assum2: a_1j > 0 and a_2j < 0; with r_i > 0 it comes down to L0 - b_i > 0.
        for i, offset in ((1, self.b1), (2, self.b2)):
            if self.L0 - offset <= 0.0:
                raise InvalidParameter(
                    f'geometry.b{i}',
                    f'eq:assum2 needs L0 - b{i} > 0 (a_{i}1 of the wrong sign), '
                    f'got L0 - b{i} = {self.L0 - offset:.6g} m')
        a, b, c = self.coefficients()
        radius = np.hypot(a, c)
        for k, (i, j) in enumerate(SEGMENTS):
            if abs(radius[k] - abs(b[k])) <= _ASSUM1_RELATIVE_GAP * max(radius[k], abs(b[k])):
                raise InvalidParameter(
                    f'geometry.l{i}',
                    f'eq:assum1 needs sqrt(a_{i}{j}^2 + c_{i}{j}^2) != |b_{i}{j}| '
                    f'(routing point P_{i}{j + 1} would meet P_{i}{j}), '
                    f'both are {radius[k]:.6g} m')
        # The constants of fdef, computed once: the simulator evaluates the
        # model thousands of times a second, mostly on single angles.
        object.__setattr__(self, '_fdef_constants', (
            b * radius, a * a + b * b + c * c, np.mod(np.arctan2(c, a), 2.0 * math.pi)))

    @classmethod
    def from_mapping(cls, values: Mapping[str, float]) -> 'RigGeometry':
        """Build from a mapping with the keys ``L0``, ``b1``, ... ``s2``."""
        missing = [f.name for f in fields(cls) if f.name not in values]
        if missing:
            raise InvalidParameter(f'geometry.{missing[0]}', 'is missing')
        return cls(**{f.name: values[f.name] for f in fields(cls)})

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def coefficients(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return ``(a, b, c)``, each of shape (4,), of eq:defaijbijcij."""
        a = np.array([self.L0 - self.b1, self.r1, -(self.L0 - self.b2), -self.r2])
        b = np.array([-self.l1, -self.l1, -self.l2, -self.l2])
        c = np.array([self.d1, self.s1, self.d2, self.s2])
        return a, b, c

    def alphas(self) -> FloatArray:
        """Return the angles alpha_ij in [0, 2 pi) of fdef, shape (4,)."""
        return self._fdef_constants[2].copy()

    def _terms(self, theta: npt.ArrayLike
               ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Broadcast pieces of fdef: A, B, sin and cos of theta/2 + alpha."""
        big_a, big_b, alpha = self._fdef_constants
        phase = np.asarray(theta, dtype=float)[..., None] / 2.0 + alpha
        return big_a, big_b, np.sin(phase), np.cos(phase)

    def segment_lengths(self, theta: npt.ArrayLike) -> FloatArray:
        """Segment lengths q_ij(theta) = f(theta; i, j) of fdef, shape (..., 4)."""
        big_a, big_b, sin_p, _ = self._terms(theta)
        return np.sqrt(big_b + 2.0 * big_a * sin_p)

    def segment_length_slopes(self, theta: npt.ArrayLike) -> FloatArray:
        """Return dq_ij/dtheta alone, shape (..., 4)."""
        return self.segment_length_derivatives(theta, second=False)[1]

    @overload
    def segment_length_derivatives(self, theta: npt.ArrayLike, second: Literal[True] = True
                                   ) -> tuple[FloatArray, FloatArray, FloatArray]: ...

    @overload
    def segment_length_derivatives(self, theta: npt.ArrayLike, second: Literal[False]
                                   ) -> tuple[FloatArray, FloatArray, None]: ...

    def segment_length_derivatives(self, theta: npt.ArrayLike, second: bool = True
                                   ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """
        Return ``(q_ij, dq_ij/dtheta, d2q_ij/dtheta2)`` in closed form, each (..., 4).

        f' = A cos(theta/2 + alpha) / (2 f) (proof of prop:ifp) and
        f'' = -A (A sin^2 + B sin + A) / (4 f^3) (section 4), with
        A = b sqrt(a^2 + c^2) and B = a^2 + b^2 + c^2. With ``second=False``
        the second derivative is skipped (None).
        """
        big_a, big_b, sin_p, cos_p = self._terms(theta)
        f = np.sqrt(big_b + 2.0 * big_a * sin_p)
        df = big_a * cos_p / (2.0 * f)
        if not second:
            return f, df, None
        d2f = -big_a * (big_a * sin_p * sin_p + big_b * sin_p + big_a) / (4.0 * f ** 3)
        return f, df, d2f

    def muscle_lengths(self, theta: npt.ArrayLike) -> FloatArray:
        """Muscle lengths q = (q_1, q_2), q_i = q_i1 + q_i2, shape (..., 2)."""
        return _per_muscle(self.segment_lengths(theta))

    def moment_arms(self, theta: npt.ArrayLike) -> FloatArray:
        """Moment-arm vector J(theta) = dq/dtheta, shape (..., 2)."""
        return _per_muscle(self.segment_length_slopes(theta))

    def moment_arm_derivatives(self, theta: npt.ArrayLike) -> FloatArray:
        """dJ/dtheta = d2q/dtheta2, shape (..., 2)."""
        return _per_muscle(self.segment_length_derivatives(theta)[2])


def _per_muscle(per_segment: FloatArray) -> FloatArray:
    return per_segment[..., 0::2] + per_segment[..., 1::2]


def internal_force(geometry: RigGeometry, theta_d: npt.ArrayLike,
                   muscle1_tension: npt.ArrayLike) -> FloatArray:
    """
    Balanced internal force v(theta_d) = k (dq2/dtheta(theta_d), -dq1/dtheta(theta_d)).

    The paper's feed-forward input (introduction, the force F = v(theta_d)
    of meq). The free scale k is fixed by the tension of muscle 1 at the
    target, ``k = muscle1_tension / (dq2/dtheta(theta_d))``, so that
    ``v[0] == muscle1_tension``. Returns an array (F1, F2) in newtons; F2
    may be zero or negative where theta_d lies outside Theta_0 (prop:ifp):
    callers that drive muscles must check.
    """
    jac = geometry.moment_arms(theta_d)
    dq1, dq2 = jac[..., 0], jac[..., 1]
    tension1 = np.broadcast_to(np.asarray(muscle1_tension, dtype=float), dq1.shape)
    with np.errstate(divide='ignore', invalid='ignore'):
        # k dq2 written as F1 itself, so that F1 == muscle1_tension exactly.
        return np.stack([tension1, -tension1 * dq1 / dq2], axis=-1)


def joint_torque(geometry: RigGeometry, theta: npt.ArrayLike,
                 tensions: npt.ArrayLike) -> FloatArray:
    """Joint torque tau(theta) = -<J(theta), F> (introduction) in N m."""
    return -np.sum(geometry.moment_arms(theta) * np.asarray(tensions, dtype=float), axis=-1)


def potential(geometry: RigGeometry, theta: npt.ArrayLike, theta_d: npt.ArrayLike,
              tensions: npt.ArrayLike) -> FloatArray:
    """Potential P(theta) = <q(theta) - q(theta_d), F> (section 4) in joules."""
    q = geometry.muscle_lengths(theta)
    q_d = geometry.muscle_lengths(theta_d)
    return np.sum((q - q_d) * np.asarray(tensions, dtype=float), axis=-1)


def potential_slope(geometry: RigGeometry, theta: npt.ArrayLike,
                    tensions: npt.ArrayLike) -> FloatArray:
    """P'(theta) = <J(theta), F> = -tau(theta), the generalised force of meq, in N m."""
    return np.sum(geometry.moment_arms(theta) * np.asarray(tensions, dtype=float), axis=-1)


def stiffness(geometry: RigGeometry, theta: npt.ArrayLike,
              tensions: npt.ArrayLike) -> FloatArray:
    """P''(theta) = <dJ/dtheta(theta), F>, the joint stiffness in N m / rad."""
    return np.sum(
        geometry.moment_arm_derivatives(theta) * np.asarray(tensions, dtype=float), axis=-1)


def commanded_tensions(geometry: RigGeometry, theta_d: float, muscle1_tension: float,
                       max_tension: float) -> FloatArray:
    """
    v(theta_d) as a setpoint the rig may be given, or InvalidParameter('theta_d').

    Tensions must be positive (the muscles are wires: prop:ifp's
    requirement, which ifpcond guarantees on Theta_0) and at most
    ``max_tension``.
    """
    forces = internal_force(geometry, float(theta_d), muscle1_tension)
    if not tensions_positive(forces):
        raise InvalidParameter(
            'theta_d',
            f'v({theta_d:.6g}) = ({forces[0]:.4g}, {forces[1]:.4g}) N has a tension <= 0: '
            'the muscles cannot push (theta_d outside the positive-tension set, '
            'of which Theta_0 of prop:ifp is the guaranteed part)')
    if not tensions_within(forces, max_tension):
        raise InvalidParameter(
            'theta_d',
            f'v({theta_d:.6g}) = ({forces[0]:.4g}, {forces[1]:.4g}) N exceeds '
            f'control.max_tension = {max_tension:.4g} N')
    return forces


def tensions_positive(tensions: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """
    Return where both tensions (..., 2) are finite and positive: the muscles cannot push.

    The first check of :func:`commanded_tensions`, vectorised; shape (...).
    """
    tensions = np.asarray(tensions, dtype=float)
    return np.all(np.isfinite(tensions) & (tensions > 0.0), axis=-1)


def tensions_within(tensions: npt.ArrayLike, max_tension: float) -> npt.NDArray[np.bool_]:
    """Return where neither tension (..., 2) exceeds ``max_tension`` (N), shape (...)."""
    return np.all(np.asarray(tensions, dtype=float) <= max_tension, axis=-1)


# Standard gravity (m/s^2): the weights that make the rig's tensions.
STANDARD_GRAVITY = 9.80665


def hanging_mass(tension: npt.ArrayLike) -> FloatArray:
    """Return the mass (kg) whose weight is ``tension`` (N): F / g, g = 9.80665 m/s^2."""
    return np.asarray(tension, dtype=float) / STANDARD_GRAVITY
