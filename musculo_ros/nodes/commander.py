"""
``commander``: the feed-forward controller, v(theta_d) as tension setpoints.

    ros2 run musculo_ros commander --ros-args -p theta_d:=0.2618

Publishes ``/tension_setpoints`` (``std_msgs/Float64MultiArray``, layout
dimension ``muscles``, data ``[F1, F2]`` in N: the ros2_control
forward-command convention) at ``publish_rate``, and ``/theta_d``
(``std_msgs/Float64``, transient local, so that late joiners get it).
``ros2 param set /commander theta_d 0.3`` re-plans live; a target whose
tensions would not be positive or would exceed ``control.max_tension`` is
refused, and the previous setpoint stays.

On the paper's rig the tensions are weights hung on the two lines
(``control.actuation: weights``, the default): the log and the
``/diagnostics`` status ``musculo_ros/commander`` then state the mass to
hang on each line (F/g, g = 9.80665 m/s^2, in grams), and the setpoints
tell the experimenter, the monitor and the recording what was hung.
With ``actuators`` they drive the rig's actuators.
"""

import sys

from musculo_ros.core.config import config_from_parameters, RIG_PARAMETERS
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import commanded_tensions, hanging_mass
from musculo_ros.core.node_parameters import COMMANDER_PARAMETERS
from musculo_ros.core.ramp import Ramp
from musculo_ros.core.vocabulary import Level
from musculo_ros.nodes import topics
from musculo_ros.nodes.node_support import declare_rig, run, updated_values
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node


# What `ros2 param set /commander ...` may change; the rest is read-only.
LIVE_PARAMETERS = ('theta_d', 'control.muscle1_tension', 'control.max_tension',
                   'publish_rate', 'ramp_time')


class Commander(Node):
    """Computes v(theta_d) and keeps the rig supplied with it."""

    executable = 'commander'

    def __init__(self, **options):
        # options (context, parameter_overrides, ...) are for in-process tests.
        super().__init__('commander', **options)
        self._specs = RIG_PARAMETERS + COMMANDER_PARAMETERS
        config, values = declare_rig(self, COMMANDER_PARAMETERS, LIVE_PARAMETERS)
        tensions = self._plan(config)
        self._setpoints = topics.publisher(self, topics.TENSION_SETPOINTS)
        self._theta_d = topics.publisher(self, topics.THETA_D)
        self._diagnostics = topics.publisher(self, topics.DIAGNOSTICS)
        self._actuation = values['control.actuation']
        self._target = (config.theta_d, tensions)
        # The ramp starts from zero: a rig that was limp takes the load gradually.
        self._ramp = Ramp(np.zeros(2), tensions, values['ramp_time'],
                          lead=1.0 / values['publish_rate'])
        self._publish_target(config.theta_d, tensions)
        self._timer = self.create_timer(1.0 / values['publish_rate'], self._publish_setpoint)
        self.create_timer(1.0, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    @staticmethod
    def _plan(config):
        return commanded_tensions(config.geometry, config.theta_d,
                                  config.control.muscle1_tension, config.control.max_tension)

    def _publish_target(self, theta_d, tensions):
        self._target = (theta_d, tensions)
        self._theta_d.publish(topics.theta_d_message(theta_d))
        grams = 1e3 * hanging_mass(tensions)
        hang = (f': hang {grams[0]:.1f} g on line 1 and {grams[1]:.1f} g on line 2'
                if self._actuation == 'weights' else '')
        self.get_logger().info(
            f'theta_d = {theta_d:.6f} rad -> v(theta_d) = ({tensions[0]:.4f}, '
            f'{tensions[1]:.4f}) N{hang}')

    def _publish_diagnostics(self):
        theta_d, tensions = self._target
        grams = 1e3 * hanging_mass(tensions)
        values = {'theta_d': f'{theta_d:.9g}', 'actuation': self._actuation,
                  'muscle1_tension': f'{tensions[0]:.6g}', 'muscle2_tension': f'{tensions[1]:.6g}',
                  'muscle1_mass_g': f'{grams[0]:.1f}', 'muscle2_mass_g': f'{grams[1]:.1f}'}
        text = (f'hang {grams[0]:.1f} g and {grams[1]:.1f} g' if self._actuation == 'weights'
                else f'commanding {tensions[0]:.4f} N and {tensions[1]:.4f} N')
        self._diagnostics.publish(topics.diagnostics_message(
            self.get_clock().now().to_msg(), int(Level.OK), text, values,
            name=topics.COMMANDER_STATUS_NAME))

    def _publish_setpoint(self):
        self._setpoints.publish(topics.setpoint_message(self._ramp.at(self._now())))

    def _on_set_parameters(self, parameters):
        values = updated_values(self, self._specs, parameters)
        try:
            config = config_from_parameters(values)
            tensions = self._plan(config)
        except InvalidParameter as error:
            self.get_logger().warning(f'refused: {error}')
            return SetParametersResult(successful=False, reason=str(error))
        self._ramp = Ramp(self._ramp.at(self._now()), tensions, values['ramp_time'])
        if any(p.name == 'publish_rate' for p in parameters):
            self._timer.timer_period_ns = int(1e9 / values['publish_rate'])
        # The new setpoint goes out at once, and before the target it belongs to.
        self._publish_setpoint()
        self._publish_target(config.theta_d, tensions)
        return SetParametersResult(successful=True)


def main(args=None):
    return run(Commander, args)


if __name__ == '__main__':
    sys.exit(main())
