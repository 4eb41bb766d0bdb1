"""
A design's robustness: M perturbed rigs simulated from theta(0), and how many converge.

For a design and its tensions v(theta_d), each of M rigs is the design
built with errors: the weights hung for v(theta_d) are off by up to
``mass_tolerance``, every geometry field by up to ``length_tolerance``,
I and mu by up to ``relative_tolerance`` of theirs, each independently
and uniformly distributed, from a stream seeded by (seed, design index)
so that a design's rigs do not depend on how the sweep was cut into
chunks (:class:`musculo_ros.core.design_space.Robustness` holds M, the
tolerances and the seed). The M rigs are integrated at once from the
case's theta(0), omega(0) (-5 pi/18 rad and 0 in the experiment)
(:func:`musculo_ros.core.batch.integrate_rigs`); a rig *converges* when
:func:`musculo_ros.core.basin_rules.resting_place` (the monitor's rule,
with its defaults) says it rests at its target: the stable interior
equilibrium of the perturbed rig's own tensions nearest theta_d (within
0.1 rad), where the nominal target moved to. A perturbed geometry that
RigGeometry refuses counts as not converging.
"""

from __future__ import annotations

from dataclasses import replace
import math
from typing import Any, TYPE_CHECKING

from musculo_ros.core.basin_rules import resting_place
from musculo_ros.core.batch import integrate_rigs
from musculo_ros.core.config import Dynamics, RigConfig
from musculo_ros.core.design_map import GEOMETRY_FIELDS
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import FloatArray, hanging_mass, RigGeometry, STANDARD_GRAVITY
from musculo_ros.core.stability import analyse
from musculo_ros.core.vocabulary import EquilibriumKind, RestingPlace
import numpy as np

if TYPE_CHECKING:  # design_space imports this module (a row's robustness): hints only
    from musculo_ros.core.design_space import Robustness, SweepSpec

# How far (rad) a perturbed rig's target may lie from theta_d and still be theta_d
# moved (0.1 rad, 5.7 degrees): a stable equilibrium further off is another one.
MAX_TARGET_SHIFT = 0.1
# The batch tolerances of basin_map: an end state's place is decided far above them.
ROBUSTNESS_RTOL, ROBUSTNESS_ATOL = 1e-7, 1e-9


def perturbed_rigs(config: RigConfig, tensions: FloatArray, robustness: Robustness,
                   index: int) -> tuple[list[RigGeometry | None], list[Dynamics], FloatArray]:
    """
    Return design ``index``'s M perturbed rigs: geometries (None: refused), dynamics, tensions.

    Each rig draws, in this order, 2 weight errors (kg), one error (m) per
    geometry field in RigGeometry's order, and the relative errors of I
    and mu, all independent and uniform on [-tolerance, +tolerance], from
    ``numpy.random.default_rng((seed, index))``.
    """
    rng = np.random.default_rng((robustness.seed, index))
    draws = rng.uniform(-1.0, 1.0, size=(robustness.rigs, 2 + len(GEOMETRY_FIELDS) + 2))
    masses = hanging_mass(tensions) + robustness.mass_tolerance * draws[:, :2]
    rig_tensions = np.asarray(masses * STANDARD_GRAVITY, dtype=float)
    nominal = np.array([getattr(config.geometry, name) for name in GEOMETRY_FIELDS])
    lengths = nominal + robustness.length_tolerance * draws[:, 2:2 + len(GEOMETRY_FIELDS)]
    relative = 1.0 + robustness.relative_tolerance * draws[:, -2:]
    geometries: list[RigGeometry | None] = []
    for row in lengths.tolist():
        try:
            geometries.append(RigGeometry(**dict(zip(GEOMETRY_FIELDS, row))))
        except InvalidParameter:
            geometries.append(None)
    dynamics = [replace(config.dynamics, inertia=config.dynamics.inertia * i_factor,
                        viscosity=config.dynamics.viscosity * mu_factor)
                for i_factor, mu_factor in relative.tolist()]
    return geometries, dynamics, rig_tensions


def rig_places(spec: SweepSpec, config: RigConfig, tensions: FloatArray, settings: Robustness,
               index: int) -> list[tuple[RestingPlace, float] | None]:
    """
    Simulate design ``index``'s perturbed rigs from theta(0), all at once; say where each rests.

    One entry a rig: its :func:`rest_of_rig` (place, target), or None for
    a perturbed geometry that RigGeometry refuses.
    """
    geometries, dynamics, rig_tensions = perturbed_rigs(config, tensions, settings, index)
    valid = [k for k, geometry in enumerate(geometries) if geometry is not None]
    places: list[tuple[RestingPlace, float] | None] = [None] * len(geometries)
    if not valid:
        return places
    ends = integrate_rigs([g for g in geometries if g is not None],
                          [dynamics[k] for k in valid], rig_tensions[valid],
                          config.theta0, config.omega0, settings.t_end,
                          rtol=ROBUSTNESS_RTOL, atol=ROBUSTNESS_ATOL)
    for k, theta_end, omega_end in zip(valid, ends.theta.tolist(), ends.omega.tolist()):
        places[k] = rest_of_rig(spec, config, geometries[k], dynamics[k], rig_tensions[k],
                                theta_end, omega_end)
    return places


def robustness_columns(spec: SweepSpec, config: RigConfig, tensions: FloatArray,
                       settings: Robustness, index: int) -> dict[str, Any]:
    """Return the robustness columns of design ``index`` (see :func:`rig_places`)."""
    places = rig_places(spec, config, tensions, settings, index)
    offsets = [abs(target - spec.theta_d) for place, target in filter(None, places)
               if place is RestingPlace.THETA_D]
    rigs = settings.rigs
    return {'rigs': rigs, 'invalid_rigs': places.count(None), 'converged': len(offsets),
            'p_converge': len(offsets) / rigs,
            'max_target_offset_rad': max(offsets) if offsets else math.nan}


def rest_of_rig(spec: SweepSpec, config: RigConfig, geometry: RigGeometry | None,
                dynamics: Dynamics, tensions: FloatArray, theta: float,
                omega: float) -> tuple[RestingPlace, float]:
    """
    Return where one perturbed rig's end state (theta, omega) rests, and its target (rad).

    The target is the stable interior equilibrium of the rig's tensions
    nearest theta_d, within :data:`MAX_TARGET_SHIFT` of it: where the
    nominal target moved. Without one the target stays theta_d, so that a
    rig resting on a joint limit or at a far equilibrium never converges.
    """
    assert geometry is not None
    rig = replace(config, geometry=geometry, dynamics=dynamics)
    analysis = analyse(rig, theta_d=spec.theta_d, tensions=tensions, with_stable_set=False)
    moved = [e for e in analysis.equilibria if e.kind is EquilibriumKind.INTERIOR and e.stable
             and abs(e.theta - spec.theta_d) <= MAX_TARGET_SHIFT]
    nearest = min(moved, key=lambda e: abs(e.theta - spec.theta_d), default=None)
    target = spec.theta_d if nearest is None else float(nearest.theta)
    place = resting_place(replace(analysis, theta_d=target), theta, omega, spec.tolerance,
                          spec.rest_velocity)
    return place, target
