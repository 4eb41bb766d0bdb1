"""
The thin ROS shell shared by every node: parameters and the main loop.

:func:`declare_parameters` declares the specs of :mod:`musculo_ros.config`
with ``ParameterDescriptor``s (description, unit, range) and
:func:`rig_config` turns the node's parameters into core objects through
the one parser, :func:`musculo_ros.config.config_from_parameters`.
:func:`run` is the ``main`` of every node, after ros2/demos: init, spin,
and on Ctrl-C, SIGTERM or an external shutdown destroy the node and shut
down cleanly; a bad parameter ends the process with one line and exit
status 2.
"""

import faulthandler
import re
import signal
import sys
import threading

from musculo_ros.config import check_value, config_from_parameters, RIG_PARAMETERS
from musculo_ros.errors import InvalidParameter
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType
import rclpy
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

# Longest a stop request waits for the spin loop (s).
_STOP_POLL = 0.1
_TYPE_NAMES = {float: 'double (write 1.0, not 1)', bool: 'bool', str: 'string', int: 'integer',
               list: 'double array (write [1.0, 2.0])'}
_ROS_TYPES = {float: ParameterType.PARAMETER_DOUBLE, bool: ParameterType.PARAMETER_BOOL,
              str: ParameterType.PARAMETER_STRING, int: ParameterType.PARAMETER_INTEGER,
              list: ParameterType.PARAMETER_DOUBLE_ARRAY}


def descriptor(spec, read_only=False):
    """Return the ParameterDescriptor of a :class:`musculo_ros.config.ParamSpec`."""
    unit = '' if spec.unit == '-' else f' [{spec.unit}]'
    result = ParameterDescriptor(name=spec.name, type=_ROS_TYPES[spec.kind],
                                 description=f'{spec.description}{unit}', read_only=read_only)
    if spec.kind is float and spec.minimum is not None:
        result.floating_point_range = [FloatingPointRange(
            from_value=float(spec.minimum), to_value=float(spec.maximum), step=0.0)]
        result.additional_constraints = f'in [{spec.minimum:g}, {spec.maximum:g}]{unit}'
    return result


def declare_parameters(node, specs, live=()):
    """
    Declare ``specs`` on ``node`` and return their values as ``{name: value}``.

    Only the names in ``live`` may be set at run time; the others are
    read-only, so that ``ros2 param set`` cannot pretend to change what the
    node only reads at start-up (or what every node must agree on). An
    override of the wrong type or out of range raises
    :class:`InvalidParameter` naming it.
    """
    values = {}
    for spec in specs:
        try:
            parameter = node.declare_parameter(spec.name, spec.default,
                                               descriptor(spec, spec.name not in live))
        except InvalidParameterTypeException as error:
            found = re.search(r"to '(.*)' of type '(\w+)'", str(error))
            got = f', got {found.group(1)!r} ({found.group(2)})' if found else ''
            raise InvalidParameter(spec.name, f'must be of type {_TYPE_NAMES[spec.kind]}'
                                              f'{got}') from None
        except InvalidParameterValueException as error:
            found = re.search(r'Invalid parameter value \((.*)\) for parameter', str(error))
            got = f', got {found.group(1)}' if found else ''
            raise InvalidParameter(spec.name, f'must lie in [{spec.minimum:g}, {spec.maximum:g}]'
                                              f' {spec.unit}{got}') from None
        except ParameterException as error:
            raise InvalidParameter(spec.name, str(error)) from None
        values[spec.name] = (list(parameter.value) if spec.kind is list
                             else parameter.value)
    for spec in specs:
        check_value(spec, values[spec.name])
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


def run(node_class, args=None):
    """
    Run one node; the ``main`` of every executable.

    As ros2/demos do, but with SIGINT and SIGTERM handled here rather than by
    rclpy: a signal only asks the spin loop to stop, and the node is torn
    down between callbacks. (rclpy's own handler shuts the context down at
    once, from the middle of whatever the executor is doing; under load that
    surfaced as stray exceptions in a subscription's take.) Returns the
    process exit status: 0 after a clean shutdown, 2 when the node refused
    its parameters.
    """
    stop = threading.Event()

    def request_stop(_signum, _frame):
        stop.set()
    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    # `kill -USR1 <pid>` prints every thread's stack: for a node that will not stop.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = node_class()
    except InvalidParameter as error:
        print(f'{node_class.executable}: error: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=_STOP_POLL)
    except ExternalShutdownException:
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
