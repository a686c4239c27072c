"""The watch over a live episode's links: which UAVs are lost or heard again, and when the run cannot go
on. `LinkWatch` is mixed into `LiveController`, whose links, state and recorder it uses; the rules
themselves are `controller.live.liveness`'s pure functions."""

from __future__ import annotations

import asyncio
import math
import time

from mavlink_bridge.contract import GATEWAY_SYSID

from .liveness import all_silent, silent_uavs
from .mavsdk_calls import LiveError


class LinkWatch:
    """Loss, re-admission and the dead-peer rules (see `LiveController`)."""

    def _check_lost(self) -> None:
        """Apply the rules of `controller.live.liveness`; raises `LiveError` when the run cannot go on."""
        now = time.monotonic()
        awake = self.stalls.note()
        others = [self.gateway.last_rx, self.airship.last_rx]
        last_rx = [l.last_rx for l in self.uav_links]
        st = self.tel.slot_status
        peer_s = self.peer_clock.silences(now, None if st is None else st.time_boot_ms, last_rx)
        for i, silent in silent_uavs(last_rx, others, self.alive, now, awake, self.loss.lost_after_s, peer_s):
            self.alive[i] = False
            self._rx_at_loss[i] = self.uav_links[i].last_rx
            self.lost[f"uav{i}"] = {"slot": len(self.records), "silent_s": round(silent, 3)}
            msg = (
                f"uav{i} lost: silent for {silent:.2f} s wall ({peer_s[i] if peer_s else math.nan:.1f} s of the "
                f"SITL's time) while the other links were heard, at slot "
                f"{len(self.records)}; re-planning over {int(self.alive.sum())} UAVs"
            )
            self.recorder.log("warning", msg)
            self.log(msg)
            self.status_rows[i]["state"] = "LOST"
            self.on_status(self.status_rows)
        for link in self.relay.links.values():
            if link.others and link.name not in self._crowded:
                self._crowded.add(link.name)
                msg = self.crowded()
                self.recorder.log("warning", msg)
                self.log(msg)
        if not self.alive.any():
            raise LiveError(
                "every UAV is lost: "
                + ", ".join(f"{n} (slot {v['slot']}, silent {v['silent_s']:.1f} s)" for n, v in self.lost.items())
            )
        if not self._watching:
            return
        links = [l for i, l in enumerate(self.uav_links) if self.alive[i]] + [self.gateway, self.airship]
        dead = self.loss.dead_after_s
        if all_silent([l.last_rx for l in links], now, awake, dead):
            raise LiveError(
                f"no frame for {dead:g} s of wall time from {', '.join(l.name for l in links)}: "
                "the SITL or the network is gone"
            )
        others = [l.last_rx for l in links if l is not self.gateway]
        if all_silent([self.gateway.last_rx], now, awake, dead) and not all_silent(
            others, now, awake, self.loss.lost_after_s
        ):  # the gateway alone went silent
            raise LiveError(f"no frame for {dead:g} s of wall time from the GER gateway (system {GATEWAY_SYSID})")

    def crowded(self) -> str:
        """A line naming the links on which another address sends frames of the link's system (two SITLs on
        one base port, or a spoofer), or ""."""
        parts = [
            f"{l.name} (system {l.sysid} from {l.peer[0]}:{l.peer[1]} and also from "
            f"{', '.join(f'{a[0]}:{a[1]}' for a in sorted(l.others))})"
            for l in self.relay.links.values()
            if l.others and l.peer
        ]
        return (
            ("two senders on one link, only the first is heard: " + "; ".join(parts) + " (two SITLs on one base port?)")
            if parts
            else ""
        )

    async def _readmit(self, slot: int) -> None:
        """A lost UAV heard again (within `lost_after_s`, after its loss) that reports its state for this
        slot takes part from this slot on. Its report may come after the others' (another link): it gets
        up to `lost_after_s` of wall time more."""

        def back(i: int) -> bool:
            link = self.uav_links[i]
            return (
                not self.alive[i]
                and link.last_rx > self._rx_at_loss.get(i, math.inf)
                and time.monotonic() - link.last_rx < self.loss.lost_after_s
            )

        end = time.monotonic() + self.loss.lost_after_s
        while time.monotonic() < end and any(
            back(i) and self.tel.uavs[i].state_slot != slot for i in range(len(self.uav_links))
        ):
            await asyncio.sleep(0.02)
        for i in range(len(self.uav_links)):
            name = f"uav{i}"
            if back(i) and self.tel.uavs[i].state_slot == slot:
                self.alive[i] = True
                self.lost[name]["readmitted_slot"] = slot
                msg = f"{name} heard again: re-admitted at slot {slot}"
                self.recorder.log("info", msg)
                self.log(msg)

    async def _watch(self, episode):
        """Run `episode`, judging the links every 50 ms beside it (MAVSDK calls may block the episode for
        seconds); a `LiveError` from the judge cancels the episode."""
        task = asyncio.ensure_future(episode)
        try:
            while not task.done():
                await asyncio.wait({task}, timeout=0.05)
                if not task.done():
                    self._check_lost()
        except LiveError:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            raise
        return await task
