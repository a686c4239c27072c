"""The UAV's rescue payload: executes RESCUE_OFFLOAD_COMMAND in a rescue world, streams RESCUE_UAV_STATE.

It sees the flight only through `position()` and the track it records from it.
Today it shares its UAV's link (socket, system and component id); given its own
`MavNode` and `Telemetry` it would run as a separate component beside a real PX4.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from mavlink_bridge.dialect import rescue as mavlink

UAV_STATE_HZ = 2.0  # wall


class Track:
    """The horizontal track a UAV flew since the previous slot ended."""

    def __init__(self):
        self.points: list = []

    def add(self, xy) -> None:
        p = (float(xy[0]), float(xy[1]))
        if not self.points or p != self.points[-1]:
            self.points.append(p)


class RescuePayload:
    """The payload of UAV `link.sysid − 1`; `world` (a `sitl.rescue_world.MissionWorld`) runs its tasks."""

    def __init__(self, link, telemetry, *, position: Callable[[], np.ndarray]):
        self.link = link
        self.uav = link.sysid - 1
        self.position = position
        """The UAV's position now, ENU metres (3,)."""
        self.track = Track()
        self.world = None
        link.on("RESCUE_OFFLOAD_COMMAND", self._h_offload_command)
        telemetry.add_stream(mavlink.MAVLINK_MSG_ID_RESCUE_UAV_STATE, UAV_STATE_HZ, self._uav_state_msg)

    @property
    def mav(self):
        return self.link.mav

    # -- the track ----------------------------------------------------------------------
    def sample(self) -> None:
        """Add the current position to the track (each physics step)."""
        self.track.add(self.position())

    def new_leg(self) -> None:
        """Start a new track at the current position (a slot ended)."""
        self.track = Track()
        self.track.add(self.position())

    # -- messages -----------------------------------------------------------------------
    def _uav_state_msg(self):
        if self.world is None:
            return None
        pos = self.position()
        slot, tx_power, bandwidth, used_wh, left_wh = self.world.uav_state(self.uav)
        return self.mav.rescue_uav_state_encode(slot, float(pos[0]), float(pos[1]), tx_power, bandwidth,
                                                used_wh, left_wh)

    def _h_offload_command(self, msg, addr) -> None:
        if self.world is None:
            self.reject(msg, addr)
            return
        self.world.offload(self, msg, addr)

    def reject(self, msg, addr) -> None:
        """RESCUE_OFFLOAD_RESULT REJECTED for command `msg`, to its sender."""
        self.link.send(self.mav.rescue_offload_result_encode(
            msg.task_id, msg.slot, mavlink.RESCUE_RESULT_REJECTED, mavlink.RESCUE_TARGET_LOCAL, -1, 0,
            msg.local_share, *([0.0] * 9)), addr)

    def send(self, msg, addr) -> None:
        """From the link's I/O thread."""
        self.link.send(msg, addr)

    def queue(self, msg, addr) -> None:
        """From any thread (the physics thread sends results this way)."""
        self.link.queue(msg, addr)
