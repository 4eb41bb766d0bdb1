"""
``sim_rig``: the simulated rig, a drop-in substitute for the hardware.

    ros2 run musculo_ros sim_rig [--ros-args -p publish_clock:=true -p real_time_factor:=5.0]

Integrates the penalised equation eq:peq with the tensions received on
``/tension_setpoints`` (zero until the first one arrives: the rig does not
know v(theta_d)) and publishes ``sensor_msgs/JointState`` on
``/joint_states`` at ``rate`` Hz of simulated time: position, velocity
and effort (the muscle torque tau = -<J, F>, N m). With ``publish_clock``
it also publishes ``/clock`` so that every node can run on
``use_sim_time``, faster than real time by ``real_time_factor``.
``initial_tensions`` loads the rig from t = 0 (the paper's step input at
the start), for runs that must be compared with a solution from t = 0.

The loop runs on the steady clock: simulated time is wall time since
start times the real-time factor, so it does not drift. Samples lie on
the grid k / rate of simulated time, each the integrator's state at
exactly that time, whatever the timer's jitter; a late tick publishes the
samples it owes.
"""

import math
import sys
import time

from musculo_ros.config import SIM_RIG_PARAMETERS
from musculo_ros.dynamics import PenalisedRig
from musculo_ros.node_support import declare_rig, run
from musculo_ros.topics import check_setpoint, JOINT_STATE_DEPTH, stamp, WARN_THROTTLE
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMessage
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray


# Most samples one tick may publish to catch up after a stall; beyond, the run
# skips ahead. As many as the publisher keeps, so that none is lost to a
# receiver that stalled with us.
MAX_BURST = JOINT_STATE_DEPTH
# Shortest timer period (s of wall time).
MIN_TICK = 1e-3


class SimRig(Node):
    """Publishes the simulated joint state and listens for tensions."""

    executable = 'sim_rig'

    def __init__(self):
        super().__init__('sim_rig')
        config, values = declare_rig(self, SIM_RIG_PARAMETERS)
        self._rtf = values['real_time_factor']
        self._joint_name = values['joint_name']
        self._rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, config.omega0)
        if any(values['initial_tensions']):
            self._rig.set_tensions(values['initial_tensions'])
        # Stamps: simulated time itself when we are the clock, else wall time.
        self._epoch = 0.0 if values['publish_clock'] else time.time()
        self._wall_start = time.monotonic()
        self._joint_states = self.create_publisher(JointState, 'joint_states',
                                                   JOINT_STATE_DEPTH)
        self._clock = (self.create_publisher(ClockMessage, 'clock', 10)
                       if values['publish_clock'] else None)
        self.create_subscription(Float64MultiArray, 'tension_setpoints', self._on_setpoint, 10)
        self._rate = values['rate']
        self._next_sample = 0
        # At most a 1 kHz wake-up: faster sample rates are published in bursts.
        self.create_timer(max(1.0 / (self._rate * self._rtf), MIN_TICK), self._tick,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'simulating eq:peq from theta = {config.theta0:.6f} rad at {values["rate"]:g} Hz, '
            f'real-time factor {self._rtf:g}' + (', publishing /clock' if self._clock else ''))

    def sim_time(self):
        """Return simulated seconds since start."""
        return (time.monotonic() - self._wall_start) * self._rtf

    def _on_setpoint(self, message):
        try:
            tensions = check_setpoint(message)
        except ValueError as error:
            self.get_logger().warning(f'dropped a setpoint on /tension_setpoints: {error}',
                                      throttle_duration_sec=WARN_THROTTLE)
            return
        if list(self._rig.tensions) == tensions:
            return
        # The samples before the setpoint arrived still see the old tensions.
        now = self.sim_time()
        self._catch_up(now)
        self._rig.set_tensions(tensions, at_time=max(now, self._rig.time))

    def _tick(self):
        self._catch_up(self.sim_time())

    def _catch_up(self, now):
        # Publish every sample of the k / rate grid up to now: a late tick
        # (the timer skips periods it missed) catches up instead of leaving gaps.
        due = math.floor(now * self._rate + 1e-9)
        if due - self._next_sample > MAX_BURST:
            self.get_logger().warning(
                f'{due - self._next_sample - MAX_BURST} samples skipped: the simulation '
                'cannot keep up with rate x real_time_factor', throttle_duration_sec=5.0)
            self._next_sample = due - MAX_BURST
        while self._next_sample <= due:
            self._publish_sample(self._next_sample / self._rate)
            self._next_sample += 1

    def _publish_sample(self, sim_time):
        theta, omega = self._rig.advance(sim_time)
        stamp_now = stamp(self._epoch + sim_time)
        if self._clock is not None:
            self._clock.publish(ClockMessage(clock=stamp_now))
        message = JointState()
        message.header.stamp = stamp_now
        message.name = [self._joint_name]
        message.position = [theta]
        message.velocity = [omega]
        message.effort = [self._rig.torque()]
        self._joint_states.publish(message)


def main(args=None):
    return run(SimRig, args)


if __name__ == '__main__':
    sys.exit(main())
