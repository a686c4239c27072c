"""The UAV's flight model: PX4 modes, kinematic motion, take-off, landing, RTL, mission stepping.

Kinematic position tracking, no sockets. Horizontal moves toward the target
ramp up at MPC_ACC_HOR (3 m/s²) to the cruise speed (MPC_XY_CRUISE, or a
DO_CHANGE_SPEED / DO_REPOSITION speed, capped at MPC_XY_VEL_MAX) and brake at
the same rate to stop on the target; vertical moves at the climb/descent
limits; take-off and landing are vertical moves; flat ground at the origin
altitude. The physics step is the control step too. Not modelled: pre-flight
auto-disarm (COM_DISARM_PRFLT, it would race wall-clock clients at high
speed-up), failsafes, wind, RC, offboard.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np

from mavlink_bridge.contract import (
    MODE_LAND,
    MODE_LOITER,
    MODE_MISSION,
    MODE_POSCTL,
    MODE_RTL,
    MODE_TAKEOFF,
    PX4_MAIN_POSCTL,
)
from mavlink_bridge.dialect import rescue as mavlink
from sitl.model.geodesy import Geodesy

from .services.frames import GLOBAL_FRAMES_AMSL, GLOBAL_FRAMES_REL, finite
from .services.mission import Item

SUPPORTED_MODES = {MODE_POSCTL, MODE_TAKEOFF, MODE_LOITER, MODE_MISSION, MODE_RTL, MODE_LAND}
_NAV_POSITION_CMDS = {
    mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_NAV_LOITER_TURNS,
    mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND,
}


def normalise_mode(main: int, sub: int) -> tuple[int, int]:
    if main == PX4_MAIN_POSCTL:
        return MODE_POSCTL  # sub-modes of POSCTL (orbit, slow) collapse to POSCTL
    return (main, sub)


class FlightModel:
    """One multicopter's state (ENU metres about the origin; ground is u = 0) and its kinematics.

    `param(name)` reads the vehicle's parameters; `on_item_reached(seq)` is told when a
    mission item is reached (after the mission state moved on). The caller holds the
    vehicle's lock around every call.
    """

    def __init__(
        self,
        *,
        clock,
        geodesy: Geodesy,
        param: Callable[[str], float],
        home_enu: tuple[float, float] = (0.0, 0.0),
        on_item_reached: Callable[[int], None] = lambda seq: None,
    ):
        self.clock = clock
        self.geo = geodesy
        self.param = param
        self.on_item_reached = on_item_reached
        self.home = np.array([home_enu[0], home_enu[1], 0.0])
        self.pos = self.home.copy()
        self.vel = np.zeros(3)
        self._v_xy = 0.0  # horizontal speed along the track (acceleration-limited)
        self.yaw = 0.0  # rad, from north, clockwise (NED yaw)
        self.armed = False
        self.mode = MODE_LOITER
        self.landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND
        self.battery = 1.0  # remaining fraction
        self.hold = self.pos.copy()
        self.takeoff_alt: Optional[float] = None  # m above home for the current take-off
        self._disarm_at: Optional[float] = None
        self.speed_override: Optional[float] = None
        self._rtl_phase = "climb"
        self._mission_takeoff = False
        self._mission_target: Optional[np.ndarray] = None
        self._mission_target_seq = -1
        self._mission_hold_until: Optional[float] = None
        self._mission_landing = False
        # the stored lists per MAV_MISSION_TYPE (mission, fence, rally); mission 0 is flown
        self.missions: dict[int, list[Item]] = {0: [], 1: [], 2: []}
        self.mission_current = 0
        self.mission_state = mavlink.MISSION_STATE_NO_MISSION

    # ------------------------------------------------------------------ derived state
    @property
    def in_air(self) -> bool:
        return self.landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND

    def geodetic(self) -> tuple[float, float, float]:
        """(lat, lon, alt AMSL) of the vehicle."""
        return self.geo.to_geodetic(*self.pos)

    def _cruise(self) -> float:
        v = self.speed_override if self.speed_override else self.param("MPC_XY_CRUISE")
        return max(0.1, min(v, self.param("MPC_XY_VEL_MAX")))

    # ------------------------------------------------------------------ physics
    def step(self, dt: float) -> None:
        """Advance the kinematics by dt > 0 sim seconds."""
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
                self.disarm()
            else:
                self._step_mode(dt, now)
        self.vel = (self.pos - prev) / dt
        sp = float(np.hypot(self.vel[0], self.vel[1]))
        if sp > 0.3:
            self.yaw = math.atan2(self.vel[0], self.vel[1])

    def drain_battery(self, dt: float) -> None:
        """A nominal drain, for a vehicle whose energy no rescue world accounts (SPEC §6 otherwise)."""
        if self.armed:
            rate = 1.0 / 1200.0 if self.in_air else 1.0 / 6000.0
            self.battery = max(0.0, self.battery - rate * dt)

    def _step_mode(self, dt: float, now: float) -> None:
        mode = self.mode
        on_ground = self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        if mode == MODE_TAKEOFF:
            alt = self.takeoff_alt if self.takeoff_alt is not None else self.param("MIS_TAKEOFF_ALT")
            target = np.array([self.pos[0], self.pos[1], self.home[2] + alt])
            self._disarm_at = None
            self.landed_state = mavlink.MAV_LANDED_STATE_TAKEOFF
            if self._move(target, dt, v_up=self.param("MPC_TKO_SPEED")):
                self.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
                self.takeoff_alt = None
                self.enter_mode(MODE_LOITER)
        elif mode in (MODE_LOITER, MODE_POSCTL):
            if not on_ground:
                self._move(self.hold, dt)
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
        if finite(it.z):
            if it.frame in GLOBAL_FRAMES_AMSL:
                u = float(it.z) - self.geo.h0
            elif it.frame in GLOBAL_FRAMES_REL:
                u = self.home[2] + float(it.z)
        return np.array([e, n, max(u, 0.0)])

    def _mission_reached(self, seq: int) -> None:
        self.mission_current = seq + 1
        self._mission_target = None
        self._mission_hold_until = None
        items = self.missions[0]
        if self.mission_current >= len(items):
            self.mission_state = mavlink.MISSION_STATE_COMPLETE
            self.hold = self.pos.copy()
        self.on_item_reached(seq)

    def _step_mission(self, dt, now) -> None:
        items = self.missions[0]
        on_ground = self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE or self.mission_current >= len(items):
            if not on_ground:
                self._move(self.hold, dt)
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
                if finite(hold) and hold > 0:
                    if self._mission_hold_until is None:
                        self._mission_hold_until = now + hold
                    if now < self._mission_hold_until:
                        return
                self._mission_reached(it.seq)
            return
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._mission_reached(it.seq)
            self.enter_mode(MODE_RTL)
            return
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            self.change_speed(it.param2)
        # any other (DO_/condition) item: done at once
        self._mission_reached(it.seq)

    def change_speed(self, speed) -> None:
        if not finite(speed):
            return
        if speed == -2:
            self.speed_override = None
        elif speed > 0:
            self.speed_override = float(speed)

    # ------------------------------------------------------------------ state changes
    def enter_mode(self, mode: tuple[int, int]) -> None:
        old = self.mode
        self.mode = mode
        if mode in (MODE_LOITER, MODE_POSCTL):
            if old != mode:
                self.hold = self.pos.copy()
        elif mode == MODE_RTL:
            self._rtl_phase = "climb"
        elif mode == MODE_MISSION:
            if self.missions[0] and self.mission_state != mavlink.MISSION_STATE_COMPLETE:
                self.mission_state = mavlink.MISSION_STATE_ACTIVE
            self._mission_target = None
        if old == MODE_MISSION and mode != MODE_MISSION and self.mission_state == mavlink.MISSION_STATE_ACTIVE:
            self.mission_state = mavlink.MISSION_STATE_PAUSED
        if old == MODE_TAKEOFF and mode != MODE_TAKEOFF:
            self.takeoff_alt = None
            if self.landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF:
                self.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
        if old == MODE_MISSION and mode != MODE_MISSION:
            self._mission_takeoff = False
            self._mission_landing = False
            if self.landed_state in (mavlink.MAV_LANDED_STATE_TAKEOFF, mavlink.MAV_LANDED_STATE_LANDING):
                self.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR

    def arm(self) -> None:
        self.armed = True
        self._disarm_at = None

    def disarm(self) -> None:
        self.armed = False
        self._disarm_at = None
        self._mission_takeoff = False
        self._mission_landing = False
        if self.mode in (MODE_LAND, MODE_RTL, MODE_TAKEOFF):
            self.mode = MODE_LOITER  # after an auto-disarm PX4 users see Hold
        self.hold = self.pos.copy()

    def mode_change_result(self, mode) -> int:
        if mode not in SUPPORTED_MODES:
            return mavlink.MAV_RESULT_DENIED
        if mode == MODE_MISSION and not self.missions[0]:
            return mavlink.MAV_RESULT_DENIED
        return mavlink.MAV_RESULT_ACCEPTED

    def set_current(self, seq: int) -> None:
        self.mission_current = seq
        self._mission_target = None
        self._mission_hold_until = None
        if self.missions[0]:
            self.mission_state = (
                mavlink.MISSION_STATE_ACTIVE if self.mode == MODE_MISSION else mavlink.MISSION_STATE_NOT_STARTED
            )

    def commit_mission(self, mission_type: int, items: list) -> None:
        """Store an uploaded (or cleared) list; a new mission 0 starts from its first item."""
        self.missions[mission_type] = list(items)
        if mission_type != 0:
            return
        self.mission_current = 0
        self._mission_target = None
        self._mission_hold_until = None
        if not items:
            self.mission_state = mavlink.MISSION_STATE_NO_MISSION
            if self.mode == MODE_MISSION:
                self.enter_mode(MODE_LOITER)
        else:
            self.mission_state = (
                mavlink.MISSION_STATE_ACTIVE if self.mode == MODE_MISSION else mavlink.MISSION_STATE_NOT_STARTED
            )
