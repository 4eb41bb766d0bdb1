"""
``encoder_driver``: the rig's joint encoder on CAN, as ``sensor_msgs/JointState``.

    ros2 run musculo_ros encoder_driver --ros-args --params-file config/encoder_cia406.yaml

A managed (lifecycle) node, as ROS 2 hardware drivers are: ``configure``
opens the bus (``can.*``) and checks and starts the encoder
(``encoder.protocol``: a CiA 406 CANopen encoder, or a DBC-described
frame); ``activate`` starts publishing ``/joint_states``; ``deactivate``
and ``cleanup`` undo them. With ``autostart`` (the default) it goes to
active by itself, so that ``ros2 run`` alone works, and a configure that
fails (no bus yet) is tried again with back-off (:class:`Backoff`).

Each position frame becomes one JointState: position (rad, unwrapped
and scaled by ``encoder.*``), velocity from the differences over the
frames' receive times through a low-pass filter, no effort (the driver
cannot know it), stamped with the frame's receive time (the ROS clock on
``use_sim_time``). The frames are decoded and published on the bus
reader's thread, so that no executor wake-up stands between a frame and
its joint state. Publishing costs far more than decoding: when frames
come faster than joint states can go out (thousands a second), the
frames that queued up meanwhile are all decoded, in order, and the
newest of them is published, so that the driver never falls behind the
bus (``joint_states_published`` against ``frames_decoded`` says how
often).

Faults go to ``/diagnostics`` (status ``musculo_ros/encoder``) and the
log, and none is a crash: no frame for ``encoder.timeout`` s is an ERROR
(and no joint state goes out, a stale angle is never republished);
malformed and unexpected frames are counted and ignored, error frames
counted; a bus that goes away (an adapter unplugged, a socketcand server
gone) is closed and reopened with back-off, and an encoder that reboots
is started again. Bus settings that can never work (an interface python-can
does not know, options it refuses) are no fault but bad input: they end
the node at start-up with one line naming ``can.interface`` or
``can.options``, and exit status 2. The ``zero`` service
(``std_srvs/Trigger``) makes the current position read
``encoder.zero_reference``.
"""

import math
import sys
import threading
import time

from musculo_ros.can.bus import Backoff, bus_options, BusReader, check_bus_settings, open_bus
from musculo_ros.can.cia406 import MalformedFrame
from musculo_ros.can.protocols import (BusFailed, Emergency, make_protocol, Position, Rebooted,
                                       StartFailed)
from musculo_ros.core.config import ENCODER_DRIVER_PARAMETERS
from musculo_ros.core.encoder import (EncoderScaling, FrameWatch, LinkState, Unwrapper,
                                      VelocityEstimator)
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.monitor_rules import Level
from musculo_ros.nodes import shutdown, topics
from musculo_ros.nodes.node_support import declare_parameters, run, updated_values
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

# How often the supervisor looks at the bus, the encoder and the timeout (s).
_SUPERVISE_PERIOD = 0.05
# A frame stamp further than this from the wall clock is an adapter's own
# clock (time since power-on, say): stamps are then mapped onto the wall clock.
_PLAUSIBLE_STAMP = 3600.0
LIVE_PARAMETERS = ('encoder.zero_offset', 'encoder.zero_reference', 'encoder.velocity_cutoff',
                   'encoder.timeout')
_LEVELS = {LinkState.OK: Level.OK, LinkState.WAITING: Level.WARN,
           LinkState.TIMEOUT: Level.ERROR, LinkState.BUS_DOWN: Level.ERROR}


def scaling_of(values):
    """Return the :class:`EncoderScaling` of parameter values."""
    return EncoderScaling(values['encoder.counts_per_revolution'], values['encoder.direction'],
                          values['encoder.zero_offset'], values['encoder.range_counts'])


class EncoderDriver(LifecycleNode):
    """Turns the encoder's CAN frames into joint states."""

    executable = 'encoder_driver'

    def __init__(self, bus_factory=open_bus, **options):
        # bus_factory and options (context, parameter_overrides) are for in-process tests.
        super().__init__('encoder_driver', **options)
        self._specs = ENCODER_DRIVER_PARAMETERS
        values = declare_parameters(self, self._specs, LIVE_PARAMETERS)
        self._values = values
        self._protocol = make_protocol(values)
        # A stop during the start-up SDO transfers must not wait for their time-outs.
        self._protocol.abandon = shutdown.requested
        self._can_ids = frozenset(self._protocol.can_ids())
        self._scaling = scaling_of(values)
        self._bus_arguments = (values['can.interface'], values['can.channel'],
                               values['can.bitrate'], bus_options(values['can.options']))
        # Settings that can never work end the node here: no retry would mend them.
        check_bus_settings(*self._bus_arguments)
        self._bus_factory = bus_factory
        self._joint_name = values['joint_name']
        self._unwrap = Unwrapper(self._scaling.range_counts or self._protocol.field_range,
                                 centred=not self._scaling.range_counts)
        self._velocity = VelocityEstimator(values['encoder.velocity_cutoff'])
        self._watch = FrameWatch(values['encoder.timeout'])
        self._backoff = Backoff()
        self._lock = threading.Lock()  # the reader thread against the executor's
        self._bus = self._reader = None
        self._bus_failure = None
        self._reopen_at = None
        self._refused = None  # InvalidParameter: bus settings python-can refused when opening
        self.stop_requested, self.exit_status = False, 0  # read by node_support.run
        self._active = False
        self._published = 0  # joint states sent (the reader thread's count)
        self._last_counts = None
        self._stamp_offset = None
        self._link_state = None
        self._sim_time = self.get_parameter('use_sim_time').value
        self._joint_states = topics.publisher(self, topics.JOINT_STATES, lifecycle=True)
        self._diagnostics = topics.publisher(self, topics.DIAGNOSTICS)
        self.create_service(Trigger, '~/zero', self._on_zero)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(_SUPERVISE_PERIOD, self._supervise, clock=steady)
        self.create_timer(1.0 / values['diagnostic_rate'], self._publish_diagnostics,
                          clock=steady)
        self.get_logger().info(f'{self._protocol.describe()} on {self._describe_bus()}')
        self._autostart = values['autostart']
        self._autostart_at = None  # steady-clock time of the next configure attempt
        if self._autostart:
            self._start_up(first=True)

    def _start_up(self, first=False):
        """
        Configure and activate; retried with back-off while the bus cannot be opened.

        Settings python-can refuses end the node with exit status 2: raised
        on the first attempt (the node's start-up), through ``stop_requested``
        on a later one (the bus appeared, and then refused them).
        """
        self.trigger_configure()
        if self._refused is not None:
            if first:
                raise self._refused
            self.get_logger().error(f'{self._refused}: the node ends')
            self.stop_requested, self.exit_status = True, 2
            self._autostart_at = None
            return
        if self._bus is None:
            delay = self._backoff.next_delay()
            self._autostart_at = time.monotonic() + delay
            self.get_logger().warning(f'configure failed: trying again in {delay:.1f} s',
                                      throttle_duration_sec=5.0)
            return
        self._autostart_at = None
        self._backoff.reset()
        self.trigger_activate()

    def _describe_bus(self):
        interface, channel, bitrate, _ = self._bus_arguments
        return f'{interface} {channel}' + (f' at {bitrate} bit/s' if bitrate else '')

    # --- lifecycle -------------------------------------------------------------

    def on_configure(self, state):
        self._refused = None
        try:
            self._open()
        except InvalidParameter as error:  # settings python-can refuses: no retry mends them
            self._refused = error
            if not self._autostart:  # else _start_up reports it, and ends the node
                self.get_logger().error(f'cannot open {self._describe_bus()}: {error}')
            return TransitionCallbackReturn.FAILURE
        except Exception as error:  # any interface's failure to open
            self.get_logger().error(f'cannot open {self._describe_bus()}: {error}')
            return TransitionCallbackReturn.FAILURE
        try:
            self._check_and_start()
        except Exception as error:  # a bug: no bus or reader thread left behind it
            self._close()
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
        self._close()
        self._reopen_at = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        self._active = False
        self._close()
        self._reopen_at = None
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self):
        self._close()
        result = super().destroy_node()
        # rclpy (7.1) leaves the lifecycle state machine to the garbage
        # collector, whose finaliser then uses the node destroyed above: a
        # segfault in whichever process collects it (a forked child too).
        self._state_machine.destroy_when_not_in_use()
        return result

    # --- the bus -----------------------------------------------------------------

    def _open(self):
        interface, channel, bitrate, options = self._bus_arguments
        bus = self._bus_factory(interface, channel, bitrate, options, self._protocol.can_ids())
        with self._lock:
            self._bus, self._bus_failure = bus, None
            self._protocol.attach(bus)
            self._unwrap.reset()
            self._velocity.reset()
            self._stamp_offset = None  # an adapter's clock may restart with it
            self._watch.bus_up = True
        self._reader = BusReader(bus, self._on_frames, self._on_bus_failure)

    def _close(self):
        reader, bus = self._reader, self._bus
        self._reader = self._bus = None
        if reader is not None:
            reader.stop()
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as error:  # a bus that went away may fail to close too
                self.get_logger().warning(f'closing the bus: {error}')
        with self._lock:
            self._protocol.detach()
            self._watch.bus_up = False

    def _on_bus_failure(self, error):
        # Reader thread: the supervisor closes and reopens the bus.
        with self._lock:
            self._bus_failure = error
            self._watch.bus_errors += 1

    def _check_and_start(self):
        """Check the encoder and run its start sequence; a failure is logged, not fatal."""
        check = getattr(self._protocol, 'check', None)
        try:
            if check is not None:
                self.get_logger().info(check())
        except BusFailed as error:
            return self._sending_failed(error)
        except StartFailed as error:
            self.get_logger().warning(f'{error}; it is started once it is heard',
                                      throttle_duration_sec=5.0)
            self._protocol.defer_start()
            return
        try:
            for ok, line in self._protocol.start():
                if ok:
                    self.get_logger().info(line)
                else:
                    self.get_logger().error(line)
        except BusFailed as error:
            self._sending_failed(error)

    def _sending_failed(self, error):
        # Nothing could be sent: the bus is failing; the supervisor reopens it.
        self.get_logger().error(f'the start sequence failed: {error}')
        with self._lock:
            if self._bus_failure is None:
                self._bus_failure = error
                self._watch.bus_errors += 1

    def _supervise(self):
        now = time.monotonic()
        if self._autostart_at is not None and now >= self._autostart_at:
            self._start_up()
        if self._bus_failure is not None and self._bus is not None:
            self.get_logger().error(f'bus {self._describe_bus()} failed: {self._bus_failure}; '
                                    'closing it and reopening')
            self._close()
            self._reopen_at = now + self._backoff.next_delay()
        if self._reopen_at is not None and now >= self._reopen_at and self._bus is None:
            try:
                self._open()
            except Exception as error:
                delay = self._backoff.next_delay()
                self._reopen_at = now + delay
                self.get_logger().warning(f'bus {self._describe_bus()} still away ({error}); '
                                          f'next attempt in {delay:.1f} s',
                                          throttle_duration_sec=5.0)
            else:
                self._reopen_at = None
                self._backoff.reset()
                with self._lock:
                    self._watch.reconnects += 1
                self.get_logger().info(f'bus {self._describe_bus()} is back')
                self._check_and_start()
        if self._bus is not None and self._protocol.wants_start():
            self.get_logger().warning('the encoder is there and not started: starting it',
                                      throttle_duration_sec=5.0)
            self._check_and_start()
        self._log_link_state(now)

    def _log_link_state(self, now):
        with self._lock:
            state, age = self._watch.state(now), self._watch.age(now)
        if state is self._link_state:
            return
        if state is LinkState.TIMEOUT:
            self.get_logger().error(f'no position frame for {age:.3f} s (encoder.timeout '
                                    f'{self._watch.timeout:g} s): no joint states until '
                                    'frames return')
        elif state is LinkState.OK and self._link_state is not None:
            self.get_logger().info('position frames are arriving')
        self._link_state = state
        # At once, not at the next diagnostic period: ERROR within encoder.timeout.
        self._publish_diagnostics()

    # --- frames: the reader thread -----------------------------------------------

    def _on_frames(self, messages):
        newest = None
        for message in messages:
            sample = self._on_frame(message)
            if sample is not None:
                newest = sample
        if newest is not None and self._active:
            self._joint_states.publish(topics.joint_state_message(*newest))
            self._published += 1

    def _on_frame(self, message):
        """Take one frame; return the joint state it gives, if a position."""
        if message.is_error_frame:
            with self._lock:
                self._watch.bus_errors += 1
            return None
        if message.is_extended_id or message.is_remote_frame \
                or message.arbitration_id not in self._can_ids:
            with self._lock:
                self._watch.unexpected_frames += 1
            return None
        try:
            event = self._protocol.handle(message.arbitration_id, message.data,
                                          message.timestamp)
        except MalformedFrame as error:
            with self._lock:
                self._watch.malformed_frames += 1
            self.get_logger().warning(f'dropped a frame 0x{message.arbitration_id:03X}: {error}',
                                      throttle_duration_sec=topics.WARN_THROTTLE)
            return None
        if isinstance(event, Position):
            return self._on_position(event.counts, message.timestamp)
        if isinstance(event, Rebooted):
            with self._lock:
                self._watch.reboots += 1
                self._unwrap.reset()
                self._velocity.reset()
            self.get_logger().warning(f'the encoder reports {event.state}: it rebooted')
        elif isinstance(event, Emergency):
            self.get_logger().warning(
                f'the encoder reports an emergency: error code 0x{event.code:04X}, register '
                f'0x{event.register:02X}, vendor data {event.vendor.hex()}',
                throttle_duration_sec=topics.WARN_THROTTLE)
        return None

    def _on_position(self, raw, received):
        with self._lock:
            counts = self._unwrap(raw)
            self._last_counts = counts
            theta = self._scaling.angle(counts)
            t = self._frame_time(received)
            omega = self._velocity(t, theta)
            self._watch.decoded(time.monotonic())
            stamp = self.get_clock().now().nanoseconds * 1e-9 if self._sim_time else t
        return stamp, self._joint_name, theta, omega

    def _frame_time(self, received):
        """Return the receive time as wall-clock seconds."""
        if self._stamp_offset is None:
            wall = time.time()
            self._stamp_offset = 0.0 if abs(received - wall) < _PLAUSIBLE_STAMP \
                else wall - received
        return received + self._stamp_offset

    # --- services and parameters -------------------------------------------------

    def _on_zero(self, request, response):
        with self._lock:
            counts = self._last_counts
        if counts is None:
            response.success, response.message = False, 'no position received yet'
            return response
        reference = self.get_parameter('encoder.zero_reference').value
        offset = self._scaling.offset_for(counts, reference)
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
            scaling = scaling_of(values)
            velocity = VelocityEstimator(values['encoder.velocity_cutoff'])
        except InvalidParameter as error:
            return SetParametersResult(successful=False, reason=str(error))
        with self._lock:
            if self._last_counts is not None:
                # The same count reads differently now: move the filter's last angle too.
                self._velocity.shift(scaling.angle(self._last_counts)
                                     - self._scaling.angle(self._last_counts))
            self._scaling = scaling
            if velocity.cutoff != self._velocity.cutoff:
                self._velocity = velocity
            self._watch.timeout = values['encoder.timeout']
        return SetParametersResult(successful=True)

    # --- diagnostics -------------------------------------------------------------

    def status_values(self, now=None):
        """Return the key/values of the ``musculo_ros/encoder`` status."""
        now = time.monotonic() if now is None else now
        with self._lock:
            watch = self._watch
            age = watch.age(now)
            return {
                'state': str(watch.state(now)),
                'protocol': self._protocol.name,
                'bus': self._describe_bus(),
                'frame_rate': f'{watch.rate(now):.1f}',
                'frames_decoded': str(watch.frames_decoded),
                'joint_states_published': str(self._published),
                'malformed_frames': str(watch.malformed_frames),
                'unexpected_frames': str(watch.unexpected_frames),
                'bus_errors': str(watch.bus_errors),
                'reconnects': str(watch.reconnects),
                'reboots': str(watch.reboots),
                'emergencies': str(getattr(self._protocol, 'emergencies', 0)),
                'last_frame_age': 'inf' if math.isinf(age) else f'{age:.3f}',
                'encoder_state': str(getattr(self._protocol, 'state', None) or 'unknown'),
                'active': str(self._active).lower(),
            }

    def _publish_diagnostics(self):
        values = self.status_values()
        state = LinkState(values['state'])
        text = {LinkState.OK: f'{values["frame_rate"]} frames/s',
                LinkState.WAITING: 'waiting for the first position frame',
                LinkState.TIMEOUT: f'no position frame for {values["last_frame_age"]} s',
                LinkState.BUS_DOWN: f'bus {values["bus"]} is down'}[state]
        self._diagnostics.publish(topics.diagnostics_message(
            self.get_clock().now().to_msg(), int(_LEVELS[state]), text, values,
            name=topics.ENCODER_STATUS_NAME))


def main(args=None):
    return run(EncoderDriver, args)


if __name__ == '__main__':
    sys.exit(main())
