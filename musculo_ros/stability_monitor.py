"""
``stability_monitor``: checks the observed convergence against the theory.

    ros2 run musculo_ros stability_monitor

Subscribes to ``/joint_states``, ``/tension_setpoints`` and ``/theta_d``.
For each new command it analyses the tensions actually applied (theorem,
exact criterion, equilibria, basin) and logs one summary line; it tracks
the motion (waiting, converging, converged, diverged, stale) and
publishes ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` with one
status, ``musculo_ros/stability``.
"""

import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from musculo_ros.config import MONITOR_PARAMETERS, SIM_RIG_PARAMETERS
from musculo_ros.convergence import (CONVERGED, ConvergenceTracker, CONVERGING, DIVERGED,
                                     STALE, WAITING)
from musculo_ros.model import potential_slope
from musculo_ros.node_support import declare_rig, run
from musculo_ros.stability import analyse
from musculo_ros.topics import (check_setpoint, JOINT_STATE_DEPTH, LATCHED, seconds,
                                WARN_THROTTLE)
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

STATUS_NAME = 'musculo_ros/stability'
HARDWARE_ID = 'musculo_ros_rig'
_JOINT_NAME = next(spec for spec in SIM_RIG_PARAMETERS if spec.name == 'joint_name')
# Tensions closer than this (relative) to the last analysed ones are the same command.
_SAME_COMMAND = 1e-9
# Tensions balance at theta_d when |P'(theta_d)| is below this share of |F| |J|.
_BALANCED = 1e-6
# Wall seconds of unbalanced commands before the monitor warns.
_UNBALANCED_PATIENCE = 2.0


def summary_line(analysis):
    """Return the one-line summary logged for each new command."""
    theorem = 'guaranteed by thm:sc' if analysis.theorem.holds else 'NOT guaranteed by thm:sc'
    equilibria = ', '.join(f'{e.theta:+.4f}{"s" if e.stable else "u"}'
                           for e in analysis.equilibria) or 'none'
    basin = ('none' if analysis.basin is None
             else f'[{analysis.basin[0]:+.4f}, {analysis.basin[1]:+.4f}]')
    return (f'theta_d = {analysis.theta_d:.6f} rad, F = ({analysis.tensions[0]:.4f}, '
            f"{analysis.tensions[1]:.4f}) N: {theorem}; P''(theta_d) = "
            f'{analysis.stiffness:+.5g} N m/rad ({analysis.exact_verdict}); '
            f'equilibria {equilibria} rad (s stable, u unstable); basin {basin} rad')


class StabilityMonitor(Node):
    """Analyses each command and watches the joint converge, or not."""

    executable = 'stability_monitor'

    def __init__(self):
        super().__init__('stability_monitor')
        self._config, values = declare_rig(self, MONITOR_PARAMETERS + (_JOINT_NAME,))
        self._joint_name = values['joint_name']
        self._stale_timeout = values['stale_timeout']
        self._tracker = ConvergenceTracker(values['tolerance'], values['settle_window'],
                                           values['rest_velocity'], values['effort_tolerance'])
        self._theta_d = None
        self._tensions = None
        self._analysed = None
        self._unbalanced_since = None  # steady-clock seconds
        self._last_joint_state = None  # steady-clock seconds
        self._diagnostics = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        self.create_subscription(JointState, 'joint_states', self._on_joint_state,
                                 JOINT_STATE_DEPTH)
        self.create_subscription(Float64MultiArray, 'tension_setpoints', self._on_setpoint, 10)
        self.create_subscription(Float64, 'theta_d', self._on_theta_d, LATCHED)
        # Steady clock: staleness and diagnostics must go on when /clock stops.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / values['diagnostic_rate'], self._publish_diagnostics,
                          clock=steady)
        self.create_timer(min(0.05, self._stale_timeout / 4.0), self._check_stale, clock=steady)

    # --- inputs --------------------------------------------------------------

    def _on_theta_d(self, message):
        if not math.isfinite(message.data):
            self.get_logger().warning(f'dropped /theta_d: data must be finite, got '
                                      f'{message.data}', throttle_duration_sec=WARN_THROTTLE)
            return
        self._theta_d = float(message.data)
        self._maybe_analyse()

    def _on_setpoint(self, message):
        try:
            self._tensions = np.array(check_setpoint(message))
        except ValueError as error:
            self.get_logger().warning(f'dropped a setpoint on /tension_setpoints: {error}',
                                      throttle_duration_sec=WARN_THROTTLE)
            return
        self._maybe_analyse()

    def _maybe_analyse(self):
        if self._theta_d is None or self._tensions is None:
            return
        if not self._balanced():
            # A target without its tensions yet (or tensions mid-ramp): no command
            # to judge until the tensions balance at theta_d. Lasting, it is a
            # misconfiguration worth a word (nodes on different parameter files).
            now = time.monotonic()
            self._unbalanced_since = self._unbalanced_since or now
            if now - self._unbalanced_since > _UNBALANCED_PATIENCE:
                self.get_logger().warning(
                    f'tensions ({self._tensions[0]:.4f}, {self._tensions[1]:.4f}) N do not '
                    f'balance at theta_d = {self._theta_d:.6f} rad for this geometry: are all '
                    'nodes on the same parameter file?', throttle_duration_sec=10.0)
            return
        self._unbalanced_since = None
        rescaled = False
        if self._analysed is not None:
            theta_d, tensions = self._analysed
            if theta_d == self._theta_d and np.allclose(
                    tensions, self._tensions, rtol=_SAME_COMMAND, atol=0.0):
                return
            # The same direction, scaled (a ramp of the commander): the same run.
            rescaled = theta_d == self._theta_d and np.allclose(
                tensions / np.sum(tensions), self._tensions / np.sum(self._tensions),
                rtol=_SAME_COMMAND, atol=0.0)
        self._analysed = (self._theta_d, self._tensions.copy())
        analysis = analyse(self._config, theta_d=self._theta_d, tensions=self._tensions,
                           with_stable_set=False)
        if rescaled:
            self._tracker.rescale(analysis)
            return
        self._tracker.command(analysis, self._config.geometry, self._config.dynamics)
        self.get_logger().info(summary_line(analysis))

    def _balanced(self):
        geometry = self._config.geometry
        if not np.any(self._tensions):
            return False
        scale = float(np.sum(self._tensions) * np.max(np.abs(geometry.moment_arms(
            self._theta_d))))
        slope = float(potential_slope(geometry, self._theta_d, self._tensions))
        return abs(slope) <= _BALANCED * scale

    def _on_joint_state(self, message):
        try:
            index = list(message.name).index(self._joint_name)
            theta = float(message.position[index])
            omega = float(message.velocity[index])
            effort = float(message.effort[index]) if len(message.effort) > index else None
        except (ValueError, IndexError):
            self.get_logger().warning(
                f'dropped a joint state: name, position or velocity lack joint '
                f'{self._joint_name!r}',
                throttle_duration_sec=WARN_THROTTLE)
            return
        if not (math.isfinite(theta) and math.isfinite(omega)):
            self.get_logger().warning('dropped a joint state: position and velocity must be '
                                      'finite', throttle_duration_sec=WARN_THROTTLE)
            return
        self._last_joint_state = time.monotonic()
        before = self._tracker.state
        after = self._tracker.update(seconds(message.header.stamp), theta, omega, effort)
        if after != before:
            self._log_transition(before, after)

    def _check_stale(self):
        if self._last_joint_state is None or self._tracker.state == STALE:
            return
        if time.monotonic() - self._last_joint_state > self._stale_timeout:
            before = self._tracker.state
            self._tracker.mark_stale()
            self._log_transition(before, STALE)

    def _log_transition(self, before, after):
        tracker = self._tracker
        detail = ''
        if after == CONVERGED:
            detail = f' after {tracker.settling_time:.3f} s'
        elif after == DIVERGED:
            detail = f': resting at {tracker.theta:+.6f} rad ({tracker.resting_place()})'
        elif after == STALE:
            detail = f': no joint state for {self._stale_timeout:g} s'
        self.get_logger().info(f'{before} -> {after}{detail}')

    # --- output --------------------------------------------------------------

    def status(self):
        """Return the DiagnosticStatus of the run as it stands."""
        tracker = self._tracker
        analysis = tracker.analysis
        status = DiagnosticStatus(name=STATUS_NAME, hardware_id=HARDWARE_ID)
        level, message = self._level_and_message()
        status.level, status.message = level, message
        values = {
            'state': tracker.state,
            'theta_d': _text(tracker.theta_d),
            'theta': _text(tracker.theta),
            'error': _text(tracker.error),
            'theorem_holds': _text(None if analysis is None else analysis.theorem.holds),
            'exact_verdict': 'unknown' if analysis is None else analysis.exact_verdict,
            'stiffness': _text(None if analysis is None else analysis.stiffness),
            'settling_time': _text(tracker.settling_time),
            'settling_from': tracker.settling_from,
            'consistent': _text(tracker.consistent),
            'prediction': ('none' if tracker.prediction is None
                           else tracker.prediction.reason),
            'tensions': ('none' if analysis is None
                         else ' '.join(f'{f:.6g}' for f in analysis.tensions)),
            'basin': ('none' if analysis is None or analysis.basin is None
                      else f'{analysis.basin[0]:.6g} {analysis.basin[1]:.6g}'),
            'resting_place': (tracker.resting_place() if tracker.state == DIVERGED
                              else 'none'),
        }
        status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
        return status

    def _level_and_message(self):
        tracker = self._tracker
        analysis = tracker.analysis
        if tracker.state == STALE:
            return DiagnosticStatus.ERROR, 'stale: no joint states'
        if tracker.state == DIVERGED:
            return DiagnosticStatus.ERROR, (
                'diverged' + ('' if tracker.consistent else ', contradicting the prediction'))
        if analysis is None or tracker.state == WAITING:
            return DiagnosticStatus.OK, 'waiting for joint states and a command'
        if analysis.exact_verdict == 'unstable':
            return DiagnosticStatus.ERROR, f'{tracker.state}; theta_d predicted unstable'
        if not tracker.consistent:
            return DiagnosticStatus.ERROR, f'{tracker.state}, contradicting the prediction'
        if not analysis.theorem.holds:
            return DiagnosticStatus.WARN, f'{tracker.state}; theta_d not guaranteed by thm:sc'
        assert tracker.state in (CONVERGING, CONVERGED)
        return DiagnosticStatus.OK, f'{tracker.state} as predicted'

    def _publish_diagnostics(self):
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [self.status()]
        self._diagnostics.publish(array)


def _text(value):
    if value is None:
        return 'none'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float) and math.isnan(value):
        return 'nan'
    return f'{value:.9g}' if isinstance(value, float) else str(value)


def main(args=None):
    return run(StabilityMonitor, args)


if __name__ == '__main__':
    sys.exit(main())
