"""A MAVLink 2 multicopter for the SITL: one `Vehicle` per system id, a `Fleet` of them.

Each vehicle identifies as a PX4 quadrotor (``MAV_AUTOPILOT_PX4``,
``MAV_TYPE_QUADROTOR``, compid 1, PX4 ``custom_mode`` encoding) and speaks the
standard microservices, so MAVSDK, MAVProxy and QGroundControl work unmodified:

* streams: HEARTBEAT, SYS_STATUS (all sensors present/enabled/healthy, PREARM
  bit), GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE, ATTITUDE_QUATERNION,
  EXTENDED_SYS_STATE, HOME_POSITION, BATTERY_STATUS, MISSION_CURRENT,
  GPS_RAW_INT, VFR_HUD, ALTITUDE, SYSTEM_TIME; rates settable with
  MAV_CMD_SET_MESSAGE_INTERVAL, one-shots with MAV_CMD_REQUEST_MESSAGE;
* COMMAND_LONG / COMMAND_INT, answered by exactly one COMMAND_ACK addressed to
  the sender (system, component and UDP address);
* SET_MODE; the mission protocol (INT and legacy float items, upload, download,
  CLEAR_ALL, SET_CURRENT, MISSION_ITEM_REACHED / MISSION_CURRENT in flight) for
  mission, fence and rally lists;
* a small parameter server (PX4 names; INT32 values byte-wise encoded as PX4
  does), PING and TIMESYNC.

Sockets (PX4 convention, see DESIGN.md "MAVLink contract"): UAV i (0-based) has
sysid i+1 and a UDP socket bound to ``local_port`` (0 = ephemeral); it *sends* its
streams to 127.0.0.1:(base_port + i) — where MAVSDK listens with
``udpin://0.0.0.0:14540`` — and, when configured, to a GCS address (14550), and to
every address that has sent it a valid MAVLink frame in the last few seconds.
Replies (acks, mission and parameter transfers) go to the address they answer.

Threads: each vehicle runs its protocol I/O in its own thread (wall-clock
timing: MAVSDK retries after 0.5 s whatever the speed-up); a `Fleet` steps the
kinematics of all its vehicles in one physics thread on a shared `SimClock`
(sim time = wall time x speedup). The two only share a short lock around the
vehicle state, so physics never stalls the protocol.

Flight model: kinematic position tracking. Horizontal moves toward the target
ramp up at MPC_ACC_HOR (3 m/s²) to the cruise speed (MPC_XY_CRUISE, or a
DO_CHANGE_SPEED / DO_REPOSITION speed, capped at MPC_XY_VEL_MAX) and brake at
the same rate to stop on the target; vertical moves at the climb/descent
limits; take-off and landing are vertical moves; flat ground at the origin
altitude. The physics step (`Fleet(physics_dt=…)`, 0.05 s of sim time) is the
control step too. Not modelled: pre-flight auto-disarm
(COM_DISARM_PRFLT, it would race wall-clock clients at high speed-up),
failsafes, wind, RC, offboard.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np
from mavlink_bridge.dialect import rescue as mavlink

from .node import COMP_ID, MavNode  # noqa: F401  (COMP_ID re-exported)

log = logging.getLogger(__name__)

from mavlink_bridge.contract import (  # noqa: F401  (re-exported for the SITL's users)
    DEFAULT_BASE_PORT, DEFAULT_GCS, MODE_LAND, MODE_LOITER, MODE_MISSION, MODE_NAMES, MODE_POSCTL,
    MODE_RTL, MODE_TAKEOFF, PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_READY,
    PX4_AUTO_RTL, PX4_AUTO_TAKEOFF, PX4_MAIN_ACRO, PX4_MAIN_ALTCTL, PX4_MAIN_AUTO, PX4_MAIN_MANUAL,
    PX4_MAIN_OFFBOARD, PX4_MAIN_POSCTL, PX4_MAIN_STABILIZED, px4_custom_mode, px4_decode_custom_mode)
from sitl.model.geodesy import DEFAULT_ORIGIN, Geodesy  # noqa: F401

SUPPORTED_MODES = {MODE_POSCTL, MODE_TAKEOFF, MODE_LOITER, MODE_MISSION, MODE_RTL, MODE_LAND}


# --------------------------------------------------------------------------- constants
_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
# PX4 1.15.0 release (major.minor.patch.type, type 0xFF = release)
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force
MAX_MISSION_ITEMS = 1000
UPLOAD_RETRY_S = 0.25  # wall: re-request a missing item after this long
UPLOAD_MAX_RETRIES = 8

_GLOBAL_FRAMES_AMSL = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT}
_GLOBAL_FRAMES_REL = {
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,  # flat ground: terrain == home
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
_NAV_POSITION_CMDS = {
    mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_NAV_LOITER_TURNS,
    mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND,
}
_POSITION_COMMANDS = {  # COMMAND_INT x/y are lat/lon*1e7 for these
    mavlink.MAV_CMD_DO_REPOSITION,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_DO_SET_HOME,
}

# name -> (default, MAV_PARAM_TYPE); PX4 names. NAV_ACC_RAD defaults to 2 m here
# (PX4: 10 m) so waypoints are met closely in the kinematic model.
DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    "MIS_TAKEOFF_ALT": (2.5, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_XY_CRUISE": (5.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_XY_VEL_MAX": (12.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_Z_VEL_MAX_UP": (3.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_Z_VEL_MAX_DN": (1.5, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_TKO_SPEED": (1.5, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_LAND_SPEED": (0.7, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_ACC_HOR": (3.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "RTL_RETURN_ALT": (60.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "NAV_ACC_RAD": (2.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "COM_DISARM_LAND": (2.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "BAT1_CAPACITY": (5000.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "BAT1_N_CELLS": (4, mavlink.MAV_PARAM_TYPE_INT32),
    "MAV_SYS_ID": (1, mavlink.MAV_PARAM_TYPE_INT32),
    "SYS_AUTOSTART": (10015, mavlink.MAV_PARAM_TYPE_INT32),
}
_INT_TYPES = {
    mavlink.MAV_PARAM_TYPE_UINT8,
    mavlink.MAV_PARAM_TYPE_INT8,
    mavlink.MAV_PARAM_TYPE_UINT16,
    mavlink.MAV_PARAM_TYPE_INT16,
    mavlink.MAV_PARAM_TYPE_UINT32,
    mavlink.MAV_PARAM_TYPE_INT32,
}

# default stream rates, Hz of wall-clock time
DEFAULT_STREAMS: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: 4.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mavlink.MAVLINK_MSG_ID_RESCUE_UAV_STATE: 2.0,
}


def _finite(v) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


# --------------------------------------------------------------------------- clock
class SimClock:
    """Simulated time, advanced by the physics thread: sim = wall x speedup."""

    def __init__(self, speedup: float = 1.0):
        if not (speedup > 0 and math.isfinite(speedup)):
            raise ValueError(f"speedup must be a positive number, got {speedup!r}")
        self.speedup = float(speedup)
        self.time = 0.0  # sim seconds since start

    def advance(self, dt: float) -> None:
        self.time += dt


# --------------------------------------------------------------------------- mission items
@dataclass
class Item:
    """One stored mission item, as MISSION_ITEM_INT carries it."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0


@dataclass
class _Upload:
    addr: tuple
    sysid: int
    compid: int
    mission_type: int
    count: int
    items: list = field(default_factory=list)
    last_wall: float = 0.0
    retries: int = 0


# --------------------------------------------------------------------------- vehicle
class Vehicle(MavNode):
    """One simulated PX4 quadrotor answering MAVLink 2 over UDP.

    `start()` opens the socket and starts the I/O thread; physics is advanced by
    calling `step(dt)` (a `Fleet` does that from its own thread).
    """

    NAME = "uav"
    DEFAULT_STREAMS = DEFAULT_STREAMS

    def __init__(
        self,
        sysid: int,
        *,
        clock: SimClock,
        geodesy: Geodesy = Geodesy(),
        home_enu: tuple[float, float] = (0.0, 0.0),
        api_addr: Optional[tuple[str, int]] = None,
        gcs_addr: Optional[tuple[str, int]] = None,
        bind_host: str = "0.0.0.0",
        local_port: int = 0,
        params: Optional[dict[str, float]] = None,
        signing_key: Optional[bytes] = None,
    ):
        super().__init__(sysid, clock=clock, targets=[api_addr, gcs_addr], bind_host=bind_host,
                         local_port=local_port, signing_key=signing_key)
        self.geo = geodesy

        # parameters
        self._param_names = list(DEFAULT_PARAMS)
        self._params = {k: v for k, (v, _t) in DEFAULT_PARAMS.items()}
        self._param_types = {k: t for k, (_v, t) in DEFAULT_PARAMS.items()}
        self._params["MAV_SYS_ID"] = sysid
        for k, v in (params or {}).items():
            if k not in self._params:
                self._param_names.append(k)
                self._param_types[k] = mavlink.MAV_PARAM_TYPE_REAL32
            self._params[k] = v

        # vehicle state (ENU about the origin; ground is u = 0)
        self.home = np.array([home_enu[0], home_enu[1], 0.0])
        self.pos = self.home.copy()
        self.vel = np.zeros(3)
        self._v_xy = 0.0  # horizontal speed along the track (acceleration-limited)
        self.yaw = 0.0  # rad, from north, clockwise (NED yaw)
        self.armed = False
        self.mode = MODE_LOITER
        self.landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND
        self.battery = 1.0  # remaining fraction
        self._hold = self.pos.copy()
        self._takeoff_alt = None  # m above home for the current take-off
        self._disarm_at: Optional[float] = None
        self._speed_override: Optional[float] = None
        self._rtl_phase = "climb"
        self._mission_takeoff = False
        self._mission_target: Optional[np.ndarray] = None
        self._mission_target_seq = -1
        self._mission_hold_until: Optional[float] = None
        self._mission_landing = False

        # missions per MAV_MISSION_TYPE
        self.missions: dict[int, list[Item]] = {0: [], 1: [], 2: []}
        self.mission_current = 0
        self.mission_state = mavlink.MISSION_STATE_NO_MISSION
        self._upload: Optional[_Upload] = None
        self._last_upload: Optional[tuple] = None  # (addr, mission_type, count) for a lost final ACK

        self._last_hb_key = None
        self._last_landed = None
        self.mission_world = None  # a sitl.mission.MissionWorld executes offload commands
        self.commands_received = 0  # for tests / diagnostics
        self.acks_sent = 0

    # ------------------------------------------------------------------ derived state
    def param(self, name: str) -> float:
        return float(self._params[name])

    @property
    def in_air(self) -> bool:
        return self.landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND

    def geodetic(self) -> tuple[float, float, float]:
        """(lat, lon, alt AMSL) of the vehicle."""
        return self.geo.to_geodetic(*self.pos)

    def _cruise(self) -> float:
        v = self._speed_override if self._speed_override else self.param("MPC_XY_CRUISE")
        return max(0.1, min(v, self.param("MPC_XY_VEL_MAX")))

    # ------------------------------------------------------------------ physics
    def step(self, dt: float) -> None:
        """Advance the kinematics by dt sim seconds."""
        if dt <= 0:
            return
        with self._lock:
            self._step(dt)

    def _step(self, dt: float) -> None:
        now = self.clock.time
        prev = self.pos.copy()
        if not self.armed:
            if self.pos[2] > 0.0:  # force-disarmed in the air: falls
                self.pos[2] = 0.0
            self.landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND
            self.vel[:] = 0.0
        else:
            if self._disarm_at is not None and now >= self._disarm_at:
                self._disarm_at = None
                self._do_disarm()
            else:
                self._step_mode(dt, now)
        self.vel = (self.pos - prev) / dt
        sp = float(np.hypot(self.vel[0], self.vel[1]))
        if sp > 0.3:
            self.yaw = math.atan2(self.vel[0], self.vel[1])
        # battery: from the mission world's energies (SPEC §6) when there is one, else a nominal drain
        if self.armed and self.mission_world is None:
            rate = 1.0 / 1200.0 if self.in_air else 1.0 / 6000.0
            self.battery = max(0.0, self.battery - rate * dt)

    def _step_mode(self, dt: float, now: float) -> None:
        mode = self.mode
        on_ground = self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        if mode == MODE_TAKEOFF:
            alt = self._takeoff_alt if self._takeoff_alt is not None else self.param("MIS_TAKEOFF_ALT")
            target = np.array([self.pos[0], self.pos[1], self.home[2] + alt])
            self._disarm_at = None
            self.landed_state = mavlink.MAV_LANDED_STATE_TAKEOFF
            if self._move(target, dt, v_up=self.param("MPC_TKO_SPEED")):
                self.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
                self._takeoff_alt = None
                self._enter_mode(MODE_LOITER)
        elif mode in (MODE_LOITER, MODE_POSCTL):
            if not on_ground:
                self._move(self._hold, dt)
        elif mode == MODE_LAND:
            self._step_land(dt)
        elif mode == MODE_RTL:
            self._step_rtl(dt)
        elif mode == MODE_MISSION:
            self._step_mission(dt, now)

    def _move(self, target, dt, v_xy=None, v_up=None, v_dn=None) -> bool:
        """Move toward target with speed and acceleration limits; True when there.

        Horizontally the speed along the track ramps at MPC_ACC_HOR up to the cruise speed and
        brakes at the same rate so as to stop at the target (v ≤ √(2·a·d)); a new target turns
        the track at once, keeping the speed. Vertically: rate limits only.
        """
        v_xy = self._cruise() if v_xy is None else v_xy
        v_up = self.param("MPC_Z_VEL_MAX_UP") if v_up is None else v_up
        v_dn = self.param("MPC_Z_VEL_MAX_DN") if v_dn is None else v_dn
        d = np.asarray(target, float) - self.pos
        dist = float(np.hypot(d[0], d[1]))
        if dist > 1e-9:
            acc = max(self.param("MPC_ACC_HOR"), 0.1)
            v = min(self._v_xy + acc * dt, v_xy, math.sqrt(2.0 * acc * dist))
            s = v * dt
            if s >= dist or dist < 1e-3:  # reaches it within this step
                s, v = dist, 0.0
            self._v_xy = v
            self.pos[0] += d[0] / dist * s
            self.pos[1] += d[1] / dist * s
        else:
            self._v_xy = 0.0
        dz = float(d[2])
        self.pos[2] += min(dz, v_up * dt) if dz > 0 else max(dz, -v_dn * dt)
        self.pos[2] = max(self.pos[2], 0.0)
        if self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND and self.pos[2] > 0.0:
            self.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
        rest = np.asarray(target, float) - self.pos
        return float(np.linalg.norm(rest)) < 1e-3

    def _descend_to_ground(self, dt) -> bool:
        if self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND:
            return True
        self.landed_state = mavlink.MAV_LANDED_STATE_LANDING
        self.pos[2] = max(0.0, self.pos[2] - self.param("MPC_LAND_SPEED") * dt)
        if self.pos[2] <= 0.0:
            self._touchdown()
            return True
        return False

    def _touchdown(self) -> None:
        self.pos[2] = 0.0
        self.landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND
        delay = self.param("COM_DISARM_LAND")
        if delay > 0:
            self._disarm_at = self.clock.time + delay

    def _step_land(self, dt) -> None:
        self._descend_to_ground(dt)

    def _step_rtl(self, dt) -> None:
        if self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND:
            return
        if self._rtl_phase == "climb":
            far = float(np.hypot(*(self.pos[:2] - self.home[:2]))) > 5.0
            alt = self.home[2] + self.param("RTL_RETURN_ALT")
            if not far or self.pos[2] >= alt:
                self._rtl_phase = "return"
            elif self._move([self.pos[0], self.pos[1], alt], dt):
                self._rtl_phase = "return"
        elif self._rtl_phase == "return":
            if self._move([self.home[0], self.home[1], self.pos[2]], dt):
                self._rtl_phase = "land"
        else:
            self._descend_to_ground(dt)

    # mission execution
    def _item_target(self, it: Item) -> np.ndarray:
        e, n, u = self.pos
        if it.x != 0 or it.y != 0:
            e, n, _ = self.geo.to_enu(it.x * 1e-7, it.y * 1e-7, self.geo.h0)
        if _finite(it.z):
            if it.frame in _GLOBAL_FRAMES_AMSL:
                u = float(it.z) - self.geo.h0
            elif it.frame in _GLOBAL_FRAMES_REL:
                u = self.home[2] + float(it.z)
        return np.array([e, n, max(u, 0.0)])

    def _mission_reached(self, seq: int) -> None:
        self._queue(self._mav.mission_item_reached_encode(seq))
        self.mission_current = seq + 1
        self._mission_target = None
        self._mission_hold_until = None
        items = self.missions[0]
        if self.mission_current >= len(items):
            self.mission_state = mavlink.MISSION_STATE_COMPLETE
            self._hold = self.pos.copy()
        self._queue(self._mission_current_msg())

    def _step_mission(self, dt, now) -> None:
        items = self.missions[0]
        on_ground = self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE or self.mission_current >= len(items):
            if not on_ground:
                self._move(self._hold, dt)
            return
        it = items[self.mission_current]
        if on_ground and not self._mission_takeoff and it.command != mavlink.MAV_CMD_NAV_TAKEOFF:
            if self._mission_landing:
                return  # landed by a NAV_LAND item; waits for disarm
            self._mission_takeoff = True  # PX4 climbs to MIS_TAKEOFF_ALT first
        if self._mission_takeoff:
            self.landed_state = mavlink.MAV_LANDED_STATE_TAKEOFF
            alt = self.home[2] + self.param("MIS_TAKEOFF_ALT")
            if self._move([self.pos[0], self.pos[1], max(alt, self.pos[2])], dt, v_up=self.param("MPC_TKO_SPEED")):
                self._mission_takeoff = False
                self.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
            return
        self._disarm_at = None
        cmd = it.command
        if cmd in _NAV_POSITION_CMDS:
            if self._mission_target is None or self._mission_target_seq != it.seq:
                self._mission_target = self._item_target(it)
                self._mission_target_seq = it.seq
                self._mission_hold_until = None
            tgt = self._mission_target
            if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
                tgt = np.array([self.pos[0], self.pos[1], tgt[2]])
                if on_ground or self.landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF:
                    self.landed_state = mavlink.MAV_LANDED_STATE_TAKEOFF
                if self._move(tgt, dt, v_up=self.param("MPC_TKO_SPEED")):
                    self.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
                    self._mission_reached(it.seq)
                return
            if cmd == mavlink.MAV_CMD_NAV_LAND:
                if not self._mission_landing:
                    if self._move([tgt[0], tgt[1], self.pos[2]], dt):
                        self._mission_landing = True
                    return
                if self._descend_to_ground(dt):
                    self._mission_landing = False
                    self._mission_reached(it.seq)
                return
            if self._move(tgt, dt):
                if cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
                    return
                hold = it.param1 if cmd in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME) else 0.0
                if _finite(hold) and hold > 0:
                    if self._mission_hold_until is None:
                        self._mission_hold_until = now + hold
                    if now < self._mission_hold_until:
                        return
                self._mission_reached(it.seq)
            return
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._mission_reached(it.seq)
            self._enter_mode(MODE_RTL)
            return
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            self._change_speed(it.param2)
        # any other (DO_/condition) item: done at once
        self._mission_reached(it.seq)

    def _change_speed(self, speed) -> None:
        if not _finite(speed):
            return
        if speed == -2:
            self._speed_override = None
        elif speed > 0:
            self._speed_override = float(speed)

    # ------------------------------------------------------------------ state changes (lock held)
    def _enter_mode(self, mode: tuple[int, int]) -> None:
        old = self.mode
        self.mode = mode
        if mode in (MODE_LOITER, MODE_POSCTL):
            if old != mode:
                self._hold = self.pos.copy()
        elif mode == MODE_RTL:
            self._rtl_phase = "climb"
        elif mode == MODE_MISSION:
            if self.missions[0] and self.mission_state != mavlink.MISSION_STATE_COMPLETE:
                self.mission_state = mavlink.MISSION_STATE_ACTIVE
            self._mission_target = None
        if old == MODE_MISSION and mode != MODE_MISSION and self.mission_state == mavlink.MISSION_STATE_ACTIVE:
            self.mission_state = mavlink.MISSION_STATE_PAUSED
        if old == MODE_TAKEOFF and mode != MODE_TAKEOFF:
            self._takeoff_alt = None
            if self.landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF:
                self.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
        if old == MODE_MISSION and mode != MODE_MISSION:
            self._mission_takeoff = False
            self._mission_landing = False
            if self.landed_state in (mavlink.MAV_LANDED_STATE_TAKEOFF, mavlink.MAV_LANDED_STATE_LANDING):
                self.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR

    def _do_arm(self) -> None:
        self.armed = True
        self._disarm_at = None

    def _do_disarm(self) -> None:
        self.armed = False
        self._disarm_at = None
        self._mission_takeoff = False
        self._mission_landing = False
        if self.mode in (MODE_LAND, MODE_RTL, MODE_TAKEOFF):
            self.mode = MODE_LOITER  # after an auto-disarm PX4 users see Hold
        self._hold = self.pos.copy()

    def _tick(self, now: float) -> None:
        self._upload_timeouts(now)

    def _urgent_streams(self, now: float) -> None:
        # state changes go out at once (a 1 Hz heartbeat would miss short modes at high speed-up)
        hb_key = (self.mode, self.armed)
        if hb_key != self._last_hb_key:
            self._last_hb_key = hb_key
            self._streams[mavlink.MAVLINK_MSG_ID_HEARTBEAT][1] = now
        if self.landed_state != self._last_landed:
            self._last_landed = self.landed_state
            self._streams[mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE][1] = now

    def _make_builders(self) -> dict[int, Callable]:
        return {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat_msg,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status_msg,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda: self._mav.extended_sys_state_encode(
                mavlink.MAV_VTOL_STATE_UNDEFINED, self.landed_state
            ),
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_msg,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lambda: self._mav.local_position_ned_encode(
                self._time_boot_ms(), *self._ned(self.pos), *self._ned(self.vel)
            ),
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self._attitude_msg,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_q_msg,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_msg,
            mavlink.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud_msg,
            mavlink.MAVLINK_MSG_ID_ALTITUDE: self._altitude_msg,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_msg,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._home_msg,
            mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current_msg,
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: lambda: self._mav.system_time_encode(
                int(time.time() * 1e6), self._time_boot_ms()
            ),
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version_msg,
            mavlink.MAVLINK_MSG_ID_RESCUE_UAV_STATE: self._uav_state_msg,
            mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: lambda: self._mav.gps_global_origin_encode(
                int(self.geo.lat0 * 1e7), int(self.geo.lon0 * 1e7), int(self.geo.h0 * 1000), int(time.time() * 1e6)
            ),
        }

    @staticmethod
    def _ned(v) -> tuple[float, float, float]:
        return float(v[1]), float(v[0]), float(-v[2])

    def _heartbeat_msg(self):
        main, sub = self.mode
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if main == PX4_MAIN_AUTO:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        else:
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return self._mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, px4_custom_mode(main, sub), status
        )

    def _voltage(self) -> float:
        return float(self._params.get("BAT1_N_CELLS", 4)) * (3.5 + 0.7 * self.battery)

    def _current_a(self) -> float:
        if not self.armed:
            return 0.3
        return 15.0 if self.in_air else 1.0

    def _sys_status_msg(self):
        return self._mav.sys_status_encode(
            _SENSORS, _SENSORS, _SENSORS, 200,
            int(self._voltage() * 1000), int(self._current_a() * 100), int(round(self.battery * 100)),
            0, 0, 0, 0, 0, 0,
        )

    def _global_position_msg(self):
        lat, lon, h = self.geodetic()
        vn, ve, vd = self._ned(self.vel)
        hdg = int(round(math.degrees(self.yaw) * 100)) % 36000
        return self._mav.global_position_int_encode(
            self._time_boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(h * 1000)),
            int(round((self.pos[2] - self.home[2]) * 1000)),
            int(round(vn * 100)), int(round(ve * 100)), int(round(vd * 100)), hdg,
        )

    def _tilt(self) -> tuple[float, float]:
        sp = float(np.hypot(self.vel[0], self.vel[1]))
        pitch = -min(0.35, 0.35 * sp / max(self.param("MPC_XY_VEL_MAX"), 0.1))
        return 0.0, pitch

    def _attitude_msg(self):
        roll, pitch = self._tilt()
        return self._mav.attitude_encode(self._time_boot_ms(), roll, pitch, _wrap(self.yaw), 0.0, 0.0, 0.0)

    def _attitude_q_msg(self):
        roll, pitch = self._tilt()
        q = _euler_to_quat(roll, pitch, self.yaw)
        return self._mav.attitude_quaternion_encode(self._time_boot_ms(), *q, 0.0, 0.0, 0.0)

    def _gps_raw_msg(self):
        lat, lon, h = self.geodetic()
        sp = float(np.hypot(self.vel[0], self.vel[1]))
        cog = int(round(math.degrees(math.atan2(self.vel[0], self.vel[1])) * 100)) % 36000 if sp > 0.3 else 65535
        return self._mav.gps_raw_int_encode(
            int(self.clock.time * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(h * 1000)), 70, 90, int(round(sp * 100)), cog, 16,
        )

    def _vfr_hud_msg(self):
        sp = float(np.hypot(self.vel[0], self.vel[1]))
        hdg = int(round(math.degrees(self.yaw))) % 360
        thr = 0 if not self.armed else (50 if self.in_air else 5)
        return self._mav.vfr_hud_encode(sp, sp, hdg, thr, float(self.pos[2] + self.geo.h0), float(self.vel[2]))

    def _altitude_msg(self):
        amsl = float(self.pos[2] + self.geo.h0)
        rel = float(self.pos[2] - self.home[2])
        return self._mav.altitude_encode(int(self.clock.time * 1e6), amsl, amsl, float(self.pos[2]), rel, rel, rel)

    def _battery_msg(self):
        volts = [65535] * 10
        volts[0] = int(self._voltage() * 1000)
        cap = self._params.get("BAT1_CAPACITY", 5000.0)
        return self._mav.battery_status_encode(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, volts,
            int(self._current_a() * 100), int((1.0 - self.battery) * cap), self._energy_consumed_hj(),
            int(round(self.battery * 100)),
        )

    def _energy_consumed_hj(self) -> int:
        """BATTERY_STATUS.energy_consumed (hJ): the mission energy of SPEC §6, −1 without a mission world."""
        if self.mission_world is None:
            return -1
        return int(round(self.mission_world.energy_used_wh(self.sysid - 1) * 36.0))

    def _uav_state_msg(self):
        return self.mission_world.uav_state_msg(self) if self.mission_world is not None else None

    def _h_rescue_offload_command(self, msg, addr) -> None:
        if self.mission_world is None:
            self._send(self._mav.rescue_offload_result_encode(
                msg.task_id, msg.slot, mavlink.RESCUE_RESULT_REJECTED, mavlink.RESCUE_TARGET_LOCAL, -1, 0,
                msg.local_share, *([0.0] * 9)), addr)
            return
        self.mission_world.offload(self, msg, addr)

    def _home_msg(self):
        lat, lon, h = self.geo.to_geodetic(*self.home)
        n, e, d = self._ned(self.home)
        return self._mav.home_position_encode(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(h * 1000)), n, e, d,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.clock.time * 1e6),
        )

    def _mission_current_msg(self):
        n = len(self.missions[0])
        state = self.mission_state if n else mavlink.MISSION_STATE_NO_MISSION
        seq = min(self.mission_current, n) if n else 0
        in_mission = 1 if self.mode == MODE_MISSION else 2
        return self._mav.mission_current_encode(seq, n if n else 0, state, in_mission)

    def _autopilot_version_msg(self):
        return self._mav.autopilot_version_encode(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 1, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011,
            0x52455343_00000000 + self.sysid,
        )

    # ------------------------------------------------------------------ input dispatch
    def _h_timesync(self, msg, addr) -> None:
        if msg.tc1 == 0:
            self._send(self._mav.timesync_encode(time.monotonic_ns(), msg.ts1), addr)

    def _h_set_mode(self, msg, addr) -> None:
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return
        mode = _normalise_mode(*px4_decode_custom_mode(msg.custom_mode))
        with self._lock:
            if self._mode_change_result(mode) == mavlink.MAV_RESULT_ACCEPTED:
                self._enter_mode(mode)

    # commands ------------------------------------------------------------
    def _h_command_long(self, msg, addr) -> None:
        self._command(msg, addr, msg.command,
                      (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7),
                      mavlink.MAV_FRAME_GLOBAL)

    def _h_command_int(self, msg, addr) -> None:
        if msg.command in _POSITION_COMMANDS:
            p5 = msg.x * 1e-7 if msg.x != 0 else float("nan")
            p6 = msg.y * 1e-7 if msg.y != 0 else float("nan")
        else:
            p5, p6 = float(msg.x), float(msg.y)
        self._command(msg, addr, msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, p5, p6, msg.z), msg.frame)

    def _command(self, msg, addr, command, p, frame) -> None:
        self.commands_received += 1
        after: list = []
        try:
            with self._lock:
                result = self._run_command(command, p, frame, after)
        except Exception:
            log.exception("uav%d: command %d failed", self.sysid, command)
            result = mavlink.MAV_RESULT_FAILED
            after = []
        ack = self._mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._send(ack, addr)
        self.acks_sent += 1
        for m, to_sender in after:
            self._send(m, addr if to_sender else None)

    def _run_command(self, cmd, p, frame, after) -> int:
        A = mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - FORCE_MAGIC) < 0.5
            if p[0] >= 0.5:
                if self.armed:
                    return A
                if not force and (self.in_air or self.battery < 0.05):
                    return mavlink.MAV_RESULT_DENIED
                self._do_arm()
                return A
            if not self.armed:
                return A
            if self.in_air and not force:
                return mavlink.MAV_RESULT_DENIED
            self._do_disarm()
            return A
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not self.armed:
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            if _finite(p[6]):
                alt = (p[6] - self.geo.h0) if frame in _GLOBAL_FRAMES_AMSL else p[6]
                self._takeoff_alt = max(0.5, float(alt) - self.home[2])
            else:
                self._takeoff_alt = None
            self._enter_mode(MODE_TAKEOFF)
            return A
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            self._enter_mode(MODE_LAND)
            return A
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._enter_mode(MODE_RTL)
            return A
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return mavlink.MAV_RESULT_DENIED
            mode = _normalise_mode(int(p[1]), int(p[2]))
            res = self._mode_change_result(mode)
            if res == A:
                self._enter_mode(mode)
            return res
        if cmd == mavlink.MAV_CMD_DO_REPOSITION:
            if not self.in_air:
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            tgt = self.pos.copy()
            if _finite(p[4]) and _finite(p[5]):
                tgt[0], tgt[1], _ = self.geo.to_enu(p[4], p[5], self.geo.h0)
            if _finite(p[6]):
                tgt[2] = (p[6] - self.geo.h0) if frame in _GLOBAL_FRAMES_AMSL else self.home[2] + p[6]
            tgt[2] = max(tgt[2], 0.5)
            if _finite(p[0]) and p[0] > 0:
                self._speed_override = float(p[0])
            self._enter_mode(MODE_LOITER)
            self._hold = tgt
            return A
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            self._change_speed(p[1])
            return A
        if cmd == mavlink.MAV_CMD_MISSION_START:
            items = self.missions[0]
            if not items:
                return mavlink.MAV_RESULT_DENIED
            first = int(p[0]) if _finite(p[0]) else 0
            if 0 < first < len(items) or (first == 0 and self.mission_state == mavlink.MISSION_STATE_COMPLETE):
                self._set_current(first)
            self._enter_mode(MODE_MISSION)
            return A
        if cmd == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = int(p[0]) if _finite(p[0]) else -1
            if seq != -1 and not 0 <= seq < len(self.missions[0]):
                return mavlink.MAV_RESULT_DENIED
            if seq != -1:
                self._set_current(seq)
            after.append((self._mission_current_msg(), False))
            return A
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(p[0]) if _finite(p[0]) else -1
            if mid not in self._builders():
                return mavlink.MAV_RESULT_DENIED
            us = p[1]
            if us == -1:
                self._set_stream(mid, 0.0)
            elif us == 0:
                hz = DEFAULT_STREAMS.get(mid)
                self._set_stream(mid, 1.0 / hz if hz else 0.0)
            elif us > 0:
                self._set_stream(mid, max(float(us) * 1e-6, 0.001))
            else:
                return mavlink.MAV_RESULT_DENIED
            return A
        if cmd in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                   mavlink.MAV_CMD_GET_HOME_POSITION):
            if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
                mid = int(p[0]) if _finite(p[0]) else -1
            elif cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
                mid = mavlink.MAVLINK_MSG_ID_HOME_POSITION
            else:
                mid = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            b = self._builders().get(mid)
            if b is None:
                return mavlink.MAV_RESULT_DENIED
            after.append((b(), True))
            return A
        if cmd == mavlink.MAV_CMD_DO_SET_HOME:
            if self.in_air:
                return mavlink.MAV_RESULT_DENIED
            if p[0] >= 0.5:
                self.home = self.pos.copy()
            elif _finite(p[4]) and _finite(p[5]):
                e, n, _ = self.geo.to_enu(p[4], p[5], self.geo.h0)
                self.home = np.array([e, n, 0.0])
            else:
                return mavlink.MAV_RESULT_DENIED
            after.append((self._home_msg(), False))
            return A
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _mode_change_result(self, mode) -> int:
        if mode not in SUPPORTED_MODES:
            return mavlink.MAV_RESULT_DENIED
        if mode == MODE_MISSION and not self.missions[0]:
            return mavlink.MAV_RESULT_DENIED
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_current(self, seq: int) -> None:
        self.mission_current = seq
        self._mission_target = None
        self._mission_hold_until = None
        if self.missions[0]:
            self.mission_state = (mavlink.MISSION_STATE_ACTIVE if self.mode == MODE_MISSION
                                  else mavlink.MISSION_STATE_NOT_STARTED)

    # parameters -------------------------------------------------------------
    def _param_value_msg(self, name: str):
        t = self._param_types[name]
        v = self._params[name]
        wire = _int_to_float_bits(int(v)) if t in _INT_TYPES else float(v)
        return self._mav.param_value_encode(
            name.encode(), wire, t, len(self._param_names), self._param_names.index(name)
        )

    def _h_param_request_list(self, msg, addr) -> None:
        with self._lock:
            msgs = [self._param_value_msg(n) for n in self._param_names]
        for m in msgs:
            self._send(m, addr)

    def _h_param_request_read(self, msg, addr) -> None:
        with self._lock:
            if msg.param_index >= 0:
                if msg.param_index >= len(self._param_names):
                    return
                name = self._param_names[msg.param_index]
            else:
                name = _param_name(msg.param_id)
                if name not in self._params:
                    return
            m = self._param_value_msg(name)
        self._send(m, addr)

    def _h_param_set(self, msg, addr) -> None:
        name = _param_name(msg.param_id)
        with self._lock:
            if name not in self._params:
                return
            stored = self._param_types[name]
            v = float(msg.param_value)
            if stored in _INT_TYPES:
                v = _float_bits_to_int(v) if msg.param_type in _INT_TYPES else int(round(v)) if _finite(v) else None
                if v is None:
                    return
            elif not _finite(v):
                return
            self._params[name] = v
            m = self._param_value_msg(name)
        self._send(m, addr)
        for a in self._destinations():
            if a != addr:
                self._send(m, a)

    # mission protocol -----------------------------------------------------
    def _mission_ack(self, addr, sysid, compid, result, mission_type) -> None:
        self._send(self._mav.mission_ack_encode(sysid, compid, result, mission_type), addr)

    def _h_mission_count(self, msg, addr) -> None:
        mt = msg.mission_type
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mt not in self.missions:
            self._mission_ack(addr, *src, mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        up = self._upload
        if up is not None and (up.addr, up.sysid, up.compid) != (addr, *src):
            if time.monotonic() - up.last_wall < 2.0:
                self._mission_ack(addr, *src, mavlink.MAV_MISSION_DENIED, mt)  # busy with another partner
                return
        if msg.count > MAX_MISSION_ITEMS:
            self._upload = None
            self._mission_ack(addr, *src, mavlink.MAV_MISSION_NO_SPACE, mt)
            return
        if msg.count == 0:
            self._upload = None
            with self._lock:
                self._commit_mission(mt, [])
            self._mission_ack(addr, *src, mavlink.MAV_MISSION_ACCEPTED, mt)
            return
        self._upload = _Upload(addr, src[0], src[1], mt, msg.count, last_wall=time.monotonic())
        self._last_upload = None
        self._request_item(self._upload)

    def _request_item(self, up: _Upload) -> None:
        self._send(self._mav.mission_request_int_encode(up.sysid, up.compid, len(up.items), up.mission_type), up.addr)

    def _h_mission_item_int(self, msg, addr) -> None:
        self._mission_item(msg, addr, msg.x, msg.y)

    def _h_mission_item(self, msg, addr) -> None:  # legacy float item
        if msg.frame in _GLOBAL_FRAMES_AMSL | _GLOBAL_FRAMES_REL:
            x, y = int(round(msg.x * 1e7)), int(round(msg.y * 1e7))
        else:
            x, y = int(round(msg.x * 1e4)), int(round(msg.y * 1e4))
        self._mission_item(msg, addr, x, y)

    def _mission_item(self, msg, addr, x, y) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        up = self._upload
        if up is None or (up.addr, up.sysid, up.compid) != (addr, *src) or up.mission_type != msg.mission_type:
            last = self._last_upload
            if last is not None and last == (addr, msg.mission_type, msg.seq + 1):
                self._mission_ack(addr, *src, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)  # our ACK was lost
            return
        up.last_wall = time.monotonic()
        up.retries = 0
        if msg.seq != len(up.items):
            self._request_item(up)  # duplicate or out of order: ask again for the one we need
            return
        up.items.append(Item(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
                             msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z, msg.mission_type))
        if len(up.items) < up.count:
            self._request_item(up)
            return
        self._upload = None
        with self._lock:
            self._commit_mission(up.mission_type, up.items)
        self._last_upload = (addr, up.mission_type, up.count)
        self._mission_ack(addr, *src, mavlink.MAV_MISSION_ACCEPTED, up.mission_type)

    def _commit_mission(self, mission_type: int, items: list) -> None:
        self.missions[mission_type] = list(items)
        if mission_type != 0:
            return
        self.mission_current = 0
        self._mission_target = None
        self._mission_hold_until = None
        if not items:
            self.mission_state = mavlink.MISSION_STATE_NO_MISSION
            if self.mode == MODE_MISSION:
                self._enter_mode(MODE_LOITER)
        else:
            self.mission_state = (mavlink.MISSION_STATE_ACTIVE if self.mode == MODE_MISSION
                                  else mavlink.MISSION_STATE_NOT_STARTED)
        self._queue(self._mission_current_msg())

    def _upload_timeouts(self, now: float) -> None:
        up = self._upload
        if up is None or now - up.last_wall < UPLOAD_RETRY_S:
            return
        if up.retries >= UPLOAD_MAX_RETRIES:
            self._upload = None
            self._mission_ack(up.addr, up.sysid, up.compid, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            return
        up.retries += 1
        up.last_wall = now
        self._request_item(up)

    def _h_mission_request_list(self, msg, addr) -> None:
        mt = msg.mission_type
        if mt not in self.missions:
            self._mission_ack(addr, msg.get_srcSystem(), msg.get_srcComponent(), mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        n = len(self.missions[mt])
        self._send(self._mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), n, mt), addr)

    def _item_out(self, msg, addr, use_int: bool):
        mt = msg.mission_type
        items = self.missions.get(mt)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if items is None or not 0 <= msg.seq < len(items):
            self._mission_ack(addr, *src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mt)
            return None
        it = items[msg.seq]
        current = 1 if (mt == 0 and it.seq == min(self.mission_current, len(items) - 1)) else 0
        if use_int:
            return self._mav.mission_item_int_encode(
                src[0], src[1], it.seq, it.frame, it.command, current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, mt)
        scale = 1e-7 if it.frame in _GLOBAL_FRAMES_AMSL | _GLOBAL_FRAMES_REL else 1e-4
        return self._mav.mission_item_encode(
            src[0], src[1], it.seq, it.frame, it.command, current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x * scale, it.y * scale, it.z, mt)

    def _h_mission_request_int(self, msg, addr) -> None:
        m = self._item_out(msg, addr, True)
        if m is not None:
            self._send(m, addr)

    def _h_mission_request(self, msg, addr) -> None:
        m = self._item_out(msg, addr, False)
        if m is not None:
            self._send(m, addr)

    def _h_mission_ack(self, msg, addr) -> None:
        up = self._upload
        if up is not None and up.addr == addr and msg.type != mavlink.MAV_MISSION_ACCEPTED:
            self._upload = None  # partner cancelled its upload

    def _h_mission_clear_all(self, msg, addr) -> None:
        mt = msg.mission_type
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mt == mavlink.MAV_MISSION_TYPE_ALL:
            with self._lock:
                for k in self.missions:
                    self._commit_mission(k, [])
        elif mt in self.missions:
            with self._lock:
                self._commit_mission(mt, [])
        else:
            self._mission_ack(addr, *src, mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        self._mission_ack(addr, *src, mavlink.MAV_MISSION_ACCEPTED, mt)

    def _h_mission_set_current(self, msg, addr) -> None:
        with self._lock:
            if 0 <= msg.seq < len(self.missions[0]):
                self._set_current(msg.seq)
            m = self._mission_current_msg()
        self._send(m)


def _normalise_mode(main: int, sub: int) -> tuple[int, int]:
    if main == PX4_MAIN_POSCTL:
        return MODE_POSCTL  # sub-modes of POSCTL (orbit, slow) collapse to POSCTL
    return (main, sub)


def _param_name(pid) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return str(pid).split("\x00", 1)[0]


def _int_to_float_bits(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def _float_bits_to_int(v: float) -> int:
    return struct.unpack("<i", struct.pack("<f", v))[0]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


_HANDLERS: dict[str, Callable] = {
    "TIMESYNC": Vehicle._h_timesync,
    "SET_MODE": Vehicle._h_set_mode,
    "COMMAND_LONG": Vehicle._h_command_long,
    "COMMAND_INT": Vehicle._h_command_int,
    "PARAM_REQUEST_LIST": Vehicle._h_param_request_list,
    "PARAM_REQUEST_READ": Vehicle._h_param_request_read,
    "PARAM_SET": Vehicle._h_param_set,
    "MISSION_COUNT": Vehicle._h_mission_count,
    "MISSION_ITEM_INT": Vehicle._h_mission_item_int,
    "MISSION_ITEM": Vehicle._h_mission_item,
    "MISSION_REQUEST_LIST": Vehicle._h_mission_request_list,
    "MISSION_REQUEST_INT": Vehicle._h_mission_request_int,
    "MISSION_REQUEST": Vehicle._h_mission_request,
    "MISSION_ACK": Vehicle._h_mission_ack,
    "MISSION_CLEAR_ALL": Vehicle._h_mission_clear_all,
    "MISSION_SET_CURRENT": Vehicle._h_mission_set_current,
    "RESCUE_OFFLOAD_COMMAND": Vehicle._h_rescue_offload_command,
}
Vehicle.HANDLERS = _HANDLERS


# --------------------------------------------------------------------------- fleet
class Fleet:
    """U vehicles (sysids 1..U) on one sim clock, physics in one thread.

    UAV i sends to 127.0.0.1:(base_port + i) and, if `gcs` is given, to that
    address too; its own socket is bound to (local_base_port + i), or to an
    ephemeral port when local_base_port is None (PX4 SITL uses 18570 + i). Homes
    are `homes` (ENU metres from the origin) or spaced `spacing` metres apart
    along east. Use as a context manager or
    call `start()` / `stop()`.
    """

    def __init__(
        self,
        count: int,
        *,
        speedup: float = 1.0,
        base_port: int = DEFAULT_BASE_PORT,
        api_host: str = "127.0.0.1",
        gcs: Optional[tuple[str, int]] = DEFAULT_GCS,
        origin: tuple[float, float, float] = DEFAULT_ORIGIN,
        spacing: float = 5.0,
        homes: Optional[list[tuple[float, float]]] = None,
        bind_host: str = "0.0.0.0",
        local_base_port: Optional[int] = None,
        physics_dt: float = 0.05,
        params: Optional[dict[str, float]] = None,
        scenario=None,
        seed: int = 0,
        failures: Optional[dict[int, int]] = None,
        signing_key: Optional[bytes] = None,
        lockstep: bool = False,
    ):
        if not 1 <= count <= 254:
            raise ValueError(f"count must be in 1..254, got {count}")
        self.clock = SimClock(speedup)
        self.geodesy = Geodesy(*origin)
        self.physics_dt = float(physics_dt)
        self.lockstep = lockstep
        self.mission = None
        if scenario is not None:  # the rescue world: GER gateway, airship, offload execution
            from .mission import MissionWorld

            uav = scenario.uav
            params = {"MPC_XY_VEL_MAX": max(uav.v_max, 12.0), "MPC_XY_CRUISE": uav.v_max,
                      "MIS_TAKEOFF_ALT": uav.altitude_m, "MPC_Z_VEL_MAX_UP": 5.0,
                      "MPC_TKO_SPEED": 5.0, "MPC_LAND_SPEED": 3.0, **(params or {})}
            self.mission = MissionWorld(scenario, seed, self.geodesy, self.clock, base_port=base_port,
                                        api_host=api_host, gcs=gcs, bind_host=bind_host, failures=failures,
                                        signing_key=signing_key)
        self.vehicles = [
            Vehicle(
                i + 1,
                clock=self.clock,
                geodesy=self.geodesy,
                home_enu=tuple(homes[i]) if homes is not None else (i * spacing, 0.0),
                api_addr=(api_host, base_port + i),
                gcs_addr=gcs,
                bind_host=bind_host,
                local_port=0 if local_base_port is None else local_base_port + i,
                params=params,
                signing_key=signing_key,
            )
            for i in range(count)
        ]
        self.nodes = list(self.vehicles)
        if self.mission is not None:
            self.mission.attach(self.vehicles)
            self.nodes += self.mission.nodes
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None

    def __enter__(self) -> "Fleet":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        if self._thread is not None:
            return
        started = []
        try:
            for v in self.nodes:
                v.start()
                started.append(v)
        except Exception:
            for v in started:
                v.stop()
            raise
        self._stop.clear()
        self._thread = threading.Thread(target=self._physics_loop, name="sitl-physics", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        for v in self.nodes:
            v.stop()
        if self.mission is not None:
            self.mission.scene.close()

    def serve_forever(self) -> None:
        try:
            while not self._stop.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass

    def _physics_loop(self) -> None:
        last = time.monotonic()
        debt = 0.0  # lockstep: sim time owed, paid in whole physics_dt steps
        while not self._stop.wait(0.005):
            now = time.monotonic()
            sim_dt = min(now - last, 0.25) * self.clock.speedup  # a stalled thread does not jump far
            last = now
            if self.lockstep:  # every step exactly physics_dt: results depend on the step count only
                debt += sim_dt
                steps = int(debt / self.physics_dt + 1e-9)
                debt -= steps * self.physics_dt
                h = self.physics_dt
            else:
                steps = max(1, math.ceil(sim_dt / self.physics_dt - 1e-9))
                h = sim_dt / steps
            for _ in range(steps):
                self.clock.advance(h)
                for v in self.vehicles:
                    try:
                        v.step(h)
                    except Exception:
                        log.exception("uav%d: physics step failed", v.sysid)
                if self.mission is not None:
                    try:
                        self.mission.step(h)
                    except Exception:
                        log.exception("mission world: step failed")
