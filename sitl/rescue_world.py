"""The SITL's rescue world: the slot-level world behind the SITL's systems, and task execution.

`MissionWorld` owns one `sitl.model.World` (world 0 of the scenario's seed,
the same world `rescue-ctl evaluate --seed S` runs as its episode 0). It adds
two MAVLink systems beside the UAVs (`sitl.stations`; DESIGN.md, MAVLink contract):

* the **GER gateway** (sysid 201, ``MAV_TYPE_GROUND_ROVER``) streams the whole
  GER network — RESCUE_GER_STATUS for every GER (J may exceed the 254 usable
  system ids), RESCUE_SUBAREA (this episode's tasks), RESCUE_OBSTACLE (risk
  sources) and RESCUE_SLOT_STATUS;
* the **airship** (sysid 200, ``MAV_TYPE_AIRSHIP``) hovers at its station and
  streams its position.

Each UAV's payload component (`sitl.payload`) accepts RESCUE_OFFLOAD_COMMAND for the current slot.
When every UAV still answering has sent its command, the slot's tasks start together (a UAV the
controller gave up on is waited for until a slot's flight time plus `SLOT_GRACE_SIM_S` of
simulated time and `SLOT_GRACE_WALL_S` of wall time have both passed since the first command: a
leg lasts up to a slot's flight time (PX4s fly theirs in different times: acceleration, their
own speed limits), so one UAV may send its command that much later than another; a slow or lossy
link delays a command by wall seconds, while a fast simulation covers many simulated seconds
meanwhile; a command after the start is answered RESCUE_RESULT_REJECTED), with the airship's
bandwidth and compute shared among its users (S7, S13). Each task is executed with
`sitl.model`'s equations on the live geometry:

* T^loc = ς D C / f_u (S10);
* the offloaded bits (1 − ς) D are sent at the rate of S9, evaluated each
  physics step at the UAV's live position with this slot's channel draws
  (S3–S8), so the transmission integrates the rate as the UAV moves (S11);
  with the geometric LoS model the line of sight comes from `rayTestBatch`
  ray casts in the pybullet scene (`sitl.scene`), built from the same solids;
* the serving node then computes (1 − ς) D C at its allocation (S12, S13);
* the result (RESCUE_OFFLOAD_RESULT) goes out when the task completes, with
  T^tran, T^comp, the latency (S14) and the energy parts: E^tran = P_u T^tran
  (S16), E^comp (S17), and E^prop (S18) and E^dete (S19) of the leg the UAV
  actually flew since the previous slot ended.

When every task of the slot has completed, the slot is committed to the
world: the UAVs' live positions and energies, the visits, and the next
slot's GER availability (S27). Energies also drive each UAV's BATTERY_STATUS.
"""

from __future__ import annotations

import collections
import functools
import logging
import threading
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from mavlink_bridge.contract import AIRSHIP_PORT_OFFSET, AIRSHIP_SYSID, GATEWAY_PORT_OFFSET, GATEWAY_SYSID, digest64
from mavlink_bridge.dialect import rescue as mavlink
from sitl.model import channel, energy, geometry, latency, legs, offload
from sitl.model.scenario import Scenario
from sitl.model.world import ChannelDraws, World, link_gain

from .stations import Airship, GerGateway

log = logging.getLogger(__name__)

SLOT_GRACE_SIM_S = 60.0  # simulated, beyond a slot's flight time, and
SLOT_GRACE_WALL_S = 10.0  # wall: a slot starts once both have passed since its first command, whoever is missing
LOCAL, GER, AIRSHIP = (mavlink.RESCUE_TARGET_LOCAL, mavlink.RESCUE_TARGET_GER, mavlink.RESCUE_TARGET_AIRSHIP)


# --------------------------------------------------------------------------- tasks
@dataclass
class Task:
    uav: int
    task_id: int
    slot: int
    area: int
    candidate: int
    share: float
    reply_to: tuple
    ger: int = -1
    airship: bool = False
    fallback: bool = False
    start: float = 0.0
    bits_left: float = 0.0
    t_tran: Optional[float] = None
    t_local: float = 0.0
    t_comp: float = 0.0
    latency: float = 0.0
    remote_hz: float = 0.0
    e_prop: float = 0.0
    e_dete: float = 0.0
    energy_j: float = 0.0
    n_g: int = 1
    done: bool = False


class MissionWorld:
    """The slot-level world behind the SITL's systems; stepped by the fleet's physics thread."""

    def __init__(
        self,
        scenario: Scenario,
        seed: int,
        geodesy,
        clock,
        *,
        base_port: int,
        api_host: str = "127.0.0.1",
        gcs=None,
        bind_host: str = "127.0.0.1",
        failures: Optional[dict[int, int]] = None,
        signing_key: Optional[bytes] = None,
    ):
        self.scenario = scenario
        self.seed = seed
        self.geodesy = geodesy
        self.clock = clock
        self.world = World(scenario, 1, seed)
        self.failures = dict(failures or {})  # uav index -> slot at which it stops answering
        self.vehicles: list = []
        self.payloads: list = []  # the UAVs' rescue payloads, index u
        self.payload_nodes: list = []  # their MAVLink components
        self.lock = threading.RLock()
        """Held by the physics thread while it steps; no protocol thread ever waits for it: commands
        arrive through `_commands`, and the streams read the snapshots `_publish` leaves."""
        self._commands: collections.deque = collections.deque()  # (payload, RESCUE_OFFLOAD_COMMAND, addr)
        self._gers: tuple = ()  # (slot, f_j of every GER): what RESCUE_GER_STATUS reports
        self._visited = np.zeros(0, dtype=bool)  # what RESCUE_SUBAREA reports
        self.tasks: dict[int, Task] = {}  # uav index -> this slot's task
        self._first_command: Optional[tuple[float, float]] = None  # (simulated, wall) time of the slot's first
        self._running = False
        self.results_sent = 0
        self._last_result: dict[int, tuple] = {}  # uav index -> (task_id, its result frame)
        self.airship = Airship(
            AIRSHIP_SYSID,
            clock=clock,
            world=self,
            bind_host=bind_host,
            signing_key=signing_key,
            targets=[(api_host, base_port + AIRSHIP_PORT_OFFSET), gcs],
        )
        self.gateway = GerGateway(
            GATEWAY_SYSID,
            clock=clock,
            world=self,
            bind_host=bind_host,
            signing_key=signing_key,
            targets=[(api_host, base_port + GATEWAY_PORT_OFFSET), gcs],
        )
        self.nodes = [self.airship, self.gateway]
        from .scene import BulletScene

        self.scene = BulletScene(self.world)  # pybullet DIRECT: the solids, GERs, airship and UAVs
        self._publish()

    def _publish(self) -> None:
        """Copies of what the streams report, replaced whole (one reference each): the gateway's I/O
        thread reads them without the lock, so a long physics step never delays its frames."""
        w = self.world
        self._gers = (w.slot, w.ger_available_hz[0].copy())
        self._visited = w.visited[0].copy()

    def attach(self, vehicles: list, payloads: list) -> None:
        """Bind the fleet's UAVs (index u = sysid − 1) to this world: their payload components
        (`sitl.payload.PayloadNode`) run its tasks, its energies drive the builtin autopilots'
        batteries (`vehicles`; empty when the autopilots are PX4s with batteries of their own)."""
        self.vehicles = vehicles
        self.payloads = [p.payload for p in payloads]
        self.payload_nodes = payloads
        for p in self.payloads:
            p.world = self
        for u, v in enumerate(vehicles):
            v.energy_used_wh = functools.partial(self.energy_used_wh, u)
        self._apply_failures()

    # -- streams ------------------------------------------------------------------------
    @property
    def episode_done(self) -> bool:
        return self.world.done

    def slot_status_msg(self, mav, t_ms: int):
        w = self.world
        state = (
            mavlink.RESCUE_SLOT_EPISODE_DONE
            if w.done
            else mavlink.RESCUE_SLOT_RUNNING
            if self._running
            else mavlink.RESCUE_SLOT_WAITING
        )
        return mav.rescue_slot_status_encode(
            t_ms, w.slot, self.scenario.episode.slots, state, digest64(self.scenario.digest()), self.seed & 0xFFFFFFFF
        )

    def ger_status_msgs(self, mav, t_ms: int) -> list:
        w = self.world
        slot, avail = self._gers
        out = []
        j_count = self.scenario.ger.count
        for j in range(j_count):
            x, y = w.ger_xy[0, j]
            lat, lon, _ = self.geodesy.to_geodetic(x, y, 0.0)
            out.append(
                mav.rescue_ger_status_encode(
                    t_ms,
                    slot,
                    j,
                    j_count,
                    int(w.ger_cell[j]),
                    float(x),
                    float(y),
                    int(round(lat * 1e7)),
                    int(round(lon * 1e7)),
                    float(avail[j]),
                    float(w.ger_fmax[0, j]),
                )
            )
        return out

    def subarea_msgs(self, mav) -> list:
        w = self.world
        b_count = w.grid.count
        visited = self._visited
        return [
            mav.rescue_subarea_encode(b, b_count, float(w.data_bits[0, b]), float(w.intensity[0, b]), int(visited[b]))
            for b in range(b_count)
        ]

    def obstacle_msgs(self, mav) -> list:
        w = self.world
        z_count = self.scenario.obstacles.count
        return [
            mav.rescue_obstacle_encode(
                z,
                z_count,
                float(w.obstacle_xy[0, z, 0]),
                float(w.obstacle_xy[0, z, 1]),
                float(w.obstacle_radius[0, z]),
                float(w.obstacle_height[0, z]),
            )
            for z in range(z_count)
        ]

    def energy_used_wh(self, u: int) -> float:
        return float(self.world.energy_used_wh[0, u])

    def uav_state(self, u: int) -> tuple:
        """RESCUE_UAV_STATE's fields but the position: slot, P_u, B_u, energy used and left (Wh)."""
        w = self.world
        used = self.energy_used_wh(u)
        return (
            w.slot,
            float(w.tx_power[0, u]),
            float(w.bandwidth[0, u]),
            used,
            max(self.scenario.uav.battery_wh - used, 0.0),
        )

    def battery_fraction(self, u: int) -> float:
        cap = self.scenario.uav.battery_wh
        return max(0.0, 1.0 - self.energy_used_wh(u) / cap)

    # -- commands -----------------------------------------------------------------------
    def offload(self, payload, msg, addr) -> None:
        """RESCUE_OFFLOAD_COMMAND from the I/O thread of UAV `payload.uav`'s payload: handled by the
        physics thread at its next step (the I/O thread goes on at once, whatever the step costs)."""
        self._commands.append((payload, msg, addr))

    def _offload(self, payload, msg, addr) -> None:
        """One queued command, in the physics thread with the lock held."""
        u = payload.uav
        w = self.world
        k_max = w.k_max
        # a repeated command (the controller re-sends until it has a result): one task, one result
        last = self._last_result.get(u)
        if last is not None and last[0] == msg.task_id:
            payload.queue(last[1], addr)
            return
        if u in self.tasks and self.tasks[u].task_id == msg.task_id:
            return
        ok = (
            not w.done
            and msg.slot == w.slot
            and not self._running
            and u not in self.tasks
            and 0 <= msg.subarea < w.grid.count
            and 0 <= msg.candidate <= k_max
            and np.isfinite(msg.local_share)
            and 0.0 <= msg.local_share <= 1.0
        )
        if ok and msg.candidate < k_max:
            ok = w.cell_gers[msg.subarea, msg.candidate] >= 0
        if not ok:
            payload.reject(msg, addr)
            return
        self.tasks[u] = Task(u, msg.task_id, msg.slot, msg.subarea, msg.candidate, float(msg.local_share), addr)
        if self._first_command is None:
            self._first_command = (self.clock.time, time.monotonic())

    # -- physics ------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """One physics step (sim seconds), after the vehicles moved."""
        with self.lock:
            while self._commands:
                self._offload(*self._commands.popleft())
            for p in self.payloads:
                p.sample()
            if not self._running and self.tasks:
                answering = [u for u, n in enumerate(self.payload_nodes) if n.answering]
                sim0, wall0 = self._first_command or (self.clock.time, time.monotonic())
                grace_sim = self.scenario.episode.slot_s + SLOT_GRACE_SIM_S
                waited = self.clock.time - sim0 > grace_sim and time.monotonic() - wall0 > SLOT_GRACE_WALL_S
                if all(u in self.tasks for u in answering) or waited:
                    self._start_slot()  # at the end of this step: tasks run from the next one
                    return
            if self._running:
                self._advance_tasks(dt)

    def _start_slot(self) -> None:
        scn, w = self.scenario, self.world
        uav = scn.uav
        k_max = w.k_max
        now = self.clock.time
        tasks = list(self.tasks.values())
        f_ger = []  # f_j(t_i) of each task's GER, 0 for the airship
        for t in tasks:
            if t.candidate < k_max:
                t.ger = int(w.cell_gers[t.area, t.candidate])
            f_ger.append(float(w.ger_available_hz[0, t.ger]) if t.candidate < k_max else 0.0)
            airship, fallback = offload.airship_fallback(t.candidate < k_max, f_ger[-1])
            t.airship, t.fallback = bool(airship), bool(fallback)
        n_g = int(offload.airship_users([t.airship for t in tasks], [t.share < 1.0 for t in tasks], uav_axis=0))
        for t, f in zip(tasks, f_ger):
            data = float(w.data_bits[0, t.area])
            intensity = float(w.intensity[0, t.area])
            t.remote_hz = float(offload.airship_share(t.airship, n_g, scn.airship.compute_hz, f))
            t.start = now
            t.t_local = float(latency.local_time(t.share, data, intensity, uav.compute_hz))
            t.bits_left = (1.0 - t.share) * data
            t.t_comp = (
                float(latency.remote_compute_time(t.share, data, intensity, t.remote_hz)) if t.share < 1.0 else 0.0
            )
            if t.share >= 1.0:
                t.t_tran = 0.0
            t.n_g = n_g
            t.e_prop, t.e_dete = self._leg_energy(t.uav)
        self._view = w.view()
        self._running = True

    def _leg_energy(self, u: int) -> tuple[float, float]:
        """E^prop (S18) and E^dete (S19) of the leg flown since the previous slot ended."""
        scn, w = self.scenario, self.world
        p = self.payloads[u]
        pts = np.asarray(p.track.points or [p.position()[:2]], dtype=float)
        if len(pts) == 1:
            pts = np.vstack([pts, pts])
        distance = float(geometry.path_lengths(pts)[-1])
        speed = distance / scn.episode.slot_s
        centres = legs.segment_centres(pts, distance, scn.uav.detection_segments)
        e_dete = float(
            energy.detection_energy(scn.uav.detection_j_per_m, centres, w.obstacle_xy[0], scn.uav.sensing_radius_m)
        )
        return float(energy.propulsion_energy(scn.uav.propulsion_coeff, speed)), e_dete

    def _rate(self, t: Task) -> float:
        """S3–S9 at the UAV's live position, with this slot's draws for its candidate."""
        scn, w = self.scenario, self.world
        pos = self.payloads[t.uav].position()
        tx = np.array([[[[pos[0], pos[1], max(pos[2], 0.0)]]]])
        if t.airship:
            rx = np.asarray(scn.airship_xyz, dtype=float)[None, None, None]
        else:
            gx, gy = w.ger_xy[0, t.ger]
            rx = np.array([[[[gx, gy, scn.ger.height_m]]]])
        d = w.realised_draws()
        idx = np.array([[[t.candidate]]])
        draws = ChannelDraws(
            *(a[:, t.uav : t.uav + 1] for a in (d.fading_los, d.fading_nlos, d.shadow_los_db, d.shadow_nlos_db))
        ).gather(idx)
        los = None
        if scn.channel.los == "geometric":  # ray casts in the pybullet scene (§4 geometric LoS)
            los = self.scene.line_of_sight(tx.reshape(1, 3), np.broadcast_to(rx, tx.shape).reshape(1, 3))
        gain = link_gain(self._view, tx, rx, draws, always_los=np.array([[[t.airship]]]), los=los)
        bw = float(offload.airship_share(t.airship, t.n_g, scn.airship.bandwidth_hz, float(w.bandwidth[0, t.uav])))
        return float(
            channel.rate(bw, float(w.tx_power[0, t.uav]), gain[0, 0, 0], channel.dbm_to_w(scn.channel.noise_dbm))
        )

    def _advance_tasks(self, dt: float) -> None:
        now = self.clock.time
        for t in self.tasks.values():
            if t.done:
                continue
            if t.t_tran is None:  # still transmitting: integrate the rate over this step
                r = self._rate(t)
                sent = r * dt
                elapsed = now - dt - t.start
                if r > 0 and sent >= t.bits_left:
                    t.t_tran = elapsed + t.bits_left / r
                    t.bits_left = 0.0
                else:
                    t.bits_left -= sent
            if t.t_tran is not None:
                t.latency = float(
                    latency.completion_time(
                        t.t_local, latency.remote_time(t.t_tran, t.t_comp), self.scenario.episode.latency_mode
                    )
                )
                if now - t.start >= t.latency:
                    self._finish(t)
        if all(t.done for t in self.tasks.values()):
            self._commit_slot()

    def _finish(self, t: Task) -> None:
        scn, w = self.scenario, self.world
        uav = scn.uav
        t.done = True
        data, intensity = float(w.data_bits[0, t.area]), float(w.intensity[0, t.area])
        power = float(w.tx_power[0, t.uav])
        e_tran = float(energy.transmission_energy(power, t.t_tran))
        e_comp = float(energy.computation_energy(uav.kappa, uav.compute_hz, t.share, data, intensity))
        t.energy_j = e_tran + e_comp + t.e_prop + t.e_dete
        offloads = t.share < 1.0
        served = LOCAL if not offloads else (AIRSHIP if t.airship else GER)
        late = t.latency > scn.tasks.deadline_s
        rate = (1.0 - t.share) * data / t.t_tran if offloads and t.t_tran > 0 else 0.0
        p = self.payloads[t.uav]
        msg = p.mav.rescue_offload_result_encode(
            t.task_id,
            t.slot,
            mavlink.RESCUE_RESULT_LATE if late else mavlink.RESCUE_RESULT_OK,
            served,
            t.ger if served == GER else -1,
            int(t.fallback and offloads),
            t.share,
            rate,
            t.t_local,
            t.t_tran,
            t.t_comp,
            t.latency,
            e_tran,
            e_comp,
            t.e_prop,
            t.e_dete,
        )
        p.queue(msg, t.reply_to)
        self._last_result[t.uav] = (t.task_id, msg)
        self.results_sent += 1

    def _commit_slot(self) -> None:
        """All tasks done: commit the slot to the world (S27) and open the next."""
        u_count = self.scenario.uav.count
        areas = np.full((1, u_count), -1)
        energy_wh = np.zeros((1, u_count))
        for u, t in self.tasks.items():
            areas[0, u] = t.area
            energy_wh[0, u] = t.energy_j / energy.J_PER_WH
        end_xy = np.array([[pos[0], pos[1]] for pos in (p.position() for p in self.payloads)])[None]
        self.world.commit(areas, end_xy, energy_wh)
        self._publish()
        # the scene's UAV bodies follow slot by slot (they never block a ray: only solids do)
        self.scene.set_uav_positions(np.array([p.position() for p in self.payloads]))
        for u, v in enumerate(self.vehicles):
            v.flight.battery = self.battery_fraction(u)
        for p in self.payloads:
            p.new_leg()
        self.tasks = {}
        self._first_command = None
        self._running = False
        self._apply_failures()

    def _apply_failures(self) -> None:
        for u, slot in self.failures.items():
            p = self.payload_nodes[u] if 0 <= u < len(self.payload_nodes) else None
            if p is not None and self.world.slot >= slot and p.answering:
                log.warning("uav%d: fault injected at slot %d: it stops answering", u, self.world.slot)
                p.go_silent()  # the whole system: payload and (builtin) autopilot
                if u < len(self.vehicles):
                    self.vehicles[u].go_silent()
