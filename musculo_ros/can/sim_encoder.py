"""
A CiA 406 encoder in software, for ``sim_rig`` on ``encoder_output:=can``.

It behaves on the bus as the rig's encoder does: a boot-up frame at
start, then pre-operational with a heartbeat (0x1017); it answers SDO
reads and writes of its object dictionary (device type 0x1000,
heartbeat time 0x1017, cyclic timer 0x6200, position 0x6004) and NMT
commands, through the ``canopen`` library's :class:`canopen.LocalNode`;
and once operational it sends TPDO1, the angle quantised to counts.
No ROS here.
"""

from __future__ import annotations

import math
from typing import cast, TYPE_CHECKING

import canopen
from canopen.objectdictionary import datatypes, ODVariable
from canopen.sdo import SdoVariable
from musculo_ros.can import cia406
from musculo_ros.can.cia406 import NmtCommand, NmtState

if TYPE_CHECKING:
    import can
    from musculo_ros.core.encoder import EncoderScaling

# Slack (s) on the cyclic timer's grid against rounding of the caller's times.
_SLACK = 1e-9
# Multi-turn absolute rotary encoder (CiA 406 profile, device type 0x00020196).
DEVICE_TYPE = 0x00020196


def _variable(name: str, index: int, data_type: int, default: int,
              writable: bool = True) -> ODVariable:
    variable = ODVariable(name, index, 0)
    variable.data_type = data_type
    variable.access_type = 'rw' if writable else 'ro'
    variable.default = default
    return variable


def object_dictionary(heartbeat_ms: int, cyclic_period_ms: int) -> canopen.ObjectDictionary:
    """Return the simulated encoder's object dictionary."""
    dictionary = canopen.ObjectDictionary()
    dictionary.add_object(_variable('Device type', cia406.DEVICE_TYPE[0], datatypes.UNSIGNED32,
                                    DEVICE_TYPE, writable=False))
    dictionary.add_object(_variable('Producer heartbeat time', cia406.PRODUCER_HEARTBEAT_TIME[0],
                                    datatypes.UNSIGNED16, heartbeat_ms))
    dictionary.add_object(_variable('Cyclic timer', cia406.CYCLIC_TIMER[0], datatypes.UNSIGNED16,
                                    cyclic_period_ms))
    dictionary.add_object(_variable('Position value', cia406.POSITION_VALUE[0],
                                    datatypes.UNSIGNED32, 0, writable=False))
    return dictionary


def counts_of(theta: float, scaling: EncoderScaling, signed: bool) -> int:
    """
    Return the counter value an encoder of ``scaling`` shows at ``theta`` (rad).

    The inverse of :meth:`musculo_ros.core.encoder.EncoderScaling.angle`,
    quantised down to whole counts and wrapped at ``range_counts`` (into
    the signed range when ``signed``).
    """
    counts = math.floor(scaling.direction * (theta - scaling.zero_offset)
                        * scaling.counts_per_revolution / (2.0 * math.pi))
    if scaling.range_counts:
        counts %= scaling.range_counts
        if signed and counts >= scaling.range_counts // 2:
            counts -= scaling.range_counts
    elif not signed:
        counts %= 2 ** 32
    return counts


class SimulatedEncoder:
    """
    The encoder on ``bus``: :meth:`start` boots it, :meth:`publish` sends its angle.

    TPDO1 goes out only while operational, at most once per cyclic timer
    period (0x6200, in the caller's time: simulated seconds on sim_rig).
    """

    def __init__(self, bus: can.BusABC, node_id: int, scaling: EncoderScaling,
                 signed: bool = False, heartbeat_ms: int = 100,
                 cyclic_period_ms: int = 0) -> None:
        self.node_id = node_id
        self.scaling = scaling
        self.signed = signed
        self.frames_sent = 0
        self._next_due = -math.inf  # caller's time of the next TPDO1 under the cyclic timer
        self._grid_start: float | None = None
        self._network = canopen.Network(bus)
        self._node = canopen.LocalNode(node_id, object_dictionary(heartbeat_ms,
                                                                  cyclic_period_ms))
        self._network.add_node(self._node)
        # After canopen's own NMT handling: a reset command reboots us.
        self._network.subscribe(cia406.NMT_COB_ID, self._on_nmt)
        self._tpdo1 = cia406.tpdo1_cob_id(node_id)

    @property
    def state(self) -> NmtState | None:
        """Return the NMT state, None for one outside CiA 406's (sleep, standby)."""
        try:
            return NmtState(self._node.nmt._state)
        except ValueError:
            return None

    @property
    def cyclic_period(self) -> float:
        """Return the cyclic timer (s), 0 when the master set none."""
        timer = cast(SdoVariable, self._node.sdo[cia406.CYCLIC_TIMER[0]])
        return cast(int, timer.raw) / 1000.0

    def start(self) -> None:
        """Connect to the bus and boot: the boot-up frame, then pre-operational."""
        self._network.connect()
        self.reboot()

    def reboot(self) -> None:
        """Boot again (power cycled): boot-up frame, pre-operational, no TPDO until started."""
        nmt = self._node.nmt
        nmt.stop_heartbeat()
        nmt.send_command(int(NmtCommand.RESET_NODE))  # state 0: sends the boot-up frame
        nmt.send_command(int(NmtCommand.ENTER_PRE_OPERATIONAL))  # and the heartbeat starts

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) == 2 and data[1] in (0, self.node_id) and data[0] in (
                NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            self.reboot()

    def publish(self, t: float, theta: float) -> bool:
        """
        Send TPDO1 for the angle ``theta`` (rad) at time ``t`` (s), if it is due.

        Due once per cyclic timer period, on the grid of the first frame's
        time (with a nanosecond of slack, so that rounding in the caller's
        sample times never skips one). Raises ``can.CanError`` when the bus
        cannot send.
        """
        if self.state is not NmtState.OPERATIONAL or t < self._next_due - _SLACK:
            return False
        period = self.cyclic_period
        counts = counts_of(theta, self.scaling, self.signed)
        cast(SdoVariable, self._node.sdo[cia406.POSITION_VALUE[0]]).raw = counts % 2 ** 32
        self._network.send_message(self._tpdo1, cia406.encode_position(counts, self.signed))
        if period > 0.0:
            if self._grid_start is None:
                self._grid_start = t
            # The next point of the grid from the first frame: no sum of periods to drift.
            periods = math.floor((t - self._grid_start) / period + 1e-6) + 1
            self._next_due = self._grid_start + periods * period
        self.frames_sent += 1
        return True

    def stop(self) -> None:
        """Stop the heartbeat and leave the bus (shutting it down)."""
        self._node.nmt.stop_heartbeat()
        self._network.disconnect()
