"""The SITL's rescue world: the GER gateway, the airship, and task execution.

`MissionWorld` owns one `sitl.model.World` (world 0 of the scenario's seed,
the same world `rescue-ctl evaluate --seed S` runs as its episode 0). It adds
two MAVLink systems beside the UAVs (DESIGN.md, MAVLink contract):

* the **GER gateway** (sysid 201, ``MAV_TYPE_GROUND_ROVER``) streams the whole
  GER network — RESCUE_GER_STATUS for every GER (J may exceed the 254 usable
  system ids), RESCUE_SUBAREA (this episode's tasks), RESCUE_OBSTACLE (risk
  sources) and RESCUE_SLOT_STATUS;
* the **airship** (sysid 200, ``MAV_TYPE_AIRSHIP``) hovers at its station and
  streams its position.

Each UAV accepts RESCUE_OFFLOAD_COMMAND for the current slot. When every UAV
still answering has sent its command (or `SLOT_GRACE_S` of wall time after the
first), the slot's tasks start together, with the airship's bandwidth and
compute shared among its users (S7, S13). Each task is executed with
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

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from mavlink_bridge.contract import (AIRSHIP_PORT_OFFSET, AIRSHIP_SYSID, GATEWAY_PORT_OFFSET,  # noqa: F401
                                      GATEWAY_SYSID, digest64)
from mavlink_bridge.dialect import rescue as mavlink
from sitl.model import channel, energy, geometry, latency
from sitl.model.scenario import Scenario
from sitl.model.world import ChannelDraws, World, link_gain

from .node import MavNode

log = logging.getLogger(__name__)

SLOT_GRACE_S = 2.0  # wall: start a slot this long after its first command even if some UAV is silent
LOCAL, GER, AIRSHIP = (mavlink.RESCUE_TARGET_LOCAL, mavlink.RESCUE_TARGET_GER, mavlink.RESCUE_TARGET_AIRSHIP)


# --------------------------------------------------------------------------- stations
class Station(MavNode):
    """A non-flying system: heartbeat, health, position; REQUEST_MESSAGE and
    SET_MESSAGE_INTERVAL over the command protocol, UNSUPPORTED for the rest."""

    MAV_TYPE = mavlink.MAV_TYPE_GENERIC

    def __init__(self, sysid: int, *, clock, world: "MissionWorld", targets: list, **kw):
        super().__init__(sysid, clock=clock, targets=targets, **kw)
        self.world = world
        self.commands_received = 0
        self.acks_sent = 0

    def _heartbeat_msg(self):
        return self._mav.heartbeat_encode(
            self.MAV_TYPE, mavlink.MAV_AUTOPILOT_PX4,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED,
            (4 << 16) | (3 << 24), mavlink.MAV_STATE_ACTIVE)  # PX4 AUTO.LOITER

    def _sys_status_msg(self):
        s = mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        return self._mav.sys_status_encode(s, s, s, 100, 24000, 100, 100, 0, 0, 0, 0, 0, 0)

    def _position_msg(self, xyz):
        lat, lon, h = self.world.geodesy.to_geodetic(*xyz)
        return self._mav.global_position_int_encode(
            self._time_boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(h * 1000)),
            int(round(xyz[2] * 1000)), 0, 0, 0, 0)

    def _command(self, msg, addr, command: int, p0: float, p1: float) -> None:
        self.commands_received += 1
        result = mavlink.MAV_RESULT_UNSUPPORTED
        after = []
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            after = self._build_all(int(p0)) if np.isfinite(p0) else []
            result = mavlink.MAV_RESULT_ACCEPTED if after else mavlink.MAV_RESULT_DENIED
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(p0) if np.isfinite(p0) else -1
            if mid in self._builders() and np.isfinite(p1):
                hz = self.DEFAULT_STREAMS.get(mid)
                self._set_stream(mid, 0.0 if p1 == -1 else (1.0 / hz if p1 == 0 and hz else max(p1 * 1e-6, 0.01)))
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_DENIED
        self._send(self._mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(),
                                                msg.get_srcComponent()), addr)
        self.acks_sent += 1
        for m in after:
            self._send(m, addr)

    def _h_command_long(self, msg, addr) -> None:
        self._command(msg, addr, msg.command, msg.param1, msg.param2)

    def _h_command_int(self, msg, addr) -> None:
        self._command(msg, addr, msg.command, msg.param1, msg.param2)

    HANDLERS = {"COMMAND_LONG": _h_command_long, "COMMAND_INT": _h_command_int}


class Airship(Station):
    NAME = "airship"
    MAV_TYPE = mavlink.MAV_TYPE_AIRSHIP
    DEFAULT_STREAMS = {mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0, mavlink.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
                       mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0}

    def _make_builders(self):
        return {mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat_msg,
                mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status_msg,
                mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
                    lambda: self._position_msg(self.world.scenario.airship_xyz)}


class GerGateway(Station):
    """One system for the whole GER network (J may exceed the usable system ids)."""

    NAME = "ger-gateway"
    MAV_TYPE = mavlink.MAV_TYPE_GROUND_ROVER
    DEFAULT_STREAMS = {mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0, mavlink.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
                       mavlink.MAVLINK_MSG_ID_RESCUE_SLOT_STATUS: 2.0,
                       mavlink.MAVLINK_MSG_ID_RESCUE_GER_STATUS: 0.5,
                       mavlink.MAVLINK_MSG_ID_RESCUE_SUBAREA: 0.5,
                       mavlink.MAVLINK_MSG_ID_RESCUE_OBSTACLE: 0.2}

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self._last_slot = None

    def _make_builders(self):
        w = self.world
        return {mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat_msg,
                mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status_msg,
                mavlink.MAVLINK_MSG_ID_RESCUE_SLOT_STATUS: lambda: w.slot_status_msg(self._mav, self._time_boot_ms()),
                mavlink.MAVLINK_MSG_ID_RESCUE_GER_STATUS: lambda: w.ger_status_msgs(self._mav, self._time_boot_ms()),
                mavlink.MAVLINK_MSG_ID_RESCUE_SUBAREA: lambda: w.subarea_msgs(self._mav),
                mavlink.MAVLINK_MSG_ID_RESCUE_OBSTACLE: lambda: w.obstacle_msgs(self._mav)}

    def _urgent_streams(self, now: float) -> None:
        slot = self.world.world.slot
        if slot != self._last_slot:  # a new slot: its availability and visits go out at once
            self._last_slot = slot
            for mid in (mavlink.MAVLINK_MSG_ID_RESCUE_SLOT_STATUS, mavlink.MAVLINK_MSG_ID_RESCUE_GER_STATUS,
                        mavlink.MAVLINK_MSG_ID_RESCUE_SUBAREA):
                self._streams[mid][1] = now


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


@dataclass
class _Leg:
    """The horizontal track a UAV flew since the previous slot ended."""

    points: list = field(default_factory=list)

    def add(self, xy) -> None:
        p = (float(xy[0]), float(xy[1]))
        if not self.points or p != self.points[-1]:
            self.points.append(p)


class MissionWorld:
    """The slot-level world behind the SITL's systems; stepped by the fleet's physics thread."""

    def __init__(self, scenario: Scenario, seed: int, geodesy, clock, *, base_port: int,
                 api_host: str = "127.0.0.1", gcs=None, bind_host: str = "0.0.0.0",
                 failures: Optional[dict[int, int]] = None, signing_key: Optional[bytes] = None):
        self.scenario = scenario
        self.seed = seed
        self.geodesy = geodesy
        self.clock = clock
        self.world = World(scenario, 1, seed)
        self.failures = dict(failures or {})  # uav index -> slot at which it stops answering
        self.vehicles: list = []
        self.lock = threading.RLock()
        self.tasks: dict[int, Task] = {}  # uav index -> this slot's task
        self._first_command_wall: Optional[float] = None
        self._running = False
        self._legs: list[_Leg] = []
        self.results_sent = 0
        self._last_result: dict[int, tuple] = {}  # uav index -> (task_id, its result frame)
        self.airship = Airship(AIRSHIP_SYSID, clock=clock, world=self, bind_host=bind_host, signing_key=signing_key,
                               targets=[(api_host, base_port + AIRSHIP_PORT_OFFSET), gcs])
        self.gateway = GerGateway(GATEWAY_SYSID, clock=clock, world=self, bind_host=bind_host, signing_key=signing_key,
                                  targets=[(api_host, base_port + GATEWAY_PORT_OFFSET), gcs])
        self.nodes = [self.airship, self.gateway]
        from .scene import BulletScene

        self.scene = BulletScene(self.world)  # pybullet DIRECT: the solids, GERs, airship and UAVs

    def attach(self, vehicles: list) -> None:
        """Bind the fleet's UAVs (index u = sysid − 1) to this world."""
        self.vehicles = vehicles
        self._legs = [_Leg() for _ in vehicles]
        for v in vehicles:
            v.mission_world = self
        self._apply_failures()

    # -- streams ------------------------------------------------------------------------
    @property
    def episode_done(self) -> bool:
        return self.world.done

    def slot_status_msg(self, mav, t_ms: int):
        w = self.world
        state = (mavlink.RESCUE_SLOT_EPISODE_DONE if w.done else
                 mavlink.RESCUE_SLOT_RUNNING if self._running else mavlink.RESCUE_SLOT_WAITING)
        return mav.rescue_slot_status_encode(t_ms, w.slot, self.scenario.episode.slots, state,
                                             digest64(self.scenario.digest()), self.seed & 0xFFFFFFFF)

    def ger_status_msgs(self, mav, t_ms: int) -> list:
        w = self.world
        with self.lock:
            avail = w.ger_available_hz[0].copy()
            slot = w.slot
        out = []
        j_count = self.scenario.ger.count
        for j in range(j_count):
            x, y = w.ger_xy[0, j]
            lat, lon, _ = self.geodesy.to_geodetic(x, y, 0.0)
            out.append(mav.rescue_ger_status_encode(
                t_ms, slot, j, j_count, int(w.ger_cell[j]), float(x), float(y),
                int(round(lat * 1e7)), int(round(lon * 1e7)), float(avail[j]), float(w.ger_fmax[0, j])))
        return out

    def subarea_msgs(self, mav) -> list:
        w = self.world
        b_count = w.grid.count
        with self.lock:
            visited = w.visited[0].copy()
        return [mav.rescue_subarea_encode(b, b_count, float(w.data_bits[0, b]), float(w.intensity[0, b]),
                                          int(visited[b])) for b in range(b_count)]

    def obstacle_msgs(self, mav) -> list:
        w = self.world
        z_count = self.scenario.obstacles.count
        return [mav.rescue_obstacle_encode(z, z_count, float(w.obstacle_xy[0, z, 0]), float(w.obstacle_xy[0, z, 1]),
                                           float(w.obstacle_radius[0, z]), float(w.obstacle_height[0, z]))
                for z in range(z_count)]

    def energy_used_wh(self, u: int) -> float:
        return float(self.world.energy_used_wh[0, u])

    def uav_state_msg(self, vehicle):
        u = vehicle.sysid - 1
        w = self.world
        used = self.energy_used_wh(u)
        return vehicle._mav.rescue_uav_state_encode(
            w.slot, float(vehicle.pos[0]), float(vehicle.pos[1]), float(w.tx_power[0, u]),
            float(w.bandwidth[0, u]), used, max(self.scenario.uav.battery_wh - used, 0.0))

    def battery_fraction(self, u: int) -> float:
        cap = self.scenario.uav.battery_wh
        return max(0.0, 1.0 - self.energy_used_wh(u) / cap)

    # -- commands -----------------------------------------------------------------------
    def offload(self, vehicle, msg, addr) -> None:
        """RESCUE_OFFLOAD_COMMAND from the I/O thread of UAV `vehicle`."""
        u = vehicle.sysid - 1
        w = self.world
        k_max = w.k_max
        with self.lock:
            # a repeated command (the controller re-sends until it has a result): one task, one result
            last = self._last_result.get(u)
            if last is not None and last[0] == msg.task_id:
                vehicle._send(last[1], addr)
                return
            if u in self.tasks and self.tasks[u].task_id == msg.task_id:
                return
            ok = (not w.done and msg.slot == w.slot and not self._running and u not in self.tasks
                  and 0 <= msg.subarea < w.grid.count and 0 <= msg.candidate <= k_max
                  and np.isfinite(msg.local_share) and 0.0 <= msg.local_share <= 1.0)
            if ok and msg.candidate < k_max:
                ok = w.cell_gers[msg.subarea, msg.candidate] >= 0
            if not ok:
                vehicle._send(vehicle._mav.rescue_offload_result_encode(
                    msg.task_id, msg.slot, mavlink.RESCUE_RESULT_REJECTED, LOCAL, -1, 0, msg.local_share,
                    *([0.0] * 9)), addr)
                return
            self.tasks[u] = Task(u, msg.task_id, msg.slot, msg.subarea, msg.candidate,
                                 float(msg.local_share), addr)
            if self._first_command_wall is None:
                self._first_command_wall = time.monotonic()

    # -- physics ------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """One physics step (sim seconds), after the vehicles moved."""
        with self.lock:
            for u, v in enumerate(self.vehicles):
                self._legs[u].add(v.pos)
            if not self._running and self.tasks:
                answering = [u for u, v in enumerate(self.vehicles) if not (v.silent or v._silence_pending)]
                waited = time.monotonic() - (self._first_command_wall or time.monotonic())
                if all(u in self.tasks for u in answering) or waited > SLOT_GRACE_S:
                    self._start_slot()  # at the end of this step: tasks run from the next one
                    return
            if self._running:
                self._advance_tasks(dt)

    def _start_slot(self) -> None:
        scn, w = self.scenario, self.world
        uav = scn.uav
        k_max = w.k_max
        now = self.clock.time
        for t in self.tasks.values():
            if t.candidate < k_max:
                t.ger = int(w.cell_gers[t.area, t.candidate])
                t.fallback = w.ger_available_hz[0, t.ger] <= 0.0
            t.airship = t.candidate >= k_max or t.fallback
        users = sum(1 for t in self.tasks.values() if t.airship and t.share < 1.0)
        n_g = max(users, 1)
        for t in self.tasks.values():
            data = float(w.data_bits[0, t.area])
            intensity = float(w.intensity[0, t.area])
            t.remote_hz = scn.airship.compute_hz / n_g if t.airship else float(w.ger_available_hz[0, t.ger])
            t.start = now
            t.t_local = float(latency.local_time(t.share, data, intensity, uav.compute_hz))
            t.bits_left = (1.0 - t.share) * data
            t.t_comp = float(latency.remote_compute_time(t.share, data, intensity, t.remote_hz)) \
                if t.share < 1.0 else 0.0
            if t.share >= 1.0:
                t.t_tran = 0.0
            t.n_g = n_g
            t.e_prop, t.e_dete = self._leg_energy(t.uav)
        self._view = w.view()
        self._running = True

    def _leg_energy(self, u: int) -> tuple[float, float]:
        """E^prop (S18) and E^dete (S19) of the leg flown since the previous slot ended."""
        scn, w = self.scenario, self.world
        pts = np.asarray(self._legs[u].points or [self.vehicles[u].pos[:2]], dtype=float)
        if len(pts) == 1:
            pts = np.vstack([pts, pts])
        cum = geometry.path_lengths(pts)
        distance = float(cum[-1])
        speed = distance / scn.episode.slot_s
        m = scn.uav.detection_segments
        s = (np.arange(1, m + 1) - 0.5) / m * distance
        centres = geometry.point_at(pts, cum, s)
        e_dete = float(energy.detection_energy(scn.uav.detection_j_per_m, centres, w.obstacle_xy[0],
                                               scn.uav.sensing_radius_m))
        return float(energy.propulsion_energy(scn.uav.propulsion_coeff, speed)), e_dete

    def _rate(self, t: Task) -> float:
        """S3–S9 at the UAV's live position, with this slot's draws for its candidate."""
        scn, w = self.scenario, self.world
        v = self.vehicles[t.uav]
        tx = np.array([[[[v.pos[0], v.pos[1], max(v.pos[2], 0.0)]]]])
        if t.airship:
            rx = np.asarray(scn.airship_xyz, dtype=float)[None, None, None]
        else:
            gx, gy = w.ger_xy[0, t.ger]
            rx = np.array([[[[gx, gy, scn.ger.height_m]]]])
        d = w.realised_draws()
        idx = np.array([[[t.candidate]]])
        draws = ChannelDraws(*(a[:, t.uav:t.uav + 1] for a in
                               (d.fading_los, d.fading_nlos, d.shadow_los_db, d.shadow_nlos_db))).gather(idx)
        los = None
        if scn.channel.los == "geometric":  # ray casts in the pybullet scene (§4 geometric LoS)
            los = self.scene.line_of_sight(tx.reshape(1, 3), np.broadcast_to(rx, tx.shape).reshape(1, 3))
        gain = link_gain(self._view, tx, rx, draws, always_los=np.array([[[t.airship]]]), los=los)
        bw = scn.airship.bandwidth_hz / t.n_g if t.airship else float(w.bandwidth[0, t.uav])
        return float(channel.rate(bw, float(w.tx_power[0, t.uav]), gain[0, 0, 0],
                                  channel.dbm_to_w(scn.channel.noise_dbm)))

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
                t.latency = float(latency.completion_time(
                    t.t_local, latency.remote_time(t.t_tran, t.t_comp), self.scenario.episode.latency_mode))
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
        v = self.vehicles[t.uav]
        msg = v._mav.rescue_offload_result_encode(
            t.task_id, t.slot, mavlink.RESCUE_RESULT_LATE if late else mavlink.RESCUE_RESULT_OK, served,
            t.ger if served == GER else -1, int(t.fallback and offloads), t.share, rate,
            t.t_local, t.t_tran, t.t_comp, t.latency, e_tran, e_comp, t.e_prop, t.e_dete)
        v._queue(msg, t.reply_to)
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
        end_xy = np.array([[v.pos[0], v.pos[1]] for v in self.vehicles])[None]
        self.world.commit(areas, end_xy, energy_wh)
        # the scene's UAV bodies follow slot by slot (they never block a ray: only solids do)
        self.scene.set_uav_positions(np.array([v.pos for v in self.vehicles]))
        for u, v in enumerate(self.vehicles):
            v.battery = self.battery_fraction(u)
            self._legs[u] = _Leg()
            self._legs[u].add(v.pos)
        self.tasks = {}
        self._first_command_wall = None
        self._running = False
        self._apply_failures()

    def _apply_failures(self) -> None:
        for u, slot in self.failures.items():
            v = self.vehicles[u] if 0 <= u < len(self.vehicles) else None
            if v is not None and self.world.slot >= slot and not (v.silent or v._silence_pending):
                log.warning("uav%d: fault injected at slot %d: it stops answering", u, self.world.slot)
                v.go_silent()
