"""What differs between the autopilot families the live controller flies, one class per family, chosen
per UAV from its autopilot's HEARTBEAT (`family`): `Px4` for MAV_AUTOPILOT_PX4 (PX4, and the builtin
SITL, which speaks as a PX4 quad), `ArduPilot` for MAV_AUTOPILOT_ARDUPILOTMEGA (ArduCopter).

| | PX4 | ArduPilot (ArduCopter) |
|---|---|---|
| take-off | MAVSDK Action: arm, takeoff (AUTO.TAKEOFF) | GUIDED (custom_mode 4), arm (retried until the pre-arm checks pass: the EKF needs about 40–45 s of simulated time after boot), MAV_CMD_NAV_TAKEOFF |
| a leg | MAVSDK MissionRaw upload and start; AUTO.MISSION (4, 4) | the mission protocol by pymavlink (`mav_protocol`), item 0 the home position; MAV_CMD_MISSION_START; AUTO (3) |
| a leg's end | MISSION_ITEM_REACHED of its last item, or MISSION_CURRENT complete, within `leg_end_m` | the same, the last item's seq counting the home item |
| landing | MAVSDK Action land, EXTENDED_SYS_STATE on ground | LAND (9); landed once disarmed (LAND disarms on touch-down) |

MAVSDK's ArduPilot support stops short of its mission plugins and take-off, so on ArduPilot the
controller speaks the command and mission protocols itself on the relay link, with the same retries.
"""

from __future__ import annotations

import asyncio
import math
import time

from mavlink_bridge.contract import MODE_MISSION
from mavlink_bridge.dialect import rescue as mavlink

from .mav_protocol import command, result_name, upload_mission
from .mavsdk_calls import LiveError, leg_items, retry


def family(autopilot: int):
    """The family of a HEARTBEAT's `autopilot` field (PX4 for anything but ArduPilot)."""
    return ARDUPILOT if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA else PX4


class Px4:
    """PX4 through MAVSDK (and the builtin SITL, a PX4 quad on the wire)."""

    name = "PX4"
    leg_end_m = 15.0  # a leg has ended once its last item is reached within this of its end (NAV_ACC_RAD 10 m)

    async def take_off(self, c, systems: dict, idx: list[int]) -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync

        alt = c.scn.uav.altitude_m
        mine = lambda: [i for i in c._alive_idx() if i in idx]  # noqa: E731
        for i in idx:
            act = ActionAsync(systems[i])
            await retry(lambda: act.set_takeoff_altitude(alt), f"set the take-off altitude of uav{i}")
            await retry(act.arm, f"arm uav{i}")
            await retry(act.takeoff, f"take off uav{i}")
            c._status(i, state="take-off")
            c.recorder.log("info", f"uav{i}: armed, taking off to {alt:g} m")
        c.log(f"armed and taking off to {alt:g} m: {', '.join(f'uav{i}' for i in idx)}")
        tel = c.tel
        await c._until(
            lambda: all(tel.uavs[i].landed_state == mavlink.MAV_LANDED_STATE_IN_AIR for i in mine()), "take-off"
        )
        seen = {i: tel.uavs[i].positions for i in mine()}  # positions may lag the landed state
        await c._until(lambda: all(tel.uavs[i].positions >= seen[i] + 2 for i in mine()), "positions after take-off")
        # in the air is not at H: PX4 climbs at MPC_TKO_SPEED (1.5 m/s); a UAV holds once it stops climbing
        await c._until(
            lambda: all(tel.uavs[i].rel_alt > alt - 0.5 or abs(tel.uavs[i].climb_rate) < 0.1 for i in mine()),
            "the take-off climb",
        )
        # MAVSDK sets MIS_TAKEOFF_ALT only once it has identified the autopilot as PX4; before that it keeps
        # the altitude to itself and may send it in NAV_TAKEOFF's param7, which PX4 reads as AMSL (seen in CI:
        # a UAV held at 0.5 m). A UAV holding below H is sent on up with a reposition (DO_REPOSITION).
        for i in mine():
            u = tel.uavs[i]
            if u.rel_alt < alt - 0.5:
                msg = f"uav{i} holds at {u.rel_alt:.1f} m after take-off: climbing to {alt:g} m"
                c.recorder.log("warning", msg)
                c.log(msg)
                home_amsl = u.amsl - u.rel_alt
                await retry(
                    lambda: ActionAsync(systems[i]).goto_location(u.lat, u.lon, home_amsl + alt, math.nan),
                    f"climb uav{i} to {alt:g} m",
                )
        await c._until(lambda: all(tel.uavs[i].rel_alt > alt - 0.5 for i in mine()), f"the climb to {alt:g} m")

    async def start_leg(self, c, i: int, system, path, speed: float) -> int:
        """Upload and start UAV i's leg; the index of its last item."""
        from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

        items = leg_items(c.geodesy, c.scn.uav.altitude_m, path, speed)
        c.tel.leg_uploading(i)
        mis = MissionRawAsync(system)
        await retry(lambda: mis.upload_mission(items), f"upload the leg of uav{i}")
        await retry(mis.start_mission, f"start the leg of uav{i}")
        # frames are relayed in order: every MISSION_CURRENT seen from here on is about this leg
        c.tel.leg_started(i)
        await self._leg_started(c, i, mis)
        return len(items) - 1

    async def _leg_started(self, c, i: int, mis) -> None:
        """PX4 may acknowledge MISSION_START and still keep its mode ("Switching to Mission is currently not
        available": it checks a new mission a cycle after the upload): start again until the UAV flies it."""
        u = c.tel.uavs[i]
        for _ in range(10):
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.0:
                if u.mode == MODE_MISSION or u.reached >= 0 or u.mission_complete or not c.alive[i]:
                    return
                await asyncio.sleep(0.02)
            c.recorder.log("warning", f"uav{i}: not in AUTO.MISSION 1 s after its leg started; starting again")
            await retry(mis.start_mission, f"start the leg of uav{i}")
        raise LiveError(f"uav{i} did not switch to AUTO.MISSION for its leg")

    async def land(self, c, systems: dict, idx: list[int]) -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync

        for i in idx:
            await retry(ActionAsync(systems[i]).land, f"land uav{i}")
            c._status(i, state="landing")

    def landed(self, u) -> bool:
        return u.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


class ArduPilot:
    """ArduCopter: the command and mission protocols by pymavlink on the relay link (`mav_protocol`)."""

    name = "ArduPilot"
    leg_end_m = 15.0  # as for PX4; ArduCopter counts a waypoint reached within WPNAV_RADIUS (2 m)
    GUIDED, AUTO, LAND = 4, 3, 9  # ArduCopter's custom_mode numbers (RTL is 6)
    ARM_SIM_S = 120.0  # simulated s: how long arming is retried (the EKF's GPS takes 40–45 s after boot)

    async def _mode(self, c, i: int, mode: int, name: str) -> None:
        r = await command(c, i, mavlink.MAV_CMD_DO_SET_MODE, 1, mode, what=f"switch uav{i} to {name}")
        if r != mavlink.MAV_RESULT_ACCEPTED:
            raise LiveError(f"uav{i}: ArduPilot refused {name} ({result_name(r)})")

    async def take_off(self, c, systems: dict, idx: list[int]) -> None:
        alt = c.scn.uav.altitude_m
        await asyncio.gather(*(self._take_off(c, i, alt) for i in idx))
        c.log(f"armed and taking off to {alt:g} m: {', '.join(f'uav{i}' for i in idx)}")
        tel = c.tel
        await c._until(
            lambda: all(tel.uavs[i].rel_alt > alt - 1.0 for i in c._alive_idx() if i in idx), f"the climb to {alt:g} m"
        )

    async def _take_off(self, c, i: int, alt: float) -> None:
        """GUIDED, arm, NAV_TAKEOFF; a refused arm (pre-arm checks) or take-off is tried again each second.
        GUIDED is set right before arming: SITL's simulated RC selects a mode of its own at boot."""
        expired = c._deadline(self.ARM_SIM_S)
        refused = ""
        while c.alive[i]:
            await self._mode(c, i, self.GUIDED, "GUIDED")
            r = await command(c, i, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, what=f"arm uav{i}")
            if r == mavlink.MAV_RESULT_ACCEPTED:
                r = await command(c, i, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt, what=f"take off uav{i}")
                if r == mavlink.MAV_RESULT_ACCEPTED:
                    c._status(i, state="take-off")
                    c.recorder.log("info", f"uav{i}: armed, taking off to {alt:g} m")
                    return
                refused = f"take-off refused ({result_name(r)})"
            else:
                refused = f"arming refused ({result_name(r)}: pre-arm checks)"
            if expired():
                raise LiveError(f"uav{i}: {refused} for {self.ARM_SIM_S:g} s of simulated time")
            await asyncio.sleep(1.0)

    def mission(self, c, i: int, path, speed: float) -> list[tuple]:
        """The leg as MISSION_ITEM_INT fields: item 0 the home position (ArduPilot's own), then the
        items PX4 flies (DO_CHANGE_SPEED, the waypoints)."""
        u = c.tel.uavs[i]
        lat, lon = (u.lat, u.lon) if math.isfinite(u.lat) else c.geodesy.to_geodetic(0.0, 0.0, 0.0)[:2]
        home = (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0)
        out = [(*home, int(round(lat * 1e7)), int(round(lon * 1e7)), 0.0)]
        for it in leg_items(c.geodesy, c.scn.uav.altitude_m, path, speed):
            p4 = 0.0 if math.isnan(it.param4) else it.param4
            out.append(
                (it.frame, it.command, 0, it.autocontinue, it.param1, it.param2, it.param3, p4, it.x, it.y, it.z)
            )
        return out

    async def start_leg(self, c, i: int, system, path, speed: float) -> int:
        items = self.mission(c, i, path, speed)
        c.tel.leg_uploading(i)
        await upload_mission(c, i, items, f"upload the leg of uav{i}")
        u = c.tel.uavs[i]
        for _ in range(10):
            r = await command(c, i, mavlink.MAV_CMD_MISSION_START, 1, len(items) - 1, what=f"start the leg of uav{i}")
            if r == mavlink.MAV_RESULT_ACCEPTED:
                c.tel.leg_started(i)
                t0 = time.monotonic()
                while time.monotonic() - t0 < 1.0:
                    if u.custom_mode == self.AUTO or not c.alive[i]:
                        return len(items) - 1
                    await asyncio.sleep(0.02)
            c.recorder.log("warning", f"uav{i}: not in AUTO 1 s after its leg started ({result_name(r)}); again")
        raise LiveError(f"uav{i} did not switch to AUTO for its leg")

    async def land(self, c, systems: dict, idx: list[int]) -> None:
        for i in idx:
            await self._mode(c, i, self.LAND, "LAND")
            c._status(i, state="landing")

    def landed(self, u) -> bool:
        return not u.armed and u.rel_alt < 1.0


PX4, ARDUPILOT = Px4(), ArduPilot()
