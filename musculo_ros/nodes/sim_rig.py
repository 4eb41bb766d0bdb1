"""
``sim_rig``: the simulated rig, a drop-in substitute for the hardware.

    ros2 run musculo_ros sim_rig [--ros-args -p publish_clock:=true -p real_time_factor:=5.0]

Integrates the penalised equation eq:peq with the tensions received on
``/tension_setpoints`` (zero until the first one arrives: the rig does not
know v(theta_d)) and publishes ``sensor_msgs/JointState`` on
``/joint_states`` at ``rate`` Hz of simulated time: position, velocity
and effort (the muscle torque tau = -<J, F>, N m). With ``publish_clock``
it also publishes ``/clock``, at most ``clock_rate`` times a wall second
(each message the stamp of the newest sample), so that every node can run
on ``use_sim_time``, faster than real time by ``real_time_factor``.
``initial_tensions`` loads the rig from t = 0 (the paper's step input at
the start), for runs that must be compared with a solution from t = 0.
A setpoint above ``control.max_tension`` is dropped, as the commander
would refuse it.

With ``encoder_output:=can`` it publishes no joint states: it is the
rig's CiA 406 encoder on the CAN bus of the ``can.*`` parameters
(:class:`musculo_ros.can.sim_encoder.SimulatedEncoder`: boot-up,
heartbeat, NMT, SDO, and TPDO1 with the angle quantised to
``encoder.counts_per_revolution``), so that ``encoder_driver`` reads it
as it reads the real one. ``hold_until_release`` holds the link at
``theta0`` until the ``~/release`` service (``std_srvs/Trigger``) lets
go, as the experimenter's hand does.

The loop runs on the steady clock: simulated time is wall time since
start times the real-time factor, so it does not drift. Samples lie on
the grid k / rate of simulated time, each the integrator's state at
exactly that time, whatever the timer's jitter; a late tick publishes the
samples it owes. The node wakes at most ``wake_rate`` times a wall second
and publishes the samples due since the last wake-up in one burst (ten a
wake-up at 1000 Hz and the default 100 Hz): a wake-up of the executor
costs far more than a publish. A setpoint (or the release) wakes it too:
it publishes at once the samples due, and wakes again when the first
sample that shows the change is due, at most one sample period later,
whatever the bursts (:class:`~musculo_ros.core.sim_schedule.SampleGrid`).
On CAN it wakes for every frame instead,
as a real encoder sends each on its own cycle. No callback integrates and
publishes for longer than ``_TICK_BUDGET`` (beyond one step and one sample),
nor publishes more than ``MAX_BURST`` samples, so the node always answers
setpoints and signals and every burst fits a subscriber's queue; a
simulation that cannot keep up (a stiff contact, a loaded machine, more
samples than rclpy can publish) slows down, says so, and never skips a
sample.
"""

import collections
import math
import sys
import time

import can
from musculo_ros.can.bus import bus_options, open_bus
from musculo_ros.can.cia406 import NMT_COB_ID, SDO_RX_BASE
from musculo_ros.can.sim_encoder import SimulatedEncoder
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.encoder import EncoderScaling
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.node_parameters import CAN_PARAMETERS, ENCODER_PARAMETERS, SIM_RIG_PARAMETERS
from musculo_ros.core.sim_schedule import SampleGrid, wake_plan
from musculo_ros.nodes import topics
from musculo_ros.nodes.node_support import declare_rig, run
from rclpy.clock import Clock, ClockType
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger


# Wall seconds the simulation may fall behind before it slows down: a burst
# of catch-up samples stays well inside what the publisher keeps.
MAX_LAG = 0.25
# Shortest timer period (s of wall time) on encoder_output:=can, where the
# frames are not sent in bursts: each executor wake-up costs far more than a send.
MIN_TICK = 1e-3
# Longest one callback may integrate and publish (s of wall time).
_TICK_BUDGET = 0.05
# What the simulated encoder takes of the encoder.* parameters.
_ENCODER_NAMES = ('encoder.node_id', 'encoder.signed', 'encoder.counts_per_revolution',
                  'encoder.direction', 'encoder.zero_offset', 'encoder.range_counts',
                  'encoder.heartbeat_ms')
_ENCODER_SPECS = CAN_PARAMETERS + tuple(spec for spec in ENCODER_PARAMETERS
                                        if spec.name in _ENCODER_NAMES)
# In the tension schedule: the link is let go here.
RELEASE = 'release'


class SimRig(Node):
    """Publishes the simulated joint state and listens for tensions."""

    executable = 'sim_rig'
    # node_support.run spins it on rclpy's EventsExecutor: its timers, the
    # one-shot that answers a setpoint above all, fire closer to their time on a
    # loaded machine than on the SingleThreadedExecutor (p99 about 0.6 ms late
    # against 3 ms, 2 cores at a load of 5), at a lower cost a wake-up.
    executor_class = EventsExecutor

    def __init__(self, **options):
        # options (context, parameter_overrides, ...) are for in-process tests.
        super().__init__('sim_rig', **options)
        config, values = declare_rig(self, SIM_RIG_PARAMETERS + _ENCODER_SPECS)
        self._rtf = values['real_time_factor']
        self._max_tension = config.control.max_tension
        if values['encoder_output'] == 'can':
            # A real encoder sends each frame on its own cycle, and encoder_driver
            # stamps a frame on receipt: no bursts on the bus.
            period = max(1.0 / (values['rate'] * self._rtf), MIN_TICK)
            waking = ''
        else:
            # Bursts: what a wake-up costs (rclpy's executor and timer) is paid once
            # for many samples; the stamps stay on the grid whenever they go out.
            burst, period = wake_plan(values['rate'], self._rtf, values['wake_rate'])
            waking = (f', {1.0 / period:g} wake-ups a wall second of {burst} joint state'
                      + ('s' if burst > 1 else ''))
        self._rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, config.omega0)
        if any(values['initial_tensions']):
            self._rig.set_tensions(values['initial_tensions'])
        # Stamps: simulated time itself when we are the clock, else wall time.
        self._epoch = 0.0 if values['publish_clock'] else time.time()
        self._wall_start = time.monotonic()
        if values['hold_until_release']:
            self._rig.hold()
            self.create_service(Trigger, '~/release', self._on_release)
        self._encoder = self._can_encoder(values) if values['encoder_output'] == 'can' else None
        self._joint_states = (None if self._encoder
                              else topics.publisher(self, topics.JOINT_STATES))
        self._joint_state = (None if self._encoder
                             else topics.JointStateRefill(values['joint_name']))
        self._clock = (topics.publisher(self, topics.CLOCK) if values['publish_clock']
                       else None)
        self._clock_period = 1.0 / values['clock_rate']
        self._next_clock = -math.inf  # steady-clock s from which the next /clock may go
        topics.subscription(self, topics.TENSION_SETPOINTS, self._on_setpoint)
        self._grid = SampleGrid(values['rate'], self._rtf)
        # The first samples that show a change, in order: each is published
        # when it is due, by a wake-up of its own if the bursts' comes later.
        self._awaited = collections.deque()
        self._published = None  # simulated time of the newest sample out
        self._lagged = 0.0  # simulated seconds the run was held back
        self._pending = collections.deque()  # (simulated time, tensions or RELEASE) to apply
        # The grid of /clock periods starts with the timer's schedule, so that the
        # wake-ups, always a little late on theirs, fall one to a period.
        self._clock_origin = time.monotonic()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(period, self._tick, clock=steady)
        # One-shot (cancelled in its callback), armed for the next awaited sample.
        self._answer_timer = self.create_timer(period, self._answer, clock=steady,
                                               autostart=False)
        self.get_logger().info(
            f'simulating eq:peq from theta = {config.theta0:.6f} rad at {values["rate"]:g} Hz, '
            f'real-time factor {self._rtf:g}{waking}'
            + (', publishing /clock' if self._clock else '')
            + (f', as CiA 406 encoder {self._encoder.node_id} on {values["can.interface"]} '
               f'{values["can.channel"]}' if self._encoder else '')
            + (', holding the link until ~/release' if self._rig.held else ''))

    @staticmethod
    def _can_encoder(values):
        scaling = EncoderScaling(values['encoder.counts_per_revolution'],
                                 values['encoder.direction'], values['encoder.zero_offset'],
                                 values['encoder.range_counts'])
        node_id = values['encoder.node_id']
        try:
            bus = open_bus(values['can.interface'], values['can.channel'], values['can.bitrate'],
                           bus_options(values['can.options']), (NMT_COB_ID, SDO_RX_BASE + node_id))
        except InvalidParameter:
            raise  # it names can.interface or can.options itself
        except Exception as error:  # any interface's failure to open
            raise InvalidParameter('can.interface', f'cannot open {values["can.interface"]} '
                                                    f'{values["can.channel"]}: {error}') from None
        try:
            encoder = SimulatedEncoder(bus, node_id, scaling, values['encoder.signed'],
                                       values['encoder.heartbeat_ms'])
            encoder.start()
        except Exception as error:  # the bus opened but cannot send
            bus.shutdown()
            raise InvalidParameter('can.interface', f'the simulated encoder cannot start on '
                                                    f'{values["can.channel"]}: {error}') from None
        return encoder

    def destroy_node(self):
        if self._encoder is not None:
            self._encoder.stop()
        return super().destroy_node()

    def _on_release(self, request, response):
        if not self._rig.held or any(item is RELEASE for _, item in self._pending):
            response.success, response.message = False, 'the link is not held'
            return response
        at_time = max(self.sim_time(), self._rig.time,
                      self._pending[-1][0] if self._pending else 0.0)
        self._pending.append((at_time, RELEASE))
        self._changed(at_time)
        response.success = True
        response.message = f'released at t = {at_time:.6f} s (simulated)'
        self.get_logger().info(response.message)
        return response

    def sim_time(self):
        """Return simulated seconds since start."""
        return (time.monotonic() - self._wall_start) * self._rtf

    def _on_setpoint(self, message):
        try:
            tensions = topics.parse_setpoint(message, self._max_tension)
        except ValueError as error:
            self.get_logger().warning(topics.dropped_text(topics.TENSION_SETPOINTS, error),
                                      throttle_duration_sec=topics.WARN_THROTTLE)
            return
        scheduled = next((item for _, item in reversed(self._pending) if item is not RELEASE),
                         list(self._rig.tensions))
        if scheduled == tensions:
            return
        # The tensions act from the simulated time the setpoint arrived at; the
        # samples due before it still see the old ones, however far behind the
        # integrator is (it catches up in the ticks, never in this callback).
        at_time = max(self.sim_time(), self._rig.time,
                      self._pending[-1][0] if self._pending else 0.0)
        self._pending.append((at_time, tensions))
        self._changed(at_time)

    def _changed(self, at_time):
        # Publish the samples due now (they show the old tensions), and wake
        # for the first one that shows the change: a command is answered when
        # its sample is due, not at the next burst.
        self._awaited.append(self._grid.first_showing(at_time))
        self._tick()

    def _tick(self):
        self._catch_up(self.sim_time(), deadline=time.monotonic() + _TICK_BUDGET)
        if self._awaited:
            self._arm_answer()

    def _answer(self):
        self._answer_timer.cancel()
        self._tick()

    def _arm_answer(self):
        now = self.sim_time()
        while self._awaited:
            wait = self._grid.answer_wait(self._awaited[0], now)
            if wait is not None:
                # Never a period of 0 (the timer would fire on every spin).
                self._answer_timer.timer_period_ns = max(1, math.ceil(wait * 1e9))
                self._answer_timer.reset()
                return
            self._awaited.popleft()  # out already
        self._answer_timer.cancel()

    def _catch_up(self, now, deadline):
        # Publish every sample of the k / rate grid up to now: a late tick
        # (the timer skips periods it missed) catches up instead of leaving gaps.
        # At most MAX_BURST of them a callback, and no more once the deadline
        # has passed: publishing takes time too (at rest the integrator needs no
        # step, and so never looks at the deadline), every burst fits the
        # subscribers' queues, and the node goes on answering.
        for sample in self._grid.due(now):
            sample_time = self._grid.time_of(sample)
            # Every change due by this sample, in order: several setpoints may
            # arrive between two samples.
            while self._pending and self._pending[0][0] <= sample_time:
                at_time, change = self._pending[0]
                if self._rig.advance(at_time, deadline) is None:
                    break
                if change is RELEASE:
                    self._rig.release()
                else:
                    self._rig.set_tensions(change)
                self._pending.popleft()
            if self._pending and self._pending[0][0] <= sample_time:
                break  # out of time before a change: go on at the next tick
            state = self._rig.advance(sample_time, deadline)
            if state is None:
                break
            self._publish_sample(sample_time, *state)
            self._grid.sent(sample)
            if time.monotonic() > deadline:
                break
        self._publish_clock()
        lag = self._grid.lag(now)
        if lag > MAX_LAG * self._rtf:
            # Too far behind to catch up in a burst (a stiff contact, a loaded
            # machine): slow the simulation down rather than skip samples or
            # stop publishing. Simulated time stays continuous; /clock and the
            # stamps follow it, the achieved real-time factor drops.
            self._wall_start += lag / self._rtf
            self._lagged += lag
            self.get_logger().warning(
                f'running slower than real_time_factor {self._rtf:g}: simulated time '
                f'held back by {self._lagged:.3f} s so far (the integrator cannot keep up '
                'with rate x real_time_factor)', throttle_duration_sec=5.0)

    def _publish_sample(self, sim_time, theta, omega):
        if self._encoder is not None:
            try:
                self._encoder.publish(sim_time, theta)
            except can.CanError as error:  # a full or failing bus: the frame is lost
                self.get_logger().warning(f'TPDO1 not sent: {error}', throttle_duration_sec=5.0)
        else:
            self._joint_states.publish(self._joint_state.fill(
                self._epoch + sim_time, theta, omega, self._rig.torque()))
        self._published = sim_time

    def _publish_clock(self):
        wall = time.monotonic()
        if self._clock is None or self._published is None or wall < self._next_clock:
            return
        # At most one /clock in each clock period of a grid (not one period after the
        # last): wake-ups as frequent as clock_rate, jittering, still each send one.
        periods = math.floor((wall - self._clock_origin) / self._clock_period) + 1
        self._next_clock = self._clock_origin + periods * self._clock_period
        self._clock.publish(topics.clock_message(self._epoch + self._published))


def main(args=None):
    return run(SimRig, args)


if __name__ == '__main__':
    sys.exit(main())
