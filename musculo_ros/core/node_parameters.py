"""
Every node's parameters: one spec per name, one tuple per node.

A name that several nodes declare (``joint_name``, ``diagnostic_rate``, the
``can.*`` and ``encoder.*`` ones) has one spec, the same object in each
node's tuple, so that one ``/**`` parameter file is taken or refused alike
by every node. :data:`SPECS` is built at import and refuses a second spec
of a name. The rig's own parameters, :data:`~musculo_ros.core.config.RIG_PARAMETERS`,
live beside their one parser in :mod:`musculo_ros.core.config`, and every
node of the rig declares them as well as its tuple here (``declare_rig``).
The nodes turn the specs into ``ParameterDescriptor``s in
:mod:`musculo_ros.nodes.node_support`.
"""

from collections.abc import Iterable, Mapping
import itertools
import math
from types import MappingProxyType
from typing import Any

from musculo_ros.core.config import default_parameters, ParamSpec, RIG_PARAMETERS

# The specs that more than one node declares.
JOINT_NAME = ParamSpec('joint_name', 'joint1', '-', 'name of the joint in sensor_msgs/JointState')
DIAGNOSTIC_RATE = ParamSpec('diagnostic_rate', 2.0, 'Hz',
                            'statuses on /diagnostics per second of wall time', 0.1, 10.0)
COUNTS_PER_REVOLUTION = ParamSpec('encoder.counts_per_revolution', 16384, 'counts/rev',
                                  'encoder counts per revolution of the joint', 1, 2 ** 31 - 1)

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
    JOINT_NAME,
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
    COUNTS_PER_REVOLUTION,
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
    JOINT_NAME,
    ParamSpec('autostart', True, '-',
              'go to active by itself (configure, activate), so that ros2 run alone works'),
    DIAGNOSTIC_RATE,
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
    DIAGNOSTIC_RATE,
    ParamSpec('release_threshold', 0.01, 'rad',
              'a rig with no effort in its joint states is timed from the release: the '
              'first sample this far from the angle it was held at', 1e-6, 1.0),
    ParamSpec('session', '', '-',
              'name of this monitoring session, the first part of the run key of every '
              'status (empty: a random one)'),
    # The encoder's resolution, 2 pi / counts: how near the monitor can tell a rest.
    COUNTS_PER_REVOLUTION,
)
# The monitor's defaults by name, for the core classes that default to them
# (onset, convergence, basin, design_space): the specs above are their one home.
MONITOR_DEFAULTS: Mapping[str, Any] = MappingProxyType(default_parameters(MONITOR_PARAMETERS))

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
    DIAGNOSTIC_RATE,
)


# rig_view: the live view (markers, /robot_description, the Foxglove server); with
# the monitor's stale_timeout, the same spec.
RIG_VIEW_PARAMETERS = (
    ParamSpec('view_rate', 30.0, 'Hz',
              'most marker updates a second, whatever the joint-state rate', 0.1, 1000.0),
    ParamSpec('publish_description', True, '-',
              'publish the URDF on /robot_description (false where robot_state_publisher '
              'does)'),
    ParamSpec('foxglove', False, '-',
              'also serve the view on a Foxglove WebSocket server (no ROS needed to watch)'),
    ParamSpec('foxglove_host', '127.0.0.1', '-', 'address the Foxglove server listens on'),
    ParamSpec('foxglove_port', 8765, '-',
              "port of the Foxglove server (8765: the app's default; 0: any free port)",
              0, 65535),
    ParamSpec('foxglove_mcap', '', '-',
              'MCAP file (new) to log the Foxglove view into, for replay (empty: none)'),
    JOINT_NAME,
    next(spec for spec in MONITOR_PARAMETERS if spec.name == 'stale_timeout'),
)


def _register(*groups: Iterable[ParamSpec]) -> Mapping[str, ParamSpec]:
    """Return ``{name: spec}`` of ``groups``; raise ValueError on a second spec of a name."""
    registry: dict[str, ParamSpec] = {}
    for spec in itertools.chain(*groups):
        if registry.setdefault(spec.name, spec) is not spec:
            raise ValueError(f'{spec.name}: two specs ({registry[spec.name]} and {spec}); '
                             'a name shared by nodes must have one')
    return MappingProxyType(registry)


# Every parameter some node of the package declares: a name outside these
# (a typo such as thetad) is an error, wherever it is given.
SPECS = _register(RIG_PARAMETERS, COMMANDER_PARAMETERS, SIM_RIG_PARAMETERS, CAN_PARAMETERS,
                  ENCODER_PARAMETERS, ENCODER_DRIVER_PARAMETERS, MONITOR_PARAMETERS,
                  RECORDER_PARAMETERS, RIG_VIEW_PARAMETERS)
ALL_PARAMETERS = tuple(SPECS.values())


def specs(*names: str) -> tuple[ParamSpec, ...]:
    """Return the specs of ``names``, in that order; KeyError for a name no node declares."""
    return tuple(SPECS[name] for name in names)
