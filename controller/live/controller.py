"""The live controller: the decision path of SPEC §7–§9 flown over MAVLink.

One `LiveController` talks to the SITL's systems (or any MAVLink systems that
speak the `rescue` dialect) through the recording relay of `mavlink_bridge.relay`:
UAV i's link on 127.0.0.1:(base+i) is forwarded to MAVSDK on a private port,
and every datagram in both directions goes to the MCAP recorder. Standard
services go through MAVSDK (Action, MissionRaw); the `rescue` dialect (GER
status, offload commands and results, energy queues) goes through a pymavlink
link on the same socket (the split is documented in docs/mavlink.md). What differs between
autopilot families (PX4, ArduPilot: modes, take-off, missions, a leg's end) is
`controller.live.autopilots`'s, chosen per UAV from its HEARTBEAT.

Each slot the controller builds the same `WorldView` that training uses from
telemetry (`controller.live.telemetry`), makes the slot's decision with
`controller.decision.slot.decide` (S24 over the UAVs still answering, S25, the
policy, S26), plans each leg with `sitl.model.legs.plan_legs` and uploads it as
a mission, and, when a UAV reaches its leg end, sends its offload command. The
energies of the offload results update the queues (S20).

A watchdog beside the episode judges the links (`controller.live.liveness`): a UAV
silent while the others are heard is lost, its task fails, its subarea goes
back to the unvisited pool, and the remaining slots are planned over the others
with the same Hungarian step; a lost UAV heard again is re-admitted at the next
slot. Every peer silent at once (the SITL gone), the GER gateway silent, or no
UAV left ends the run with a `LiveError` that names the silent systems.
"""

from __future__ import annotations

import asyncio
import functools
import math
import time
from typing import Callable, Optional

import numpy as np

from controller.decision import queues as q
from controller.decision.slot import decide
from mavlink_bridge.contract import (
    AIRSHIP_PORT_OFFSET,
    AIRSHIP_SYSID,
    AUTOPILOT_COMPID,
    GATEWAY_PORT_OFFSET,
    GATEWAY_SYSID,
    PAYLOAD_COMPID,
    uav_port,
)
from mavlink_bridge.dialect import rescue as mavlink
from mavlink_bridge.relay import Relay
from sitl.model import energy
from sitl.model.geodesy import Geodesy
from sitl.model.legs import plan_legs
from sitl.model.scenario import Scenario
from sitl.model.view import WorldView

from .liveness import LossSettings, PeerClock, StallClock
from .mav_protocol import Replies
from .mavsdk_calls import LiveError, free_udp_port, route_mavsdk_logs
from .phases import FlightPhases
from .slots import LiveSummary, SlotPlan, SlotRecord, offload_target
from .telemetry import Telemetry
from .watch import LinkWatch

RESEND_S = 1.0  # wall: an offload command without a result is sent again after this long
RESULT_GRACE_S = 5.0  # wall: how long results may still come once the SITL's slot stopped running
MIN_WAIT_S = 20.0  # wall: no wait gives up sooner, however fast the SITL runs (twice the SITL's slot grace)


class LiveController(LinkWatch, FlightPhases):
    """Flies one episode (or its first `slots` slots) over MAVLink; see the module docstring."""

    def __init__(
        self,
        scenario: Scenario,
        policy,
        policy_name: str,
        *,
        seed: int,
        base_port: int,
        recorder,
        slots: Optional[int] = None,
        on_status: Optional[Callable] = None,
        log: Callable[[str], None] = print,
        signing_key: Optional[bytes] = None,
        loss: LossSettings = LossSettings(),
        listen_host: str = "127.0.0.1",
    ):
        self.scn = scenario
        self.policy = policy
        self.policy_name = policy_name
        self.seed = seed
        self.recorder = recorder
        self.slots = scenario.episode.slots if slots is None else min(slots, scenario.episode.slots)
        self.on_status = on_status or (lambda rows: None)
        self.log = log
        # a slot's legs, tasks and results take about slot_s + τ of simulated time: each wait allows 3 slots + τ
        self.sim_budget_s = 3.0 * scenario.episode.slot_s + scenario.tasks.deadline_s
        z = scenario.zone
        self.geodesy = Geodesy(z.origin_lat, z.origin_lon, z.origin_alt_m)
        self.tel = Telemetry(scenario, recorder)
        self.relay = Relay(recorder, self.tel.on_message, signing_key)
        self.tel.on_reject = self.relay.reject
        self.replies = Replies()  # the autopilots' answers to the controller's own commands (`mav_protocol`)
        self.tel.on_reply = self.replies
        self.families: dict = {}  # UAV index -> its autopilot family (`autopilots`), from its HEARTBEAT
        u = scenario.uav.count
        add = functools.partial(self.relay.add, host=listen_host)
        uav = (AUTOPILOT_COMPID, PAYLOAD_COMPID)  # the frames that keep a UAV link alive and move its slot
        self.uav_links = [add(f"uav{i}", uav_port(base_port, i), i + 1, mavsdk=True, components=uav) for i in range(u)]
        self.gateway = add("ger-gateway", base_port + GATEWAY_PORT_OFFSET, GATEWAY_SYSID)
        self.airship = add("airship", base_port + AIRSHIP_PORT_OFFSET, AIRSHIP_SYSID)
        self.grid, self.cell_gers = self.tel.grid, self.tel.cell_gers
        self.queues = q.EnergyQueues(1, u, scenario.energy_budget_wh)
        self.alive = np.ones(u, dtype=bool)
        self.lost: dict[str, dict] = {}
        self.loss = loss
        self.stalls = StallClock(loss.stall_s)
        self._watching = False  # the dead-peer rule applies once every system has been found
        self._rx_at_loss: dict[int, float] = {}
        self.peer_clock = PeerClock(u)  # the SITL's own time, by which a silent UAV is judged
        self._crowded: set[str] = set()  # links on which a second address sends the link's system
        self._clock0: Optional[tuple[float, int]] = None  # (wall, simulated ms) when the world was checked
        self.visited = np.zeros((1, self.grid.count), dtype=bool)
        self.records: list[SlotRecord] = []
        self._task_id = 0
        self.status_rows = [
            {
                "uav": f"uav{i}",
                "area": "",
                "target": "",
                "share": "",
                "latency": "",
                "energy": "",
                "queue": "",
                "state": "connecting",
            }
            for i in range(u)
        ]

    # -- helpers -------------------------------------------------------------------------
    def _deadline(self, sim_s: float):
        """A wait's end, on the SITL's own clock (its time_boot_ms), so that it holds at any speed-up.

        It passes once `sim_s` simulated seconds and MIN_WAIT_S wall seconds have gone by, or after
        `sim_s` + 60 wall seconds whatever the SITL reports (a frozen or silent simulator).
        """
        wall0, sim0 = time.monotonic(), self.tel.sim_ms

        def expired() -> bool:
            wall = time.monotonic() - wall0
            sim = (self.tel.sim_ms - sim0) / 1000.0
            return (sim > sim_s and wall > MIN_WAIT_S) or wall > sim_s + 60.0

        return expired

    async def _until(self, pred, what: str, sim_s: Optional[float] = None):
        sim_s = self.sim_budget_s if sim_s is None else sim_s
        expired = self._deadline(sim_s)
        while True:
            v = pred()
            if v:
                return v
            if expired():
                raise LiveError(f"timed out after {sim_s:g} s of simulated time waiting for {what}")
            await asyncio.sleep(0.02)

    def _alive_idx(self) -> np.ndarray:
        return np.nonzero(self.alive)[0]

    def _status(self, i: int, **kw) -> None:
        self.status_rows[i].update(kw)
        self.on_status(self.status_rows)

    # -- the world view from telemetry ---------------------------------------------------------
    def _scene(self, view: WorldView) -> None:
        lo, hi = self.grid.bounds()
        peak = {j: g[4] for j, g in self.tel.gers.items()}
        self.recorder.scene(
            obstacles=[
                tuple(map(float, (*view.obstacle_xy[0, z], view.obstacle_radius[0, z], view.obstacle_height[0, z])))
                for z in range(view.obstacle_xy.shape[1])
            ],
            subareas=[
                (float(lo[b, 0]), float(lo[b, 1]), float(hi[b, 0]), float(hi[b, 1])) for b in range(self.grid.count)
            ],
            gers=[
                (
                    float(view.ger_xy[0, j, 0]),
                    float(view.ger_xy[0, j, 1]),
                    float(view.ger_available_hz[0, j] / peak[j]) if peak.get(j) else 0.0,
                )
                for j in range(view.ger_xy.shape[1])
            ],
            airship=tuple(map(float, self.scn.airship_xyz)),
        )

    # -- the episode ----------------------------------------------------------------------
    async def run(self) -> LiveSummary:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

        t0 = time.monotonic()
        route_mavsdk_logs(self.recorder)
        self.relay.start()
        self.stalls.start()
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        sdk = Mavsdk(config)
        try:
            await self._watch(self._episode(sdk))
        finally:
            self.stalls.stop()
            self.relay.forward_to_vehicles = False
            # MAVSDK's blocking calls (get_systems, add_any_connection) run on the loop's default
            # executor, and cancelling the episode does not stop one that is inside the library:
            # destroying the instance under it crashes the process. Let them return first.
            await asyncio.get_running_loop().shutdown_default_executor()
            try:
                sdk.destroy()
            except Exception:
                pass
        speed = self.sim_speed()
        self.recorder.log("info", f"the SITL's clock ran at {speed:.3g} simulated s per wall s")
        return LiveSummary(
            self.scn.name,
            self.policy_name,
            self.seed,
            self.records,
            self.lost,
            time.monotonic() - t0,
            {},
            self.relay.rejected,
            speed,
            self.tel.autopilot_speeds(),
        )

    def sim_speed(self) -> float:
        """The SITL's speed-up as its clock ran so far (NaN before the world was checked)."""
        if self._clock0 is None:
            return math.nan
        wall = time.monotonic() - self._clock0[0]
        return (self.tel.sim_ms - self._clock0[1]) / 1000.0 / wall if wall > 0 else math.nan

    async def _episode(self, sdk) -> None:
        for link in self.uav_links:
            port = free_udp_port()
            link.mavsdk_port = port
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        systems = await self._discover(sdk)
        await self._families(systems)
        await self._check_world()
        self._clock0 = (time.monotonic(), self.tel.sim_ms)
        self._watching = True
        await self._take_off(systems)
        for slot in range(self.slots):
            await self._slot(slot, systems)
        await self._land(systems)

    async def _slot(self, slot: int, systems: dict) -> None:
        """One slot: decide, start every leg, send the offloads at the legs' ends and await their
        results, account for them."""
        plan = await self._plan(slot)
        legs, ends = await self._start_legs(plan, systems)
        sent = await self._await_results(plan, legs, ends)
        self._finish_slot(plan, sent)

    async def _plan(self, slot: int) -> SlotPlan:
        """The slot's decision over the UAVs still answering, from the world view of telemetry."""
        scn = self.scn
        await self._until(lambda: self.tel.ready(slot, self._alive_idx()), f"the view of slot {slot}")
        await self._readmit(slot)
        alive = self._alive_idx()
        view = self.tel.view(slot, self.visited)
        self._scene(view)
        # S24 over the UAVs still answering (the others keep their last area), S25, the policy, S26
        last = np.array([self.records[-1].areas]) if self.records else None
        ctx, decision = decide(view, self.queues.q, self.policy, alive=self.alive, placeholder=last)
        areas = ctx.areas
        target, share = decision.target.astype(np.int64), np.clip(decision.local_share, 0.0, 1.0)
        # the legs, planned by the slot model's own geometry (S1, §3) over the live UAVs
        legs = plan_legs(
            view.for_uavs(alive), areas[:, alive], target[:, alive, None], share[:, alive, None], keep_separation=True
        )
        k_max = self.cell_gers.shape[1]
        names = [
            offload_target(share[0, i], target[0, i], k_max, self.cell_gers[areas[0, i]])[2]
            for i in range(scn.uav.count)
        ]
        self.recorder.json(
            "/controller/decisions",
            {
                "slot": slot,
                "area": areas[0].tolist(),
                "target": target[0].tolist(),
                "target_name": names,
                "local_share": share[0].tolist(),
                "alive": self.alive.tolist(),
            },
        )
        self.recorder.log("info", f"slot {slot}: areas {areas[0].tolist()}, targets {names}")
        lo, hi = self.grid.bounds()
        self.tel.serve({i: (*map(float, lo[areas[0, i]]), *map(float, hi[areas[0, i]])) for i in alive})
        return SlotPlan(slot, areas, target, share, names, alive, legs, k_max)

    async def _start_legs(self, plan: SlotPlan, systems: dict) -> tuple[dict, dict]:
        """Upload and start every leg at once, so that one UAV's MAVSDK retries do not delay the others.
        Returns, per UAV flying, the index of its leg's last item and the leg's end (ENU)."""
        legs, ends = {}, {}
        areas, share = plan.areas, plan.share

        async def start_leg(n: int, i: int) -> None:
            path = plan.legs.path[0, n, 0]
            try:
                last = await self.families[i].start_leg(self, i, systems[i], path, plan.legs.speed[0, n, 0])
            except LiveError:
                if self.alive[i]:
                    raise
                return  # lost meanwhile: its task fails ("uav lost"), the others fly on
            legs[i] = last
            ends[i] = path[-1]
            self._status(
                i, area=str(int(areas[0, i])), target=plan.names[i], share=f"{share[0, i]:.3f}", state="flying"
            )

        await asyncio.gather(*(start_leg(n, int(i)) for n, i in enumerate(plan.flying)))
        self.log(f"slot {plan.slot}: legs started, areas {areas[0].tolist()}, targets {plan.names}")
        return legs, ends

    async def _await_results(self, plan: SlotPlan, legs: dict, ends: dict) -> dict[int, int]:
        """At each leg's end the offload command, repeated every RESEND_S until its result is in (the SITL
        answers a repeat with the same result, so a lost frame either way costs one resend). Returns the
        task id sent per UAV."""
        slot, areas, target, share = plan.slot, plan.areas, plan.target, plan.share
        sent: dict[int, int] = {}
        commands: dict[int, list] = {}
        expired = self._deadline(self.sim_budget_s)
        # a task on a poor channel may run for many slots (S11: tens of thousands of seconds): while the SITL
        # reports the slot's tasks running (and its clock goes on), the wait goes on, up to 100 slots
        longest = self._deadline(100 * self.scn.episode.slot_s)
        ran_until = time.monotonic()  # the last moment the SITL reported the slot's tasks running
        while legs or not self._results_in(sent):
            now = time.monotonic()
            for i in list(legs):
                u = self.tel.uavs[i]
                if not self.alive[i]:
                    legs.pop(i)
                elif (u.reached >= legs[i] or u.mission_complete) and self._near(i, ends[i]):
                    legs.pop(i)
                    sent[i], msg = self._offload(i, slot, areas[0, i], target[0, i], share[0, i], plan.k_max)
                    commands[i] = [msg, now]
                    self._status(i, state="offloading")
            for i, cmd in commands.items():
                if self.alive[i] and sent[i] not in self.tel.results and now - cmd[1] > RESEND_S:
                    self.relay.send(self.uav_links[i], cmd[0])
                    cmd[1] = now
            if self._tasks_running(slot):
                ran_until = now
            # once the tasks are done, a result lost on the way has RESULT_GRACE_S of resends to come through
            if expired() and (legs or now - ran_until > RESULT_GRACE_S or longest()):
                waiting = sorted(legs) or [i for i in sent if sent[i] not in self.tel.results]
                names = ", ".join(f"uav{int(i)}" for i in waiting)
                raise LiveError(
                    f"slot {slot}: timed out after {self.sim_budget_s:g} s of simulated time "
                    f"waiting for the {'legs' if legs else 'offload results'} of {names}"
                )
            await asyncio.sleep(0.02)
        return sent

    def _near(self, i: int, xy) -> bool:
        """Whether UAV i is within its autopilot family's `leg_end_m` of `xy` (ENU). A leg's end is where the
        UAV is, not only what it reported: PX4 repeats MISSION_ITEM_REACHED for a while, and a repeat about
        the previous leg's last item can arrive after the next leg started."""
        u = self.tel.uavs[i]
        if not (math.isfinite(u.lat) and math.isfinite(u.lon)):
            return False
        e, n, _ = self.geodesy.to_enu(u.lat, u.lon, self.geodesy.h0)
        return math.hypot(e - float(xy[0]), n - float(xy[1])) <= self.families[i].leg_end_m

    def _tasks_running(self, slot: int) -> bool:
        st = self.tel.slot_status
        return st is not None and st.slot == slot and st.state == mavlink.RESCUE_SLOT_RUNNING

    def _results_in(self, sent: dict) -> bool:
        return all(task in self.tel.results or not self.alive[i] for i, task in sent.items())

    def _offload(self, i: int, slot: int, area: int, target: int, share: float, k_max: int) -> tuple:
        self._task_id += 1
        kind, ger, _ = offload_target(share, target, k_max, self.cell_gers[area])
        link = self.uav_links[i]
        msg = link.encoder.rescue_offload_command_encode(
            i + 1, PAYLOAD_COMPID, self._task_id, slot, int(area), kind, int(target), ger, float(share)
        )
        self.tel.expect(self._task_id, i, slot)
        self.tel.offloading(i, self._task_id, kind, ger)
        self.relay.send(link, msg)
        return self._task_id, msg

    def _finish_slot(self, plan: SlotPlan, sent: dict[int, int]) -> None:
        """Account for every task of the slot: `completed` or `late` with the result's latency and energy,
        `failed` with a reason and no latency, or `none` for a UAV lost before the slot began."""
        scn = self.scn
        slot, areas, target, names, share = plan.slot, plan.areas, plan.target, plan.names, plan.share
        u = scn.uav.count
        latency = [None] * u
        success = [False] * u
        status = ["none"] * u
        reason = [""] * u
        energy_wh = np.zeros((1, u))
        for i in plan.flying:
            task = sent.get(i)
            r = self.tel.results.get(task) if task is not None else None
            if r is None:
                status[i], reason[i] = "failed", "uav lost" if task is None else "link lost during transfer"
                continue
            energy_wh[0, i] = (r.e_tran + r.e_comp + r.e_prop + r.e_dete) / energy.J_PER_WH
            if r.result == mavlink.RESCUE_RESULT_REJECTED:
                status[i], reason[i] = "failed", "rejected"
                continue
            latency[i] = r.latency
            success[i] = r.result == mavlink.RESCUE_RESULT_OK
            status[i] = "completed" if success[i] else "late"
            self.visited[0, areas[0, i]] = True  # a failed task's subarea stays in the unvisited pool
        before = self.queues.q.copy()
        self.queues.update(energy_wh)
        self.queues.q[:, ~self.alive] = before[:, ~self.alive]  # a lost UAV's queue stays where it was
        for i in np.nonzero(~self.alive)[0]:
            if status[i] == "none":
                reason[i] = "uav lost"
        rec = SlotRecord(
            slot,
            areas[0].tolist(),
            target[0].tolist(),
            names,
            share[0].tolist(),
            latency,
            success,
            energy_wh[0].tolist(),
            self.queues.q[0].tolist(),
            self.alive.tolist(),
            status,
            reason,
        )
        self.records.append(rec)
        # one type per field (mavlink_bridge.recorder.JSON_SCHEMAS): a task without a latency is 0 s, answered
        # false; its status and reason say why
        tasks = [st for r in self.records for st in r.status if st != "none"]
        self.recorder.json(
            "/controller/latency",
            {
                "slot": slot,
                "latency_s": [0.0 if v is None else v for v in latency],
                "answered": [v is not None for v in latency],
                "success": success,
                "status": status,
                "reason": reason,
                "completion": sum(st == "completed" for st in tasks) / len(tasks) if tasks else 0.0,
            },
        )
        self.recorder.json(
            "/controller/queues",
            {"slot": slot, "queue_wh": rec.queue_wh, "energy_wh": rec.energy_wh, "budget_wh": scn.energy_budget_wh},
        )
        for i in sent:
            link = self.uav_links[i]
            self.relay.send(
                link,
                link.encoder.rescue_energy_queue_encode(
                    slot, i + 1, float(self.queues.q[0, i]), float(energy_wh[0, i]), float(scn.energy_budget_wh)
                ),
            )
            lat = f"failed: {reason[i]}" if status[i] == "failed" else f"{latency[i]:.2f} s"
            self._status(
                i,
                latency=lat,
                energy=f"{energy_wh[0, i]:.2f} Wh",
                queue=f"{self.queues.q[0, i]:.2f} Wh",
                state=f"slot {slot} done",
            )
        self.recorder.log("info", f"slot {slot} done: latency {latency}")
