"""The phases of a live episode around its slots: finding the UAVs, checking the world, take-off,
a leg's start and landing. `FlightPhases` is mixed into `LiveController`, whose state it uses."""

from __future__ import annotations

import asyncio
import math
import time

from mavlink_bridge.contract import MODE_MISSION, digest64
from mavlink_bridge.dialect import rescue as mavlink

from .mavsdk_calls import LiveError, retry


class FlightPhases:
    """Discovery, the world check, take-off, a leg's start and landing (see `LiveController`)."""

    async def _discover(self, sdk) -> dict:
        want = {i + 1 for i in range(self.scn.uav.count)}
        found: dict[int, object] = {}
        deadline = time.monotonic() + 30.0
        while want - set(found):
            for s in await sdk.get_systems():
                sid = await s.get_system_id()
                if sid in want and await s.has_autopilot():
                    found[sid] = s
            if time.monotonic() > deadline:
                raise LiveError(f"MAVSDK found UAVs {sorted(found)} of {sorted(want)} within 30 s")
            await asyncio.sleep(0.1)
        self.log(f"connected: {len(found)} UAVs through MAVSDK, GER gateway and airship through the rescue link")
        self.recorder.log("info", f"connected to {len(found)} UAVs")
        return {sid - 1: s for sid, s in found.items()}

    async def _check_world(self) -> None:
        await self._until(lambda: self.tel.slot_status is not None, "the GER gateway's slot status", 20.0)
        st = self.tel.slot_status
        if st.scenario_digest != digest64(self.scn.digest()):
            raise LiveError("the SITL runs a different scenario than the controller (digest mismatch)")
        if st.slot != 0:
            raise LiveError(f"the SITL's episode is at slot {st.slot}, not at its start; restart it")

    async def _take_off(self, systems: dict) -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync

        alt = self.scn.uav.altitude_m
        for i, s in systems.items():
            act = ActionAsync(s)
            await retry(lambda: act.set_takeoff_altitude(alt), f"set the take-off altitude of uav{i}")
            await retry(act.arm, f"arm uav{i}")
            await retry(act.takeoff, f"take off uav{i}")
            self._status(i, state="take-off")
            self.recorder.log("info", f"uav{i}: armed, taking off to {alt:g} m")
        self.log(f"armed and taking off to {alt:g} m: {', '.join(f'uav{i}' for i in systems)}")
        tel = self.tel
        await self._until(
            lambda: all(tel.uavs[i].landed_state == mavlink.MAV_LANDED_STATE_IN_AIR for i in self._alive_idx()),
            "take-off",
        )
        seen = {i: tel.uavs[i].positions for i in self._alive_idx()}  # positions may lag the landed state
        await self._until(
            lambda: all(tel.uavs[i].positions >= seen[i] + 2 for i in self._alive_idx()), "positions after take-off"
        )
        # in the air is not at H: PX4 climbs at MPC_TKO_SPEED (1.5 m/s); a UAV holds once it stops climbing
        await self._until(
            lambda: all(
                tel.uavs[i].rel_alt > alt - 0.5 or abs(tel.uavs[i].climb_rate) < 0.1 for i in self._alive_idx()
            ),
            "the take-off climb",
        )
        # MAVSDK sets MIS_TAKEOFF_ALT only once it has identified the autopilot as PX4; before that it keeps
        # the altitude to itself and may send it in NAV_TAKEOFF's param7, which PX4 reads as AMSL (seen in CI:
        # a UAV held at 0.5 m). A UAV holding below H is sent on up with a reposition (DO_REPOSITION).
        for i in self._alive_idx():
            u = tel.uavs[i]
            if u.rel_alt < alt - 0.5:
                msg = f"uav{i} holds at {u.rel_alt:.1f} m after take-off: climbing to {alt:g} m"
                self.recorder.log("warning", msg)
                self.log(msg)
                home_amsl = u.amsl - u.rel_alt
                await retry(
                    lambda: ActionAsync(systems[i]).goto_location(u.lat, u.lon, home_amsl + alt, math.nan),
                    f"climb uav{i} to {alt:g} m",
                )
        await self._until(
            lambda: all(tel.uavs[i].rel_alt > alt - 0.5 for i in self._alive_idx()), f"the climb to {alt:g} m"
        )

    async def _leg_started(self, i: int, mis) -> None:
        """PX4 may acknowledge MISSION_START and still keep its mode ("Switching to Mission is currently not
        available": it checks a new mission a cycle after the upload): start again until the UAV flies it."""
        u = self.tel.uavs[i]
        for _ in range(10):
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.0:
                if u.mode == MODE_MISSION or u.reached >= 0 or u.mission_complete or not self.alive[i]:
                    return
                await asyncio.sleep(0.02)
            self.recorder.log("warning", f"uav{i}: not in AUTO.MISSION 1 s after its leg started; starting again")
            await retry(mis.start_mission, f"start the leg of uav{i}")
        raise LiveError(f"uav{i} did not switch to AUTO.MISSION for its leg")

    async def _land(self, systems: dict) -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync

        for i in self._alive_idx():
            await retry(ActionAsync(systems[i]).land, f"land uav{i}")
            self._status(i, state="landing")
        self.recorder.log("info", "landing")
        self.log("landing")
        tel = self.tel
        await self._until(
            lambda: all(tel.uavs[i].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND for i in self._alive_idx()),
            "landing",
        )
        for i in self._alive_idx():
            self._status(i, state="landed")
        self.tel.landed()
        self.recorder.log("info", "all UAVs landed")
