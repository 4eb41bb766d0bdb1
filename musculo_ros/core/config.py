"""
Parameters: their one definition, the rig defaults, parameter files, RigConfig.

Every node and tool reads its parameters through this module: the specs
below are the single source of names, defaults, units, ranges and
descriptions (the ROS nodes turn them into ``ParameterDescriptor``s in
:mod:`musculo_ros.nodes.node_support`), and :func:`config_from_parameters` is the
single place where flat parameter values become core objects.

With no parameter file every node runs the experiment's stable
arrangement (``config/paper_rig_stable.yaml``, table:exppara): the
defaults below are those values, and a test keeps the two equal.
"""

from dataclasses import dataclass
import math

from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import RigGeometry
from musculo_ros.core.stability import resolve_theta0
import yaml


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: name, default (its type is the parameter's type), unit, range."""

    name: str
    default: object
    unit: str
    description: str
    minimum: float = None
    maximum: float = None
    choices: tuple = None  # the values a string parameter may take

    @property
    def kind(self):
        return type(self.default)


def _length(name, metres, description):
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

COMMANDER_PARAMETERS = (
    ParamSpec('control.actuation', 'weights', '-',
              'what makes the tensions: weights (the setpoints tell the experimenter the '
              'masses to hang) or actuators (the setpoints drive them)',
              choices=('weights', 'actuators')),
    ParamSpec('publish_rate', 50.0, 'Hz', 'rate at which the setpoints are republished',
              0.1, 1000.0),
    ParamSpec('ramp_time', 0.0, 's',
              "time to ramp the tensions up from zero (0 = the paper's step input)",
              0.0, 60.0),
)

SIM_RIG_PARAMETERS = (
    ParamSpec('rate', 500.0, 'Hz', 'joint state publish rate', 1.0, 10000.0),
    ParamSpec('real_time_factor', 1.0, '-',
              'simulated seconds per wall-clock second', 0.01, 1000.0),
    ParamSpec('publish_clock', False, '-',
              'publish /clock so that nodes can run on use_sim_time'),
    ParamSpec('joint_name', 'joint1', '-', 'name of the joint in sensor_msgs/JointState'),
    ParamSpec('clock_rate', 100.0, 'Hz',
              'most /clock messages per second of wall time (each carries the newest '
              'sample time; one a wake-up at most, see wake_rate)', 1.0, 1000.0),
    ParamSpec('initial_tensions', [0.0, 0.0], 'N',
              'tensions [F1, F2] applied from t = 0 until the first setpoint (default: limp)'),
    ParamSpec('encoder_output', 'joint_states', '-',
              'joint_states: publish /joint_states; can: behave as a CiA 406 encoder on the '
              'CAN bus of the can.* and encoder.* parameters instead',
              choices=('joint_states', 'can')),
    ParamSpec('hold_until_release', False, '-',
              'hold the link at theta0 until the release service is called (the '
              "experimenter's hand)"),
    ParamSpec('wake_rate', 100.0, 'Hz',
              'most wake-ups a wall second: each publishes, in one burst, every joint state '
              'due since the last (stamps stay on the grid k / rate); not on '
              'encoder_output:=can, where every frame keeps its own cycle', 1.0, 1000.0),
)

# Most joint states one wake-up of sim_rig may publish at once: half of what the
# /joint_states queue keeps (nodes.topics.JOINT_STATE_DEPTH), so that a burst
# leaves a subscriber the other half for the time it is busy elsewhere.
MAX_BURST = 500
_WAKE_RATE = next(spec for spec in SIM_RIG_PARAMETERS if spec.name == 'wake_rate')

# The CAN bus, shared by encoder_driver and by sim_rig on encoder_output:=can.
CAN_PARAMETERS = (
    ParamSpec('can.interface', 'socketcan', '-',
              'python-can interface: socketcan, pcan, kvaser, slcan, virtual, udp_multicast, ...'),
    ParamSpec('can.channel', 'can0', '-', 'python-can channel (can0, PCAN_USBBUS1, a group '
              'address for udp_multicast, ...)'),
    ParamSpec('can.bitrate', 1000000, 'bit/s',
              'bit rate, for the interfaces that set it (0: leave it as it is)', 0, 8000000),
    ParamSpec('can.options', '', '-',
              'further python-can bus arguments, "name=value" separated by commas '
              '(udp_multicast: "port=43113,hop_limit=0")'),
)

# The encoder: protocol, scaling, and what the driver watches.
ENCODER_PARAMETERS = (
    ParamSpec('encoder.protocol', 'cia406', '-',
              'cia406: a CANopen encoder (TPDO1, NMT, SDO); dbc: a frame described by a DBC '
              'file', choices=('cia406', 'dbc')),
    ParamSpec('encoder.node_id', 1, '-', 'CANopen node id of the encoder', 1, 127),
    ParamSpec('encoder.nmt_start', True, '-',
              'send NMT "start remote node" at start-up and after a reboot of the encoder'),
    ParamSpec('encoder.cyclic_period_ms', 2, 'ms',
              'cyclic timer of TPDO1 (object 0x6200) written at start-up (0: leave it)',
              0, 65535),
    ParamSpec('encoder.signed', False, '-', 'the position in TPDO1 is I32 (else U32)'),
    ParamSpec('encoder.dbc_file', '', '-', 'DBC file of the dbc protocol'),
    ParamSpec('encoder.dbc_message', 'JointEncoder', '-', 'message of the DBC file to decode'),
    ParamSpec('encoder.dbc_signal', 'position_counts', '-',
              'signal of that message holding the position in counts'),
    ParamSpec('encoder.counts_per_revolution', 16384, 'counts/rev',
              'encoder counts per revolution of the joint', 1, 2 ** 31 - 1),
    ParamSpec('encoder.direction', 1, '-',
              '+1 or -1: the sign of the joint angle per count', -1, 1),
    ParamSpec('encoder.zero_offset', 0.0, 'rad',
              'joint angle at zero counts (the zero service sets it; a multi-turn counter '
              'may need thousands of rad)', -1e9, 1e9),
    ParamSpec('encoder.zero_reference', -5.0 * math.pi / 18.0, 'rad',
              'angle the zero service gives the current position (default: the held '
              'start angle of the experiment)', -math.pi, math.pi),
    ParamSpec('encoder.range_counts', 0, 'counts',
              "the counter's wrap value, across which the angle is unwrapped (0: it never "
              'wraps)', 0, 2 ** 32),
    ParamSpec('encoder.velocity_cutoff', 50.0, 'Hz',
              'cut-off of the low-pass filter on the velocity (0: unfiltered differences)',
              0.0, 10000.0),
    ParamSpec('encoder.timeout', 0.5, 's',
              'no frame for this long is an ERROR, and no joint state goes out', 0.001, 60.0),
    ParamSpec('encoder.sdo_timeout', 1.0, 's',
              'longest wait for each SDO answer of the encoder, at start-up; a request left '
              'unanswered is sent once more (raise it behind a slow adapter)', 0.01, 10.0),
    ParamSpec('encoder.heartbeat_ms', 100, 'ms',
              'heartbeat period (0x1017) the driver writes at start-up, and that of '
              "sim_rig's simulated encoder (0: leave it, none)", 0, 65535),
)

ENCODER_DRIVER_PARAMETERS = CAN_PARAMETERS + ENCODER_PARAMETERS + (
    ParamSpec('joint_name', 'joint1', '-', 'name of the joint in sensor_msgs/JointState'),
    ParamSpec('autostart', True, '-',
              'go to active by itself (configure, activate), so that ros2 run alone works'),
    ParamSpec('diagnostic_rate', 2.0, 'Hz', 'rate of /diagnostics', 0.1, 10.0),
)

MONITOR_PARAMETERS = (
    ParamSpec('tolerance', 1e-3, 'rad', 'band |theta - theta_d| counted as converged',
              1e-9, 1.0),
    ParamSpec('settle_window', 0.5, 's',
              'time theta must stay in the band (or at rest elsewhere) to settle', 1e-3, 60.0),
    ParamSpec('effort_tolerance', 1e-6, 'N m',
              'a joint state shows a command applied when its effort is -<J, F> within this',
              0.0, 1000.0),
    ParamSpec('rest_velocity', 1e-3, 'rad/s',
              'speed below which the link counts as at rest', 0.0, 10.0),
    ParamSpec('stale_timeout', 1.0, 's',
              'wall-clock time without joint states after which the data is stale',
              0.01, 60.0),
    ParamSpec('diagnostic_rate', 2.0, 'Hz', 'rate of /diagnostics', 1.0, 10.0),
    ParamSpec('release_threshold', 0.01, 'rad',
              'a rig with no effort in its joint states is timed from the release: the '
              'first sample this far from the angle it was held at', 1e-6, 1.0),
    ParamSpec('session', '', '-',
              'name of this monitoring session, the first part of the run key of every '
              'status (empty: a random one)'),
)

RECORDER_PARAMETERS = (
    ParamSpec('output', '', '-',
              'directory of the bag to write, which must not exist (empty: '
              'rosbag2_YYYY_MM_DD-HH_MM_SS in the working directory, as ros2 bag record)'),
    ParamSpec('storage', 'mcap', '-', 'rosbag2 storage plugin', choices=('mcap', 'sqlite3')),
    ParamSpec('topics', ('/joint_states', '/tension_setpoints', '/theta_d', '/diagnostics',
                         '/clock'), '-',
              'topics to record, each once a publisher of it appears'),
    ParamSpec('discovery_period', 0.1, 's',
              'how often the ROS graph is searched for publishers of the topics', 0.01, 10.0),
    ParamSpec('diagnostic_rate', 1.0, 'Hz',
              'statuses of the recording on /diagnostics per second of wall time', 0.1, 10.0),
)

# Every parameter some node of the package declares: a name outside these
# (a typo such as thetad) is an error, wherever it is given.
ALL_PARAMETERS = (RIG_PARAMETERS + COMMANDER_PARAMETERS + SIM_RIG_PARAMETERS + MONITOR_PARAMETERS
                  + tuple(spec for spec in RECORDER_PARAMETERS if spec.name != 'diagnostic_rate')
                  + tuple(spec for spec in ENCODER_DRIVER_PARAMETERS
                          if spec.name not in ('joint_name', 'diagnostic_rate')))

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
    analysis_theta0: float  # None: just inside the bound of theta01
    theta_d: float
    theta0: float
    omega0: float

    def with_theta_d(self, theta_d):
        """Return the same case with another target, checked against the joint range."""
        values = self.as_parameters()
        values['theta_d'] = float(theta_d)
        return config_from_parameters(values)

    def as_parameters(self):
        """Flat parameter values as in a parameter file."""
        values = {f'geometry.{k}': v for k, v in self.geometry.as_dict().items()}
        values.update({f'dynamics.{k}': v for k, v in self.dynamics.__dict__.items()})
        values.update({f'control.{k}': v for k, v in self.control.__dict__.items()})
        values['analysis.theta0'] = self.analysis_theta0 or 0.0
        values.update(theta_d=self.theta_d, theta0=self.theta0, omega0=self.omega0)
        return values


def default_parameters(specs=RIG_PARAMETERS):
    return {spec.name: spec.default for spec in specs}


def range_text(spec):
    """Return a spec's range as ``[minimum, maximum]``, integers in full (not 2.14748e+09)."""
    return '[' + ', '.join(str(bound) if isinstance(bound, int) else f'{bound:g}'
                           for bound in (spec.minimum, spec.maximum)) + ']'


def check_value(spec, value):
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
        unit = '' if spec.unit == '-' else f' {spec.unit}'
        raise InvalidParameter(spec.name, f'must lie in {range_text(spec)}{unit}, got {value}')
    return value


def wake_plan(rate, real_time_factor, wake_rate):
    """
    Return ``(samples per wake-up, wake period in wall s)`` of sim_rig's timer.

    ``rate`` (Hz of simulated time) times ``real_time_factor`` is the
    number of samples due a wall second; the node wakes at most
    ``wake_rate`` times a wall second and then publishes whole bursts of
    the same number of samples, the fewest that keep to that bound (a
    sample rate below ``wake_rate``: one wake-up per sample). Raises
    :class:`InvalidParameter` naming ``wake_rate`` when a burst would
    exceed :data:`MAX_BURST`.
    """
    per_wall_second = rate * real_time_factor
    # The fewest whole samples per wake-up (1e-9: 1000 / 100 is 10, not 11).
    burst = max(1, math.ceil(per_wall_second / wake_rate - 1e-9))
    if burst > MAX_BURST:
        least = per_wall_second / MAX_BURST
        remedy = (f'use at least {least:g} Hz' if least <= _WAKE_RATE.maximum
                  else 'lower rate or real_time_factor')
        raise InvalidParameter('wake_rate', f'{wake_rate:g} Hz would publish {burst} joint states '
                                            f'a wake-up (rate x real_time_factor = '
                                            f'{per_wall_second:g} a wall second), more than '
                                            f'the {MAX_BURST} a burst may hold: {remedy}')
    return burst, burst / per_wall_second


def command_line_theta_d(text: str) -> list:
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


def config_from_parameters(values):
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


def load_parameter_file(path):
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
    flat = {}
    for node, section in sections:
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters'), dict):
            raise InvalidParameter('params_file', f'{path}: section {node!r} has no '
                                                  'ros__parameters mapping')
        _flatten(section['ros__parameters'], '', flat)
    return flat


def _flatten(tree, prefix, out):
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            _flatten(value, f'{name}.', out)
        else:
            out[name] = value


def config_from_file(path, theta_d=None):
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
