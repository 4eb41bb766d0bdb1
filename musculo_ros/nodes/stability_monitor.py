"""
``stability_monitor``: checks the observed convergence against the theory.

    ros2 run musculo_ros stability_monitor [--ros-args -p session:=trial-07]

Subscribes to ``/joint_states``, ``/tension_setpoints`` and ``/theta_d``.
For each new command it analyses the tensions actually applied (theorem,
exact criterion, equilibria, basin) and logs one summary line; it tracks
the motion (waiting, converging, converged, diverged, stale) and
publishes ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` with one
status, ``musculo_ros/stability``, whose ``run`` key
(``<session>/<run number>``) says which run it is the verdict of. The
rules are in :mod:`musculo_ros.core.monitor_rules` and
:mod:`musculo_ros.core.convergence`; this node only wires them up.
"""

import sys
import time
import uuid

from musculo_ros.core.config import MONITOR_PARAMETERS, SIM_RIG_PARAMETERS
from musculo_ros.core.convergence import ConvergenceTracker, RunState
from musculo_ros.core.monitor_rules import (classify_command, CommandKind, level_and_message,
                                            MismatchWatch, several_sources, status_values,
                                            summary_line)
from musculo_ros.core.stability import analyse
from musculo_ros.nodes import topics
from musculo_ros.nodes.node_support import declare_rig, run
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

_JOINT_NAME = next(spec for spec in SIM_RIG_PARAMETERS if spec.name == 'joint_name')
# How often the ROS graph is asked who publishes /joint_states (s).
_SOURCES_PERIOD = 0.5


class StabilityMonitor(Node):
    """Analyses each command and watches the joint converge, or not."""

    executable = 'stability_monitor'

    def __init__(self, **options):
        # options (context, parameter_overrides, ...) are for in-process tests.
        super().__init__('stability_monitor', **options)
        self._config, values = declare_rig(self, MONITOR_PARAMETERS + (_JOINT_NAME,))
        self._joint_name = values['joint_name']
        self._stale_timeout = values['stale_timeout']
        self.session = values['session'] or uuid.uuid4().hex[:12]
        self._tracker = ConvergenceTracker(values['tolerance'], values['settle_window'],
                                           values['rest_velocity'], values['effort_tolerance'],
                                           values['release_threshold'])
        self._joint_state_sources = ()  # the nodes publishing /joint_states, from the ROS graph
        self._mismatch = MismatchWatch()
        self._theta_d = None
        self._tensions = None
        self._analysed = None
        self._last_joint_state = None  # steady-clock seconds
        self._diagnostics = topics.publisher(self, topics.DIAGNOSTICS)
        topics.subscription(self, topics.JOINT_STATES, self._on_joint_state)
        topics.subscription(self, topics.TENSION_SETPOINTS, self._on_setpoint)
        topics.subscription(self, topics.THETA_D, self._on_theta_d)
        # Steady clock: staleness and diagnostics must go on when /clock stops.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / values['diagnostic_rate'], self._publish_diagnostics,
                          clock=steady)
        self.create_timer(min(0.05, self._stale_timeout / 4.0), self._check_stale, clock=steady)
        self.create_timer(_SOURCES_PERIOD, self._check_sources, clock=steady)
        self.get_logger().info(f'monitoring session {self.session}')

    # --- inputs --------------------------------------------------------------

    def _drop(self, what, error):
        self.get_logger().warning(f'dropped {what}: {error}',
                                  throttle_duration_sec=topics.WARN_THROTTLE)

    def _on_theta_d(self, message):
        try:
            self._theta_d = topics.parse_theta_d(message)
        except ValueError as error:
            return self._drop('a message on /theta_d', error)
        self._take_command()

    def _on_setpoint(self, message):
        try:
            self._tensions = np.array(topics.parse_setpoint(message))
        except ValueError as error:
            return self._drop('a setpoint on /tension_setpoints', error)
        self._take_command()

    def _take_command(self):
        kind = classify_command(self._config.geometry, self._theta_d, self._tensions,
                                self._analysed)
        if self._mismatch.observe(kind, time.monotonic(), self._tensions):
            self.get_logger().warning(
                f'tensions ({self._tensions[0]:.4f}, {self._tensions[1]:.4f}) N do not '
                f'balance at theta_d = {self._theta_d:.6f} rad for this geometry: are all '
                'nodes on the same parameter file?', throttle_duration_sec=10.0)
        if kind not in (CommandKind.NEW, CommandKind.RESCALED):
            return
        self._analysed = (self._theta_d, self._tensions.copy())
        analysis = analyse(self._config, theta_d=self._theta_d, tensions=self._tensions,
                           with_stable_set=False)
        if kind is CommandKind.RESCALED:
            self._tracker.rescale(analysis)
            return
        before = self._tracker.state
        self._tracker.command(analysis, self._config.geometry, self._config.dynamics)
        self.get_logger().info(f'run {self._tracker.run}: {summary_line(analysis)}')
        self._log_transition(before, self._tracker.state)

    def _on_joint_state(self, message):
        try:
            sample = topics.parse_joint_state(message, self._joint_name)
        except ValueError as error:
            return self._drop('a joint state', error)
        self._last_joint_state = time.monotonic()
        if len(self._joint_state_sources) > 1:
            return  # two rigs' samples interleaved: judged by nobody (the status says ERROR)
        before = self._tracker.state
        after = self._tracker.update(sample.t, sample.theta, sample.omega, sample.effort)
        self._log_transition(before, after)

    def _check_stale(self):
        if self._last_joint_state is None or self._tracker.state is RunState.STALE:
            return
        if time.monotonic() - self._last_joint_state > self._stale_timeout:
            before = self._tracker.state
            self._tracker.mark_stale()
            self._log_transition(before, RunState.STALE)

    def _check_sources(self):
        infos = self.get_publishers_info_by_topic(f'/{topics.JOINT_STATES}')
        # One entry per publisher: two processes of one name count twice.
        publishers = tuple(sorted(f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                                  for i in infos))
        if publishers != self._joint_state_sources:
            error = several_sources(publishers)
            if error is not None:
                self.get_logger().error(error)
            self._joint_state_sources = publishers

    def _log_transition(self, before, after):
        if after is before:
            return
        tracker = self._tracker
        detail = ''
        if after is RunState.CONVERGED:
            detail = f' after {tracker.settling_time:.3f} s (from the {tracker.settling_from})'
        elif after is RunState.DIVERGED:
            detail = (f': resting at {tracker.theta:+.6f} rad, '
                      f'{tracker.resting_place().phrase}')
        elif after is RunState.STALE:
            detail = f': no joint state for {self._stale_timeout:g} s'
        self.get_logger().info(f'run {tracker.run}: {before} -> {after}{detail}')

    # --- output --------------------------------------------------------------

    def status_values(self):
        """Return the key/values of the status as it stands."""
        return status_values(self._tracker, self.session, self._mismatch.mismatched,
                             self._joint_state_sources)

    def _publish_diagnostics(self):
        level, text = level_and_message(self._tracker, self._mismatch.mismatched,
                                        several_sources(self._joint_state_sources))
        self._diagnostics.publish(topics.diagnostics_message(
            self.get_clock().now().to_msg(), level, text, self.status_values()))


def main(args=None):
    return run(StabilityMonitor, args)


if __name__ == '__main__':
    sys.exit(main())
