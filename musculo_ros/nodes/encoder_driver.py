"""
``encoder_driver``: the rig's joint encoder on CAN, as ``sensor_msgs/JointState``.

    ros2 run musculo_ros encoder_driver --ros-args --params-file config/encoder_cia406.yaml

A managed (lifecycle) node, as ROS 2 hardware drivers are: ``configure``
opens the bus (``can.*``) and checks and starts the encoder
(``encoder.protocol``: a CiA 406 CANopen encoder, or a DBC-described
frame); ``activate`` starts publishing ``/joint_states``; ``deactivate``
and ``cleanup`` undo them. With ``autostart`` (the default) it goes to
active by itself, so that ``ros2 run`` alone works, and a configure that
fails (no bus yet) is tried again with back-off.

The rest is an :class:`~musculo_ros.can.link.EncoderLink`, which has no
ROS. Each of its readings is published on the bus reader's thread as one
JointState (no effort: the driver cannot know it), stamped with the
frame's receive time (the ROS clock on ``use_sim_time``); its faults go
to ``/diagnostics`` (status ``musculo_ros/encoder``) and the log, and
none is a crash. Bus settings that can never work are bad input: they
end the node at start-up with one line naming ``can.interface`` or
``can.options``, and exit status 2. The ``zero`` service
(``std_srvs/Trigger``) makes the current position read ``encoder.zero_reference``.
"""

import sys
import time

from musculo_ros.can.bus import Backoff, open_bus
from musculo_ros.can.link import (EncoderLink, Reading, RETRY_LOG_PERIOD, scaling_of,
                                  status_text)
from musculo_ros.core.encoder import LinkState
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import ENCODER_DRIVER_PARAMETERS
from musculo_ros.core.vocabulary import Level
from musculo_ros.nodes import shutdown, topics
from musculo_ros.nodes.node_support import declare_parameters, run, updated_values
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

# How often the supervisor looks at the bus, the encoder and the timeout (s).
_SUPERVISE_PERIOD = 0.05
LIVE_PARAMETERS = ('encoder.zero_offset', 'encoder.zero_reference', 'encoder.velocity_cutoff',
                   'encoder.timeout')
_LEVELS = {LinkState.OK: Level.OK, LinkState.WAITING: Level.WARN,
           LinkState.TIMEOUT: Level.ERROR, LinkState.BUS_DOWN: Level.ERROR}


class EncoderDriver(LifecycleNode):
    """Turns the encoder's CAN frames into joint states: an :class:`EncoderLink`'s ROS shell."""

    executable = 'encoder_driver'

    def __init__(self, bus_factory=open_bus, **options):
        # bus_factory and options (context, parameter_overrides) are for in-process tests.
        super().__init__('encoder_driver', **options)
        self._specs = ENCODER_DRIVER_PARAMETERS
        values = declare_parameters(self, self._specs, LIVE_PARAMETERS)
        # Bad values, and bus settings that can never work, end the node here:
        # no retry would mend them.
        self._link = EncoderLink.from_parameters(
            values, self.get_logger(), self._on_reading, bus_factory=bus_factory,
            frame_warning_period=topics.WARN_THROTTLE)
        # A stop during the start-up SDO transfers must not wait for their time-outs.
        self._link.protocol.abandon = shutdown.requested
        # Refilled in place on the reader thread, its only user: at a real encoder's
        # 1,000 frames a second a new message each would cost more than decoding.
        self._joint_state = topics.JointStateRefill(values['joint_name'], with_effort=False)
        self._backoff = Backoff()  # between configure attempts under autostart
        self._refused = None  # InvalidParameter: bus settings python-can refused when opening
        self.stop_requested, self.exit_status = False, 0  # read by node_support.run
        self._active = False
        self._published = 0  # joint states sent (the reader thread's count)
        self._sim_time = self.get_parameter('use_sim_time').value
        self._joint_states = topics.publisher(self, topics.JOINT_STATES, lifecycle=True)
        self._diagnostics = topics.publisher(self, topics.DIAGNOSTICS)
        self.create_service(Trigger, '~/zero', self._on_zero)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(_SUPERVISE_PERIOD, self._supervise, clock=steady)
        self.create_timer(1.0 / values['diagnostic_rate'], self._publish_diagnostics,
                          clock=steady)
        self.get_logger().info(f'{self._link.protocol.describe()} on '
                               f'{self._link.bus_arguments.describe()}')
        self._autostart = values['autostart']
        self._autostart_at = None  # steady-clock time of the next configure attempt
        if self._autostart:
            self._start_up(first=True)

    def _start_up(self, first=False):
        # Configure and activate; again after a back-off while the bus cannot be
        # opened. Settings python-can refuses end the node with exit status 2:
        # raised at start-up, through stop_requested later (the bus appeared).
        self.trigger_configure()
        if self._refused is not None:
            if first:
                raise self._refused
            self.get_logger().error(f'{self._refused}: the node ends')
            self.stop_requested, self.exit_status = True, 2
            self._autostart_at = None
            return
        if not self._link.is_open:
            delay = self._backoff.next_delay()
            self._autostart_at = time.monotonic() + delay
            self.get_logger().warning(f'configure failed: trying again in {delay:.1f} s',
                                      throttle_duration_sec=RETRY_LOG_PERIOD)
            return
        self._autostart_at = None
        self._backoff.reset()
        self.trigger_activate()

    # --- lifecycle -------------------------------------------------------------

    def on_configure(self, state):
        try:
            self._link.connect()
        except Exception as error:  # any interface's failure to open
            # Settings python-can refuses: no retry mends them, and under
            # autostart _start_up reports them and ends the node.
            self._refused = error if isinstance(error, InvalidParameter) else None
            if self._refused is None or not self._autostart:
                self.get_logger().error(f'cannot open {self._link.bus_arguments.describe()}: '
                                        f'{error}')
            return TransitionCallbackReturn.FAILURE
        self._refused = None
        try:
            self._link.start_encoder()
        except Exception as error:  # a bug: no bus or reader thread left behind it
            self._link.disconnect()
            self.get_logger().error(f'configure failed: {error!r}')
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        result = super().on_activate(state)
        self._active = True
        return result

    def on_deactivate(self, state):
        self._active = False
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        self._link.disconnect()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        self._active = False
        self._link.disconnect()
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self):
        self._link.disconnect()
        result = super().destroy_node()
        # rclpy (7.1) leaves the lifecycle state machine to the garbage
        # collector, whose finaliser then uses the node destroyed above: a
        # segfault in whichever process collects it (a forked child too).
        self._state_machine.destroy_when_not_in_use()
        return result

    def _supervise(self):
        now = time.monotonic()
        if self._autostart_at is not None and now >= self._autostart_at:
            self._start_up()
        if self._link.supervise(now) is not None:
            # At once, not at the next diagnostic period: ERROR within encoder.timeout.
            self._publish_diagnostics()

    # --- readings: the reader thread -----------------------------------------------

    def _on_reading(self, reading: Reading):
        if not self._active:
            return
        stamp = self.get_clock().now().nanoseconds * 1e-9 if self._sim_time else reading.t
        self._joint_states.publish(self._joint_state.fill(stamp, reading.theta, reading.omega))
        self._published += 1

    # --- services and parameters -------------------------------------------------

    def _on_zero(self, request, response):
        reference = self.get_parameter('encoder.zero_reference').value
        zeroed = self._link.zero(reference)
        if zeroed is None:
            response.success, response.message = False, 'no position received yet'
            return response
        counts, offset = zeroed
        # Through the parameter, so that `ros2 param dump` keeps the calibration.
        result = self.set_parameters([Parameter('encoder.zero_offset', Parameter.Type.DOUBLE,
                                                float(offset))])[0]
        response.success = result.successful
        response.message = (f'{counts} counts now read {reference:.6f} rad '
                            f'(encoder.zero_offset = {offset:.9f} rad)' if result.successful
                            else result.reason)
        self.get_logger().info(f'zero: {response.message}')
        return response

    def _on_set_parameters(self, parameters):
        values = updated_values(self, self._specs, parameters)
        try:
            self._link.rescale(scaling_of(values), values['encoder.velocity_cutoff'],
                               values['encoder.timeout'])
        except InvalidParameter as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    # --- diagnostics -------------------------------------------------------------

    def status_values(self, now=None):
        """Return the key/values of the ``musculo_ros/encoder`` status."""
        values = self._link.status(time.monotonic() if now is None else now)
        values['joint_states_published'] = str(self._published)
        values['active'] = str(self._active).lower()
        return values

    def _publish_diagnostics(self):
        values = self.status_values()
        state = LinkState(values['state'])
        self._diagnostics.publish(topics.diagnostics_message(
            self.get_clock().now().to_msg(), int(_LEVELS[state]), status_text(values), values,
            name=topics.ENCODER_STATUS_NAME))


def main(args=None):
    return run(EncoderDriver, args)


if __name__ == '__main__':
    sys.exit(main())
