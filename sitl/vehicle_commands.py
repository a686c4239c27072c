"""The builtin vehicle's command handlers and its mode and arming logic, as a `Vehicle` mixin.

`VehicleCommands` registers the COMMAND_LONG / COMMAND_INT handlers a `sitl.vehicle.Vehicle`
answers (arming, takeoff, land, RTL, mode changes, reposition, speed, mission start and
current item, home) with the `sitl.services.CommandServer`, and takes SET_MODE and
MANUAL_CONTROL as PX4 does. It holds no state of its own beyond the time of the last
MANUAL_CONTROL: it works on the vehicle's flight model, lock, services and telemetry
builders. Kept apart from the vehicle's construction and telemetry so that what each
command does reads on its own; `sitl.vehicle` re-exports the constants below.
"""

from __future__ import annotations

import time

import numpy as np

from mavlink_bridge.contract import (
    MODE_LAND,
    MODE_LOITER,
    MODE_MISSION,
    MODE_POSCTL,
    MODE_RTL,
    MODE_TAKEOFF,
    px4_decode_custom_mode,
)
from mavlink_bridge.dialect import rescue as mavlink

from .flight import normalise_mode
from .services.frames import GLOBAL_FRAMES_AMSL, finite

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force
# PX4 v1.16 refuses POSCTL while armed unless manual control (RC or MANUAL_CONTROL) is present;
# the builtin counts a MANUAL_CONTROL seen within this many wall seconds as present.
MANUAL_CONTROL_TIMEOUT_S = 1.0
MAV_RESULT_CANCELLED = 6  # common.xml MAV_RESULT 6, missing from the dialect's older copy: PX4's DO_LAND_START answer


class VehicleCommands:
    """The command, SET_MODE and MANUAL_CONTROL handlers of a `sitl.vehicle.Vehicle` (a mixin)."""

    def _h_set_mode(self, msg, addr) -> None:
        """SET_MODE as PX4 takes it: the DO_SET_MODE command it stands for, answered by its COMMAND_ACK."""
        main, sub = px4_decode_custom_mode(msg.custom_mode)
        with self.lock:
            result = self._cmd_set_mode((float(msg.base_mode), float(main), float(sub)), mavlink.MAV_FRAME_GLOBAL, [])
        self.send(
            self.mav.command_ack_encode(
                mavlink.MAV_CMD_DO_SET_MODE, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
            addr,
        )

    def _h_manual_control(self, msg, addr) -> None:
        if msg.target == self.sysid:
            self._manual_control_at = time.monotonic()

    def _manual_control_present(self) -> bool:
        t = self._manual_control_at
        return t is not None and time.monotonic() - t < MANUAL_CONTROL_TIMEOUT_S

    def _serve_commands(self) -> None:
        c, t = self.commands, self.telemetry
        t.serve_commands(c)
        for cmd, handler in {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: lambda p, frame, reply: self._cmd_mode(MODE_LAND),
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p, frame, reply: self._cmd_mode(MODE_RTL),
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_DO_LAND_START: self._cmd_land_start,
            mavlink.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            mavlink.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            mavlink.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_mission_current,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda p, frame, reply: t.reply_with(
                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, reply
            ),
            mavlink.MAV_CMD_GET_HOME_POSITION: lambda p, frame, reply: t.reply_with(
                mavlink.MAVLINK_MSG_ID_HOME_POSITION, reply
            ),
            mavlink.MAV_CMD_DO_SET_HOME: self._cmd_set_home,
        }.items():
            c.register(cmd, handler, needs=_NEEDS.get(cmd, ()))

    def _cmd_arm_disarm(self, p, frame, reply) -> int:
        f = self.flight
        force = abs(p[1] - FORCE_MAGIC) < 0.5
        if p[0] >= 0.5:
            if f.armed:
                return mavlink.MAV_RESULT_ACCEPTED
            if not force and (f.in_air or f.battery < 0.05):
                return mavlink.MAV_RESULT_DENIED
            f.arm()
            return mavlink.MAV_RESULT_ACCEPTED
        if not f.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if f.in_air and not force:
            return mavlink.MAV_RESULT_DENIED
        f.disarm()
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_takeoff(self, p, frame, reply) -> int:
        f = self.flight
        if not f.armed:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if finite(p[6]):
            alt = (p[6] - self.geo.h0) if frame in GLOBAL_FRAMES_AMSL else p[6]
            f.takeoff_alt = max(0.5, float(alt) - f.home[2])
        else:
            f.takeoff_alt = None
        f.enter_mode(MODE_TAKEOFF)
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_mode(self, mode) -> int:
        self.flight.enter_mode(mode)
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, p, frame, reply) -> int:
        if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED
        mode = normalise_mode(int(p[1]), int(p[2]) if finite(p[2]) else 0)
        if mode == MODE_POSCTL and self.flight.armed and not self._manual_control_present():
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # PX4: position mode needs manual control when armed
        res = self.flight.mode_change_result(mode)
        if res == mavlink.MAV_RESULT_ACCEPTED:
            self.flight.enter_mode(mode)
        return res

    def _cmd_reposition(self, p, frame, reply) -> int:
        f = self.flight
        if not f.in_air:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        tgt = f.pos.copy()
        if finite(p[4]) and finite(p[5]):
            tgt[0], tgt[1], _ = self.geo.to_enu(p[4], p[5], self.geo.h0)
        if finite(p[6]):
            tgt[2] = (p[6] - self.geo.h0) if frame in GLOBAL_FRAMES_AMSL else f.home[2] + p[6]
        tgt[2] = max(tgt[2], 0.5)
        if finite(p[0]) and p[0] > 0:
            f.speed_override = float(p[0])
        f.enter_mode(MODE_LOITER)
        f.hold = tgt
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_change_speed(self, p, frame, reply) -> int:
        self.flight.change_speed(p[1])
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_mission_start(self, p, frame, reply) -> int:
        f = self.flight
        items = f.missions[0]
        if not items:
            return mavlink.MAV_RESULT_DENIED
        first = int(p[0]) if finite(p[0]) else 0
        if 0 < first < len(items) or (first == 0 and f.mission_state == mavlink.MISSION_STATE_COMPLETE):
            f.set_current(first)
        f.enter_mode(MODE_MISSION)
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_land_start(self, p, frame, reply) -> int:
        """PX4's navigator: fly the mission on from the first item with a position after its (first)
        DO_LAND_START marker; CANCELLED when the mission has no such landing sequence."""
        f = self.flight
        items = f.missions[0]
        marks = [i for i, it in enumerate(items) if it.command == mavlink.MAV_CMD_DO_LAND_START]
        nav = (
            [i for i in range(marks[0] + 1, len(items)) if items[i].command <= mavlink.MAV_CMD_NAV_LAST]
            if marks
            else []
        )
        if not nav:
            return MAV_RESULT_CANCELLED
        f.set_current(nav[0])
        f.enter_mode(MODE_MISSION)
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_set_mission_current(self, p, frame, reply) -> int:
        f = self.flight
        seq = int(p[0]) if finite(p[0]) else -1
        if seq != -1 and not 0 <= seq < len(f.missions[0]):
            return mavlink.MAV_RESULT_DENIED
        if seq != -1:
            f.set_current(seq)
        reply.append((self._mission_current_msg(), False))
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_set_home(self, p, frame, reply) -> int:
        f = self.flight
        if f.in_air:
            return mavlink.MAV_RESULT_DENIED
        if p[0] >= 0.5:
            f.home = f.pos.copy()
        elif finite(p[4]) and finite(p[5]):
            e, n, _ = self.geo.to_enu(p[4], p[5], self.geo.h0)
            f.home = np.array([e, n, 0.0])
        else:
            return mavlink.MAV_RESULT_DENIED
        reply.append((self._home_msg(), False))
        return mavlink.MAV_RESULT_ACCEPTED


# the command parameters (0-based) a handler needs finite; the others may be NaN ("not given")
_NEEDS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: (0,),
    mavlink.MAV_CMD_DO_SET_MODE: (0, 1),
    mavlink.MAV_CMD_DO_CHANGE_SPEED: (1,),
    mavlink.MAV_CMD_DO_SET_HOME: (0,),
}
