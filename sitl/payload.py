"""The UAV's rescue payload: executes RESCUE_OFFLOAD_COMMAND in a rescue world, streams RESCUE_UAV_STATE.

It sees the flight only through `position()` and the track it records from it.
`PayloadNode` runs it as its own MAVLink component (`PAYLOAD_COMPID` of the UAV's
system, its own socket): offload commands are addressed to that component, and its
results and RESCUE_UAV_STATE come from it. Its position is either the builtin
autopilot's flight state, read in process (exact at every physics step, so the
builtin SITL behaves as before), or the autopilot's own GLOBAL_POSITION_INT as it
arrives on the node's socket (beside a PX4 it does not own: PX4 SITL sends its
onboard-payload link to 14030 + instance).
"""

from __future__ import annotations

import math
import threading
from typing import Callable, Optional

import numpy as np

from mavlink_bridge.contract import AUTOPILOT_COMPID, PAYLOAD_COMPID
from mavlink_bridge.dialect import rescue as mavlink

from .services import CommandServer, MavNode, StreamServer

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
        return self.mav.rescue_uav_state_encode(
            slot, float(pos[0]), float(pos[1]), tx_power, bandwidth, used_wh, left_wh
        )

    def _h_offload_command(self, msg, addr) -> None:
        if self.world is None:
            self.reject(msg, addr)
            return
        self.world.offload(self, msg, addr)

    def reject(self, msg, addr) -> None:
        """RESCUE_OFFLOAD_RESULT REJECTED for command `msg`, to its sender (from any thread)."""
        self.link.post(
            self.mav.rescue_offload_result_encode(
                msg.task_id,
                msg.slot,
                mavlink.RESCUE_RESULT_REJECTED,
                mavlink.RESCUE_TARGET_LOCAL,
                -1,
                0,
                msg.local_share,
                *([0.0] * 9),
            ),
            addr,
        )

    def send(self, msg, addr) -> None:
        """From the link's I/O thread."""
        self.link.send(msg, addr)

    def queue(self, msg, addr) -> None:
        """From any thread (the physics thread sends results this way)."""
        self.link.queue(msg, addr)


class AutopilotPosition:
    """The UAV's position (ENU metres from the zone origin) from its autopilot's GLOBAL_POSITION_INT.

    Only frames from the autopilot component of the payload's own system count; until the first
    one arrives the position is `fallback` (the UAV's home). `time_boot_ms` is the autopilot's
    clock of the latest fix (PX4's lockstep time).
    """

    def __init__(self, sysid: int, geodesy, fallback: tuple[float, float, float]):
        self.sysid = sysid
        self.geodesy = geodesy
        self._pos = np.asarray(fallback, dtype=float)
        self.fixes = 0
        self.time_boot_ms = 0
        self.home_seen = False
        """The autopilot has set its home (PX4 does once its estimator holds a global position)."""
        self.lock = threading.Lock()

    def __call__(self) -> np.ndarray:
        with self.lock:
            return self._pos.copy()

    def on_home_position(self, msg, addr) -> None:
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == AUTOPILOT_COMPID:
            self.home_seen = True

    def on_global_position(self, msg, addr) -> None:
        if msg.get_srcSystem() != self.sysid or msg.get_srcComponent() != AUTOPILOT_COMPID:
            return
        lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
        if not (math.isfinite(lat) and math.isfinite(lon)) or (msg.lat == 0 and msg.lon == 0):
            return  # no fix yet
        e, n, _ = self.geodesy.to_enu(lat, lon, self.geodesy.h0)
        with self.lock:
            self._pos = np.array([e, n, msg.relative_alt * 1e-3])
            self.fixes += 1
            self.time_boot_ms = msg.time_boot_ms


class PayloadNode(MavNode):
    """UAV `sysid − 1`'s rescue payload as a MAVLink component of its own (see the module docstring).

    `position` is a callable (the builtin autopilot's state) or None: then the position comes from
    the autopilot's GLOBAL_POSITION_INT received on this node's socket (`AutopilotPosition`).
    """

    NAME = "payload"

    def __init__(
        self,
        sysid: int,
        *,
        clock,
        targets: list,
        geodesy=None,
        home=(0.0, 0.0, 0.0),
        position: Optional[Callable[[], np.ndarray]] = None,
        autopilot_addr: Optional[tuple] = None,
        **kw,
    ):
        super().__init__(sysid, clock=clock, targets=targets, compid=PAYLOAD_COMPID, **kw)
        self.autopilot_addr = autopilot_addr
        """Where the autopilot's telemetry comes from: always read, never rate-limited as a stranger's."""
        self.autopilot_position = None
        if position is None:
            self.autopilot_position = position = AutopilotPosition(sysid, geodesy, home)
            self.on("GLOBAL_POSITION_INT", position.on_global_position)
            self.on("HOME_POSITION", position.on_home_position)
        self.telemetry = StreamServer(self, {mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0})
        self.telemetry.provide(
            mavlink.MAVLINK_MSG_ID_HEARTBEAT,
            lambda: self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
            ),
        )
        self.commands = CommandServer(self)
        self.telemetry.serve_commands(self.commands)
        self.payload = RescuePayload(self, self.telemetry, position=position)

    def _admit(self, addr, now: float) -> bool:
        return addr == self.autopilot_addr or super()._admit(addr, now)

    def destinations(self) -> list:
        """Its configured targets only: a PX4 that streams to this node is not streamed back to
        (PX4 forwards what it receives to its other links, the controller would see every frame twice)."""
        return list(self.targets)
