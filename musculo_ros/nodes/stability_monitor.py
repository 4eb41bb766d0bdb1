"""
``stability_monitor``: checks the observed convergence against the theory.

    ros2 run musculo_ros stability_monitor [--ros-args -p session:=trial-07]

Subscribes to ``/joint_states``, ``/tension_setpoints`` and ``/theta_d``.
For each new command it analyses the tensions actually applied (theorem,
exact criterion, equilibria, basin) and logs one summary line; it tracks
the motion (waiting, converging, converged, diverged, stale) and
publishes ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` with one
status, ``musculo_ros/stability``, whose ``run`` key
(``<session>/<run number>``) says which run it is the verdict of. Every
decision is :class:`musculo_ros.core.observation.MonitorCore`'s (the same
that ``analyze_bag`` replays over a bag); this node only turns messages
into its events and its status into ``/diagnostics``.
"""

import sys
import time
import uuid

from musculo_ros.core.monitor_rules import mismatch_text, summary_line
from musculo_ros.core.node_parameters import JOINT_NAME, MONITOR_PARAMETERS
from musculo_ros.core.observation import MonitorCore, MonitorSettings
from musculo_ros.nodes import topics
from musculo_ros.nodes.node_support import declare_rig, run
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

# How often the ROS graph is asked who publishes /joint_states (s).
_SOURCES_PERIOD = 0.5


class StabilityMonitor(Node):
    """Analyses each command and watches the joint converge, or not."""

    executable = 'stability_monitor'

    def __init__(self, **options):
        # options (context, parameter_overrides, ...) are for in-process tests.
        super().__init__('stability_monitor', **options)
        self._config, values = declare_rig(self, MONITOR_PARAMETERS + (JOINT_NAME,))
        self._joint_name = values['joint_name']
        self.session = values['session'] or uuid.uuid4().hex[:12]
        self._core = MonitorCore(self._config, MonitorSettings.from_parameters(values))
        self._diagnostics = topics.publisher(self, topics.DIAGNOSTICS)
        topics.subscription(self, topics.JOINT_STATES, self._on_joint_state,
                            depth=topics.MONITOR_JOINT_STATE_DEPTH)
        topics.subscription(self, topics.TENSION_SETPOINTS, self._on_setpoint)
        topics.subscription(self, topics.THETA_D, self._on_theta_d)
        # Steady clock: staleness and diagnostics must go on when /clock stops.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / values['diagnostic_rate'], self._publish_diagnostics,
                          clock=steady)
        self.create_timer(min(0.05, values['stale_timeout'] / 4.0), self._check_stale,
                          clock=steady)
        self.create_timer(_SOURCES_PERIOD, self._check_sources, clock=steady)
        self.get_logger().info(f'monitoring session {self.session}')

    # --- inputs: each message becomes an event of the core ------------------------

    def _drop(self, topic, error):
        self.get_logger().warning(topics.dropped_text(topic, error),
                                  throttle_duration_sec=topics.WARN_THROTTLE)

    def _on_theta_d(self, message):
        try:
            theta_d = topics.parse_theta_d(message)
        except ValueError as error:
            return self._drop(topics.THETA_D, error)
        self._log(self._core.target(theta_d, time.monotonic()))

    def _on_setpoint(self, message):
        try:
            tensions = topics.parse_setpoint(message)
        except ValueError as error:
            return self._drop(topics.TENSION_SETPOINTS, error)
        self._log(self._core.setpoint(tensions, time.monotonic()))

    def _on_joint_state(self, message):
        try:
            sample = topics.parse_joint_state(message, self._joint_name)
        except ValueError as error:
            return self._drop(topics.JOINT_STATES, error)
        self._log(self._core.joint_state(sample, time.monotonic()))

    def _check_stale(self):
        self._log(self._core.check_stale(time.monotonic()))

    def _check_sources(self):
        infos = self.get_publishers_info_by_topic(f'/{topics.JOINT_STATES}')
        # One entry per publisher: two processes of one name count twice.
        error = self._core.set_publishers(f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                                          for i in infos)
        if error is not None:
            self.get_logger().error(error)

    def _log(self, change):
        core = self._core
        if change.warning is not None:
            self.get_logger().warning(change.warning)
        if change.mismatch:
            self.get_logger().warning(mismatch_text(core.tensions, core.theta_d),
                                      throttle_duration_sec=10.0)
        if change.new_command is not None:
            self.get_logger().info(f'run {change.run}: {summary_line(change.new_command)}')
        line = core.transition_line(change)
        if line is not None:
            self.get_logger().info(line)

    # --- output --------------------------------------------------------------

    def status_values(self):
        """Return the key/values of the status as it stands."""
        return self._core.status(self.session)[2]

    def _publish_diagnostics(self):
        level, text, values = self._core.status(self.session)
        self._diagnostics.publish(topics.diagnostics_message(
            self.get_clock().now().to_msg(), level, text, values))


def main(args=None):
    return run(StabilityMonitor, args)


if __name__ == '__main__':
    sys.exit(main())
