"""
The thin ROS shell shared by every node: parameters and the main loop.

:func:`declare_parameters` declares the specs of :mod:`musculo_ros.core.config`
with ``ParameterDescriptor``s (description, unit, range) and
:func:`rig_config` turns the node's parameters into core objects through
the one parser, :func:`musculo_ros.core.config.config_from_parameters`.
:func:`run` is the ``main`` of every node, after ros2/demos: init, spin,
and on Ctrl-C, SIGTERM or an external shutdown destroy the node and shut
down cleanly (:mod:`musculo_ros.nodes.shutdown` says how a signal is
taken); a bad parameter, a bad parameter file or an unknown parameter
name ends the process with one line and exit status 2.
:func:`take_queued` and :class:`PolledSubscription` take what a
subscription has queued without a callback each (the recorder and
rig_view).
"""

import difflib
import re
import sys

from musculo_ros.core.config import (check_value, config_from_parameters, load_parameter_file,
                                     out_of_range_text, RIG_PARAMETERS)
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import ALL_PARAMETERS
from musculo_ros.nodes import shutdown
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
import rclpy
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.type_support import check_is_valid_msg_type

# Longest a stop request waits for the spin loop (s).
_STOP_POLL = 0.1
_TYPE_NAMES = {float: 'double', bool: 'bool', str: 'string', int: 'integer',
               list: 'double array (write [1.0, 2.0])', tuple: 'string array (write [a, b])'}
_ROS_TYPES = {float: ParameterType.PARAMETER_DOUBLE, bool: ParameterType.PARAMETER_BOOL,
              str: ParameterType.PARAMETER_STRING, int: ParameterType.PARAMETER_INTEGER,
              list: ParameterType.PARAMETER_DOUBLE_ARRAY,
              tuple: ParameterType.PARAMETER_STRING_ARRAY}
# Names every rclpy node knows without declaring them in our specs.
_ROS_NAMES = ('use_sim_time', 'start_type_description_service')
_ROS_PREFIXES = ('qos_overrides.',)


def descriptor(spec, read_only=False):
    """Return the ParameterDescriptor of a :class:`musculo_ros.core.config.ParamSpec`."""
    unit = '' if spec.unit == '-' else f' [{spec.unit}]'
    result = ParameterDescriptor(name=spec.name, type=_ROS_TYPES[spec.kind],
                                 description=f'{spec.description}{unit}', read_only=read_only)
    if spec.kind is float and spec.minimum is not None:
        result.floating_point_range = [FloatingPointRange(
            from_value=float(spec.minimum), to_value=float(spec.maximum), step=0.0)]
        result.additional_constraints = f'in [{spec.minimum:g}, {spec.maximum:g}]{unit}'
    elif spec.kind is int and spec.minimum is not None:
        result.integer_range = [IntegerRange(from_value=int(spec.minimum),
                                             to_value=int(spec.maximum), step=1)]
        result.additional_constraints = f'in [{spec.minimum}, {spec.maximum}]{unit}'
    if spec.choices is not None:
        result.additional_constraints = f'one of {", ".join(spec.choices)}'
    return result


def declare_parameters(node, specs, live=()):
    """
    Declare ``specs`` on ``node`` and return their values as ``{name: value}``.

    Only the names in ``live`` may be set at run time; the others are
    read-only, so that ``ros2 param set`` cannot pretend to change what the
    node only reads at start-up (or what every node must agree on). An
    override of the wrong type or out of range, or of a name no node of the
    package knows, raises :class:`InvalidParameter` naming it.
    """
    values = {}
    for spec in specs:
        try:
            parameter = node.declare_parameter(spec.name, spec.default,
                                               descriptor(spec, spec.name not in live))
        except InvalidParameterTypeException as error:
            found = re.search(r"to '(.*)' of type '(\w+)'", str(error))
            got = f', got {found.group(1)!r} ({found.group(2).lower()})' if found else ''
            # The one mistake worth a hint: 1 for a double (YAML and -p read it as an int).
            hint = (' (write 1.0, not 1)' if spec.kind is float and found
                    and found.group(2).lower() == 'integer' else '')
            raise InvalidParameter(spec.name, f'must be of type {_TYPE_NAMES[spec.kind]}'
                                              f'{got}{hint}') from None
        except InvalidParameterValueException as error:
            found = re.search(r'Invalid parameter value \((.*)\) for parameter', str(error))
            got = f', got {found.group(1)}' if found else ''
            raise InvalidParameter(spec.name, f'{out_of_range_text(spec)}{got}') from None
        except ParameterException as error:
            raise InvalidParameter(spec.name, str(error)) from None
        if parameter.type_ == Parameter.Type.NOT_SET:
            # rcl gives an empty list (-p name:=[], `name: []` in a file) no
            # type, so the declaration holds no value: refuse it as given.
            if spec.kind not in (list, tuple):
                raise InvalidParameter(spec.name, f'must be of type {_TYPE_NAMES[spec.kind]}, '
                                                  f'got []')
            values[spec.name] = spec.kind()  # check_value says what the array must hold
        else:
            values[spec.name] = (spec.kind(parameter.value) if spec.kind in (list, tuple)
                                 else parameter.value)
    for spec in specs:
        check_value(spec, values[spec.name])
    check_known_parameters(node)
    return values


def declare_rig(node, specs=(), live=()):
    """Declare the rig parameters and ``specs``; return ``(RigConfig, {name: value})``."""
    values = declare_parameters(node, RIG_PARAMETERS + tuple(specs), live)
    return config_from_parameters(values), values


def updated_values(node, specs, parameters):
    """Return the current values of ``specs`` with ``parameters`` (being set) applied."""
    values = {spec.name: node.get_parameter(spec.name).value for spec in specs}
    values.update({p.name: p.value for p in parameters if p.name in values})
    return values


def check_known_parameters(node):
    """
    Raise :class:`InvalidParameter` for an override that no node of the package knows.

    A typo (``-p thetad:=0.3``, ``geometry.LO`` in a file) would otherwise
    be silently ignored while the node runs with the default. Names of
    the package's other nodes are fine: one parameter file serves all.
    """
    known = {spec.name for spec in ALL_PARAMETERS} | set(_ROS_NAMES)
    known |= set(node._parameters)
    for name in sorted(node._parameter_overrides):
        if name in known or name.startswith(_ROS_PREFIXES):
            continue
        close = difflib.get_close_matches(name, sorted(known), n=1)
        hint = f' (did you mean {close[0]}?)' if close else ''
        raise InvalidParameter(name, f'unknown parameter: no musculo_ros node has it{hint}')


def params_files(argv):
    """Return the paths given with ``--params-file`` inside ``--ros-args`` of ``argv``."""
    paths, in_ros_args = [], False
    for index, word in enumerate(argv):
        if word == '--ros-args':
            in_ros_args = True
        elif word == '--':
            in_ros_args = False
        elif in_ros_args and word == '--params-file' and index + 1 < len(argv):
            paths.append(argv[index + 1])
    return paths


def run(node_class, args=None):
    """
    Run one node; the ``main`` of every executable.

    As ros2/demos do, with SIGINT and SIGTERM taken by
    :mod:`musculo_ros.nodes.shutdown` rather than by rclpy: a signal only
    asks the spin loop to stop, and the node is torn down between
    callbacks. Returns the process exit status: 0 after a clean shutdown,
    2 when the node refused its parameters or parameter file, or the
    node's ``exit_status`` when it has one (the recorder's 1: its bag could
    not be written).
    """
    shutdown.install()
    argv = sys.argv if args is None else args
    try:
        # rcl would fail on a bad file with a traceback naming nothing useful.
        for path in params_files(argv):
            load_parameter_file(path)
        shutdown.ros_started()
        try:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        except _rclpy.RCLError as error:
            raise InvalidParameter('--ros-args', str(error).strip().replace('\n', ' ')) from None
    except InvalidParameter as error:
        print(f'{node_class.executable}: error: {error}', file=sys.stderr)
        return 2
    try:
        node = node_class()
    except InvalidParameter as error:
        print(f'{node_class.executable}: error: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        shutdown.finished()
        return 2
    # A node may ask for another executor: rclpy's EventsExecutor costs rig_view far
    # less CPU at 1 kHz input, and its timers wake sim_rig on time under load.
    executor = getattr(node_class, 'executor_class', SingleThreadedExecutor)()
    executor.add_node(node)
    try:
        # A node may also end itself (the recorder, when its bag cannot be written).
        while not (shutdown.requested() or getattr(node, 'stop_requested', False)):
            executor.spin_once(timeout_sec=_STOP_POLL)
        # A node that must not lose what is queued for it (the recorder) takes it now.
        drain = getattr(node, 'drain', None)
        if drain is not None:
            drain(executor)
    except ExternalShutdownException:
        pass
    finally:
        executor.shutdown()
        try:
            node.destroy_node()
        finally:
            rclpy.try_shutdown()
            shutdown.finished()
    return getattr(node, 'exit_status', 0)


def take_queued(handle, message_type, raw: bool = True, limit: int | None = None):
    """
    Yield each message queued on a subscription handle, oldest first, until none is left.

    As rclpy's executors take from it, but without a wait set and a callback
    for each: an executor spends many times longer on a message than taking
    it does. ``raw``: the messages as bytes. ``limit``: at most that many.
    """
    taken = 0
    while limit is None or taken < limit:
        with handle:
            message = handle.take_message(message_type, raw)
        if message is None:
            return
        taken += 1
        yield message[0]


class PolledSubscription:
    """
    A subscription no executor takes from: its owner takes what is queued when it chooses.

    rclpy has no public call for this; it is rclpy's own subscription
    handle on ``node``'s rcl node (so the graph shows ``node`` subscribed),
    but not among the node's subscriptions, which an executor would wake for
    at each message. The topic is resolved by rcl (namespace, remappings),
    as for any subscription.
    """

    def __init__(self, node, message_type, topic: str, qos: QoSProfile, raw: bool = True):
        self._message_type, self._raw = message_type, raw
        check_is_valid_msg_type(message_type)  # which also loads its type support
        with node.handle:
            self._handle = _rclpy.Subscription(node.handle, message_type,
                                               node.resolve_topic_name(topic),
                                               qos.get_c_qos_profile())

    def take_all(self):
        """Yield each message queued, oldest first (bytes if raw), until none is left."""
        return take_queued(self._handle, self._message_type, self._raw)

    def destroy(self) -> None:
        """Destroy the subscription (before its node)."""
        self._handle.destroy_when_not_in_use()
