"""
Parameters: the spec type and its check, the rig defaults, parameter files, RigConfig.

:class:`ParamSpec` and :func:`check_value` say what a parameter is and
takes; the rig's own specs, :data:`RIG_PARAMETERS`, are below, and every
node's are in :mod:`musculo_ros.core.node_parameters` (one spec a name).
:func:`config_from_parameters` is the single place where flat parameter
values become core objects.

With no parameter file every node runs the experiment's stable
arrangement (``config/paper_rig_stable.yaml``, table:exppara): the
defaults below are those values, and a test keeps the two equal.
"""

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
import math
import os
from typing import Any

from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import RigGeometry
from musculo_ros.core.stability import resolve_theta0
import yaml


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: name, default (its type is the parameter's type), unit, range."""

    name: str
    default: Any  # bool, int, float, str, list[float] or tuple[str, ...]: see kind
    unit: str
    description: str
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] | None = None  # the values a string parameter may take

    @property
    def kind(self) -> type:
        return type(self.default)


def _length(name: str, metres: float, description: str) -> ParamSpec:
    return ParamSpec(f'geometry.{name}', metres, 'm', description, 0.0, 10.0)


# The experiment's stable arrangement, table:exppara (kappa = 140/sqrt(2) mm).
RIG_PARAMETERS = (
    _length('L0', 0.285, 'base length L0'),
    ParamSpec('geometry.b1', 0.087, 'm', 'offset b1 of the guide pulley P11 along the base '
              '(signed; eq:assum2 needs L0 - b1 > 0)', -10.0, 10.0),
    ParamSpec('geometry.b2', 0.005, 'm', 'offset b2 of the guide pulley P21 along the base '
              '(signed; eq:assum2 needs L0 - b2 > 0)', -10.0, 10.0),
    _length('d1', 0.198, 'distance d1 of the guide pulley P11 from the base line'),
    _length('d2', 0.280, 'distance d2 of the guide pulley P21 from the base line'),
    _length('l1', 0.099, 'virtual link ell_1 carrying routing point P12'),
    _length('l2', 0.099, 'virtual link ell_2 carrying routing point P22'),
    _length('r1', 0.035, 'r1, position of the muscle-1 insertion P13 on the link'),
    _length('r2', 0.035, 'r2, position of the muscle-2 insertion P23 on the link'),
    _length('s1', 0.035, 's1, position of the muscle-1 insertion P13 on the link'),
    _length('s2', 0.035, 's2, position of the muscle-2 insertion P23 on the link'),
    ParamSpec('dynamics.inertia', 4.2e-3, 'kg m^2', 'moment of inertia I of the link',
              0.0, 100.0),
    ParamSpec('dynamics.viscosity', 0.1, 'N m s/rad', 'joint viscous friction mu (> 0)',
              0.0, 100.0),
    ParamSpec('dynamics.theta_min', -math.pi / 3.0, 'rad', 'lower joint limit theta_min',
              -math.pi, math.pi),
    ParamSpec('dynamics.theta_max', math.pi / 2.0, 'rad', 'upper joint limit theta_max',
              -math.pi, math.pi),
    ParamSpec('dynamics.penalty_epsilon', 1e-3, 'rad/(N m)',
              'penalty epsilon of eq:peq: the limit pushes back with (excess)/epsilon',
              0.0, 1.0),
    ParamSpec('control.muscle1_tension', 7.84, 'N',
              'tension F1 of muscle 1 at the target; fixes the scale k of v(theta_d)',
              0.0, 1000.0),
    ParamSpec('control.max_tension', 20.0, 'N',
              'largest tension the rig may be commanded', 0.0, 1000.0),
    ParamSpec('analysis.theta0', 0.0, 'rad',
              'theta0 of theta01 (0 = just inside its bound)', 0.0, math.pi / 4.0),
    ParamSpec('theta_d', math.pi / 12.0, 'rad', 'target joint angle theta_d',
              -math.pi, math.pi),
    ParamSpec('theta0', -5.0 * math.pi / 18.0, 'rad', 'initial joint angle theta(0)',
              -math.pi, math.pi),
    ParamSpec('omega0', 0.0, 'rad/s', 'initial joint velocity', -100.0, 100.0),
)

# Parameters a parameter file must give for the stability report: a case
# is described by all of its geometry, dynamics, control and target.
_REQUIRED_IN_FILE = tuple(
    spec.name for spec in RIG_PARAMETERS
    if spec.name.split('.')[0] in ('geometry', 'dynamics', 'control') or spec.name == 'theta_d')
_RIG_GROUPS = ('geometry', 'dynamics', 'control', 'analysis')
_THETA_D = next(spec for spec in RIG_PARAMETERS if spec.name == 'theta_d')


@dataclass(frozen=True)
class Dynamics:
    """Parameters of the penalised dynamics eq:peq, SI units."""

    inertia: float
    viscosity: float
    theta_min: float
    theta_max: float
    penalty_epsilon: float


@dataclass(frozen=True)
class Control:
    """Feed-forward control: the tension of muscle 1 at the target, the limit."""

    muscle1_tension: float
    max_tension: float


@dataclass(frozen=True)
class RigConfig:
    """A whole case: rig, dynamics, control, theory constant, target, initial state."""

    geometry: RigGeometry
    dynamics: Dynamics
    control: Control
    analysis_theta0: float | None  # None: just inside the bound of theta01
    theta_d: float
    theta0: float
    omega0: float

    def with_theta_d(self, theta_d: float) -> 'RigConfig':
        """Return the same case with another target, checked against the joint range."""
        values = self.as_parameters()
        values['theta_d'] = float(theta_d)
        return config_from_parameters(values)

    def as_parameters(self) -> dict[str, float]:
        """Flat parameter values as in a parameter file."""
        values = {f'geometry.{k}': v for k, v in self.geometry.as_dict().items()}
        values.update({f'dynamics.{k}': v for k, v in self.dynamics.__dict__.items()})
        values.update({f'control.{k}': v for k, v in self.control.__dict__.items()})
        values['analysis.theta0'] = self.analysis_theta0 or 0.0
        values.update(theta_d=self.theta_d, theta0=self.theta0, omega0=self.omega0)
        return values


def default_parameters(specs: Iterable[ParamSpec] = RIG_PARAMETERS) -> dict[str, Any]:
    return {spec.name: spec.default for spec in specs}


def range_text(spec: ParamSpec) -> str:
    """Return a spec's range as ``[minimum, maximum]``, integers in full (not 2.14748e+09)."""
    return '[' + ', '.join(str(bound) if isinstance(bound, int) else f'{bound:g}'
                           for bound in (spec.minimum, spec.maximum)) + ']'


def out_of_range_text(spec: ParamSpec) -> str:
    """Say what a value out of a spec's range must do: ``must lie in [0.1, 10] Hz``."""
    unit = '' if spec.unit == '-' else f' {spec.unit}'
    return f'must lie in {range_text(spec)}{unit}'


def check_value(spec: ParamSpec, value: Any) -> Any:
    """Check one value against its spec's type and range; return it (ints as given)."""
    if spec.kind is float:
        if isinstance(value, bool) or not isinstance(value, float):
            hint = ' (write it with a decimal point: ROS 2 will not take an integer ' \
                   'for a double parameter)' if isinstance(value, int) and \
                   not isinstance(value, bool) else ''
            raise InvalidParameter(spec.name, f'must be a floating-point number in '
                                              f'{spec.unit}, got {value!r}{hint}')
        if not math.isfinite(value):
            raise InvalidParameter(spec.name, f'must be finite, got {value}')
    elif spec.kind is list:
        if len(value) != len(spec.default) or not all(
                isinstance(x, float) and math.isfinite(x) and x >= 0.0 for x in value):
            raise InvalidParameter(spec.name, f'must be {len(spec.default)} finite, non-negative '
                                              f'numbers in {spec.unit}, got {list(value)}')
    elif spec.kind is tuple:
        if not value or not all(isinstance(x, str) and x for x in value):
            raise InvalidParameter(spec.name, f'must be a non-empty list of non-empty strings, '
                                              f'got {list(value)}')
    elif spec.kind is int and (isinstance(value, bool) or not isinstance(value, int)):
        raise InvalidParameter(spec.name, f'must be an integer in {spec.unit}, got {value!r}')
    elif not isinstance(value, spec.kind):
        raise InvalidParameter(spec.name, f'must be of type {spec.kind.__name__}, got {value!r}')
    if spec.choices is not None and value not in spec.choices:
        raise InvalidParameter(spec.name, f'must be one of {", ".join(spec.choices)}, '
                                          f'got {value!r}')
    if spec.minimum is not None and not (spec.minimum <= value <= spec.maximum):
        raise InvalidParameter(spec.name, f'{out_of_range_text(spec)}, got {value}')
    return value


def command_line_theta_d(text: str) -> list[dict[str, float]]:
    """
    Return the commander's parameters for a launch file's ``theta_d:=`` (``''``: not given).

    launch_ros passes a node's parameters in order and the last definition of
    a parameter wins, so a theta_d passed always would override the parameter
    file's: it goes in only when given on the command line. Text that is no
    number in range is refused here, naming theta_d, before any node starts.
    """
    if not text:
        return []
    try:
        value = float(text)
    except ValueError:
        raise InvalidParameter('theta_d', f'must be a number in rad, got {text!r}') from None
    return [{'theta_d': check_value(_THETA_D, value)}]


def config_from_parameters(values: Mapping[str, Any]) -> RigConfig:
    """
    Build a :class:`RigConfig` from flat parameter values; the one parser of them.

    ``values`` maps the names of RIG_PARAMETERS to values; missing names
    take their defaults. Raises :class:`InvalidParameter` naming the first
    bad parameter.
    """
    merged = default_parameters()
    merged.update({k: v for k, v in values.items() if k in merged})
    for spec in RIG_PARAMETERS:
        check_value(spec, merged[spec.name])
    geometry = RigGeometry.from_mapping(
        {name.split('.', 1)[1]: value for name, value in merged.items()
         if name.startswith('geometry.')})
    dynamics = Dynamics(**{name.split('.', 1)[1]: value for name, value in merged.items()
                           if name.startswith('dynamics.')})
    control = Control(**{name.split('.', 1)[1]: value for name, value in merged.items()
                         if name.startswith('control.')})
    for name in ('inertia', 'viscosity', 'penalty_epsilon'):
        if getattr(dynamics, name) <= 0.0:
            raise InvalidParameter(f'dynamics.{name}', 'must be positive')
    if not dynamics.theta_min < dynamics.theta_max:
        raise InvalidParameter('dynamics.theta_max', f'must exceed dynamics.theta_min '
                                                     f'({dynamics.theta_min} rad)')
    if control.muscle1_tension <= 0.0:
        raise InvalidParameter('control.muscle1_tension', 'must be a positive tension')
    if control.max_tension < control.muscle1_tension:
        raise InvalidParameter('control.max_tension',
                               f'must be at least control.muscle1_tension '
                               f'({control.muscle1_tension} N)')
    if not dynamics.theta_min < merged['theta_d'] < dynamics.theta_max:
        raise InvalidParameter('theta_d', f'must lie inside the joint range '
                                          f'({dynamics.theta_min:.6g}, {dynamics.theta_max:.6g}) '
                                          f'rad, got {merged["theta_d"]}')
    if not dynamics.theta_min <= merged['theta0'] <= dynamics.theta_max:
        raise InvalidParameter('theta0', f'must lie in the joint range [{dynamics.theta_min:.6g}, '
                                         f'{dynamics.theta_max:.6g}] rad, got {merged["theta0"]}')
    theta0_value = merged['analysis.theta0'] or None
    if theta0_value is not None:
        resolve_theta0(geometry, theta0_value)
    return RigConfig(geometry, dynamics, control, theta0_value, merged['theta_d'],
                     merged['theta0'], merged['omega0'])


def load_parameter_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """
    Read a ROS 2 parameter file into flat ``{'group.name': value}``.

    Every node section (``/**``, ``commander``, ...) is merged, the
    wildcard first. Raises :class:`InvalidParameter` for an unreadable
    file or one that is not a ROS 2 parameter file.
    """
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except OSError as error:
        raise InvalidParameter('params_file', f'cannot read {path}: {error.strerror}') from None
    except yaml.YAMLError as error:
        reason = str(error).replace('\n', ' ')
        raise InvalidParameter('params_file', f'{path} is not valid YAML: {reason}') from None
    if not isinstance(document, dict) or not document:
        raise InvalidParameter('params_file', f'{path} is not a ROS 2 parameter file '
                                              '(expected "<node>: ros__parameters: ...")')
    sections = sorted(document.items(), key=lambda item: item[0] != '/**')
    flat: dict[str, Any] = {}
    for node, section in sections:
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters'), dict):
            raise InvalidParameter('params_file', f'{path}: section {node!r} has no '
                                                  'ros__parameters mapping')
        _flatten(section['ros__parameters'], '', flat)
    return flat


def _flatten(tree: Mapping[str, Any], prefix: str, out: dict[str, Any]) -> None:
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            _flatten(value, f'{name}.', out)
        else:
            out[name] = value


def config_from_file(path: str | os.PathLike[str], theta_d: float | None = None) -> RigConfig:
    """
    Read a case from a parameter file, strictly: all rig groups must be given.

    Unknown names in the rig groups (a typo such as ``geometry.L_0``) and
    missing geometry, dynamics, control or theta_d are errors, so that a
    report never silently describes the default rig.
    """
    values = load_parameter_file(path)
    known = {spec.name for spec in RIG_PARAMETERS}
    for name in values:
        if name.split('.')[0] in _RIG_GROUPS and name not in known:
            raise InvalidParameter(name, f'unknown parameter in {path}')
    for name in _REQUIRED_IN_FILE:
        if name not in values:
            raise InvalidParameter(name, f'is missing from {path}')
    if theta_d is not None:
        values['theta_d'] = float(theta_d)
    return config_from_parameters(values)
