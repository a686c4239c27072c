"""The phases of a live episode around its slots: finding the UAVs and their autopilot families,
checking the world, take-off and landing (each family's own, `controller.live.autopilots`).
`FlightPhases` is mixed into `LiveController`, whose state it uses."""

from __future__ import annotations

import asyncio
import time

from mavlink_bridge.contract import digest64

from .autopilots import family
from .mavsdk_calls import LiveError


class FlightPhases:
    """Discovery, the world check, take-off and landing (see `LiveController`)."""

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

    async def _families(self, systems: dict) -> None:
        """Each UAV's autopilot family (`autopilots.family`), from its autopilot's HEARTBEAT."""
        await self._until(lambda: all(self.tel.uavs[i].autopilot >= 0 for i in systems), "the UAVs' HEARTBEATs", 20.0)
        self.families = {i: family(self.tel.uavs[i].autopilot) for i in systems}
        names = sorted({f.name for f in self.families.values()})
        self.recorder.log("info", f"autopilots: {', '.join(names)}")

    def _groups(self, idx) -> list[tuple]:
        """(family, its UAVs among `idx`, in that order) for each family flying."""
        out: dict = {}
        for i in idx:
            out.setdefault(self.families[i], []).append(i)
        return list(out.items())

    async def _take_off(self, systems: dict) -> None:
        for fam, idx in self._groups(list(systems)):
            await fam.take_off(self, systems, idx)

    async def _land(self, systems: dict) -> None:
        for fam, idx in self._groups(self._alive_idx()):
            await fam.land(self, systems, idx)
        self.recorder.log("info", "landing")
        self.log("landing")
        tel = self.tel
        await self._until(lambda: all(self.families[i].landed(tel.uavs[i]) for i in self._alive_idx()), "landing")
        for i in self._alive_idx():
            self._status(i, state="landed")
        self.tel.landed()
        self.recorder.log("info", "all UAVs landed")
