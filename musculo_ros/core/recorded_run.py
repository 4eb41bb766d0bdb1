"""
What a bag of a run holds, as arrays on the joint states' clock: :class:`Recording`.

The bag reader (:mod:`musculo_ros.bag.reader`) fills it; the analysis
(:mod:`musculo_ros.core.run_analysis`) and the fit
(:mod:`musculo_ros.core.fit`) read it. Its messages come back as the
monitor's events (:meth:`Recording.events`), in the order the bag
received them. No ROS, no bag library.
"""

from dataclasses import dataclass
import math
from typing import Optional

from musculo_ros.core.node_parameters import JOINT_NAME
from musculo_ros.core.observation import Event, Joint, Setpoint, Target
from musculo_ros.core.onset import JointSample
import numpy as np
import numpy.typing as npt


@dataclass
class Recording:
    """
    What a bag of a run holds, as arrays on the joint states' clock.

    ``t`` (s, the joint states' stamps, increasing), ``theta`` (rad),
    ``omega`` (rad/s), ``effort`` (N m, NaN where none was sent) and
    ``received`` (s, when the bag got each joint state); setpoints
    ``(K, 2)`` N and targets (rad) with their receive times (s).
    ``statuses``: the /diagnostics statuses (:class:`musculo_ros.core.wire.Status`) as received.
    """

    t: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    effort: np.ndarray
    received: np.ndarray
    setpoint_received: np.ndarray
    setpoints: np.ndarray
    theta_d_received: np.ndarray
    theta_d_values: np.ndarray
    joint_name: str = JOINT_NAME.default
    source: str = ''
    storage: str = ''
    recovered: str = ''  # why the bag was read up to where it was cut short, if it was
    statuses: tuple = ()  # wire.Status of /diagnostics, in the order received
    # Where each joint state, setpoint and target came in the bag (its read order),
    # to order messages received at one instant as the bag has them; None: unknown.
    joint_order: Optional[np.ndarray] = None
    setpoint_order: Optional[np.ndarray] = None
    theta_d_order: Optional[np.ndarray] = None

    @property
    def has_effort(self) -> bool:
        """Whether any joint state carries an effort (a simulator's; an encoder has none)."""
        return bool(np.any(np.isfinite(self.effort)))

    def events(self) -> list[Event]:
        """
        Return every joint state, setpoint and target as an ``Event``, in receive order.

        A stable sort on the receive time: messages received at one instant
        (a recorder on a /clock not yet heard stamps them all 0) keep the
        bag's order, or, where that is not known, come joint states first.
        """
        joints = [Joint(float(r), sample_at(self, k)) for k, r in enumerate(self.received)]
        setpoints = [Setpoint(float(r), tuple(float(x) for x in f))
                     for r, f in zip(self.setpoint_received, self.setpoints)]
        targets = [Target(float(r), float(v))
                   for r, v in zip(self.theta_d_received, self.theta_d_values)]
        events = joints + setpoints + targets
        received = np.concatenate([self.received, self.setpoint_received,
                                   self.theta_d_received]).astype(float)
        orders = (self.joint_order, self.setpoint_order, self.theta_d_order)
        if any(order is None for order in orders):
            order = np.arange(len(events))
        else:
            order = np.concatenate([np.asarray(o, dtype=float) for o in orders])
        return [events[k] for k in np.lexsort((order, received))]

    def on_joint_clock(self, received_times: npt.ArrayLike) -> np.ndarray:
        """
        Put events received by the bag at ``received_times`` on the joint states' clock.

        Each goes to the stamp of the first joint state received at or
        after it; one after the last joint state goes past it by the
        difference in receive times.
        """
        order = np.argsort(self.received, kind='stable')
        received, stamps = self.received[order], self.t[order]
        events = np.asarray(received_times, dtype=float)
        index = np.searchsorted(received, events, side='left')
        inside = np.minimum(index, len(received) - 1)
        return np.where(index < len(received), stamps[inside],
                        stamps[-1] + (events - received[-1]))


def sample_at(recording: Recording, index: int) -> JointSample:
    """Return joint state ``index`` of ``recording`` as the monitor takes it (no effort: None)."""
    effort = recording.effort[index]
    return JointSample(float(recording.t[index]), float(recording.theta[index]),
                       float(recording.omega[index]),
                       float(effort) if math.isfinite(effort) else None)
