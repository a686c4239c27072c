"""Telemetry → `WorldView`: what the live controller knows, from decoded MAVLink messages.

The relay thread feeds every decoded message to `Telemetry.on_message`
(RESCUE_UAV_STATE, RESCUE_GER_STATUS, RESCUE_SUBAREA, RESCUE_OBSTACLE,
RESCUE_SLOT_STATUS, the standard position and mission messages, offload
results). Once a slot's telemetry is complete (`ready`), `view` builds the
same `WorldView` that training uses (one world, W = 1).

Each message counts from the component that serves it: a UAV's flight (position, landed state,
arming and mode, mission progress) from its autopilot (component 1), its slot state and offload
results from its rescue payload (`PAYLOAD_COMPID`), the GER network's and the slot's state from the
gateway's own component, and only on the link of that system. An offload result counts only if it
answers a command the controller sent (`expect`): the same task id, from that UAV's payload
component, for that slot, with a finite non-negative latency and energies; any other is dropped and
counted (`on_reject`).
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from mavlink_bridge.contract import AUTOPILOT_COMPID, GATEWAY_SYSID, PAYLOAD_COMPID, px4_decode_custom_mode
from mavlink_bridge.dialect import rescue as mavlink
from mavlink_bridge.foxglove_scene import VehicleView
from mavlink_bridge.relay import Link
from sitl.model.scenario import Scenario
from sitl.model.view import WorldView
from sitl.model.world import cell_layout

FLEET_EVERY_MS = 1000
"""The 3D fleet scene is written at most once per this much simulated time (and at events)."""


@dataclass
class UavTelemetry:
    lat: float = math.nan
    lon: float = math.nan
    clock: Optional[tuple] = None
    """(wall, time_boot_ms) of its autopilot's first GLOBAL_POSITION_INT, then of its latest."""
    rel_alt: float = math.nan
    amsl: float = math.nan
    xy: Optional[tuple] = None
    state_slot: int = -1
    battery_wh: float = math.nan
    tx_power_w: float = math.nan
    bandwidth_hz: float = math.nan
    landed_state: int = 0
    armed: bool = False
    reached: int = -1
    mission_complete: bool = False
    positions: int = 0  # GLOBAL_POSITION_INT frames received
    climb_rate: float = math.nan  # m/s up, from GLOBAL_POSITION_INT.vz
    mode: tuple = (0, 0)  # PX4 (main, sub) mode of the autopilot's HEARTBEAT
    custom_mode: int = 0  # the HEARTBEAT's custom_mode as sent (ArduPilot's mode number)
    autopilot: int = -1  # the HEARTBEAT's MAV_AUTOPILOT (its family: `controller.live.autopilots`)
    track: list = field(default_factory=list)


class Telemetry:
    """What the controller knows, updated by the relay thread from decoded messages."""

    def __init__(self, scenario: Scenario, recorder):
        self.scenario = scenario
        self.recorder = recorder
        self.lock = threading.Lock()
        self.grid, self.cell_gers, _ = cell_layout(scenario)  # scenario constants, no world drawn
        u = scenario.uav.count
        self.uavs = [UavTelemetry() for _ in range(u)]
        self.gers: dict[int, tuple] = {}
        self.subareas: dict[int, tuple] = {}
        self.obstacles: dict[int, tuple] = {}
        self.slot_status = None
        self.results: dict[int, object] = {}
        self.expected: dict[int, tuple] = {}  # task id -> (UAV index, slot) of the command sent
        self.on_reject = lambda link, reason: None
        self.on_reply = lambda uav, m: None
        """Each command and mission reply of a UAV's autopilot (`mav_protocol.Replies`), from the relay thread."""
        self.sim_ms = 0  # the latest simulated time (time_boot_ms) any system reported
        self.counts = collections.Counter()
        # what the 3D scene shows besides positions: the subarea each UAV serves, and where each
        # UAV's task goes while it transmits (task id, target point), until its result is in
        self.serving: dict[int, tuple] = {}
        self.offloads: dict[int, tuple] = {}
        self._fleet_ms = -FLEET_EVERY_MS

    def on_message(self, link: Link, m) -> None:
        t = m.get_type()
        self.counts[t] += 1
        sysid, comp = m.get_srcSystem(), m.get_srcComponent()
        with self.lock:
            if t in ("GLOBAL_POSITION_INT", "RESCUE_SLOT_STATUS") and comp == AUTOPILOT_COMPID:
                self.sim_ms = max(self.sim_ms, m.time_boot_ms)
            if 1 <= sysid <= len(self.uavs) and link.sysid == sysid:
                if t == "RESCUE_OFFLOAD_RESULT":
                    self._result(link, sysid - 1, m)
                elif comp == PAYLOAD_COMPID:
                    self._payload(sysid - 1, t, m)
                elif comp == AUTOPILOT_COMPID:
                    self._uav(sysid - 1, t, m)
            elif sysid == GATEWAY_SYSID and link.sysid == sysid and comp == AUTOPILOT_COMPID:
                if t == "RESCUE_GER_STATUS":
                    self.gers[m.ger_id] = (m.slot, m.x, m.y, m.available_hz, m.peak_hz, m.subarea)
                elif t == "RESCUE_SUBAREA":
                    self.subareas[m.subarea] = (m.data_bits, m.intensity, m.visited)
                elif t == "RESCUE_OBSTACLE":
                    self.obstacles[m.obstacle_id] = (m.x, m.y, m.radius, m.height)
                elif t == "RESCUE_SLOT_STATUS":
                    self.slot_status = m
        if t != "BAD_DATA":
            self.recorder.json(
                "/mavlink/decoded",
                {
                    "link": link.name,
                    "direction": "rx",
                    "sysid": sysid,
                    "compid": m.get_srcComponent(),
                    "msg": t,
                    "fields": _fields(m),
                },
            )

    def _payload(self, u: int, t: str, m) -> None:
        """A frame of UAV `u`'s rescue payload: its state for the slot."""
        s = self.uavs[u]
        if t == "RESCUE_UAV_STATE":
            s.xy, s.state_slot = (m.x, m.y), m.slot
            s.battery_wh, s.tx_power_w, s.bandwidth_hz = m.battery_wh, m.tx_power_w, m.bandwidth_hz
            z = s.rel_alt if math.isfinite(s.rel_alt) else 0.0
            if not s.track or math.dist(s.track[-1][:2], s.xy) > 5.0:
                s.track.append((m.x, m.y, z))
            if self.sim_ms - self._fleet_ms >= FLEET_EVERY_MS:
                self._record_fleet()

    def _uav(self, u: int, t: str, m) -> None:
        """A frame of UAV `u`'s autopilot: its flight."""
        s = self.uavs[u]
        if t == "GLOBAL_POSITION_INT":
            wall = time.monotonic()
            s.clock = (s.clock or (wall, m.time_boot_ms))[:2] + (wall, m.time_boot_ms)
            s.lat, s.lon, s.rel_alt, s.amsl = m.lat * 1e-7, m.lon * 1e-7, m.relative_alt * 1e-3, m.alt * 1e-3
            s.positions += 1
            s.climb_rate = -m.vz * 1e-2
            self.recorder.location(f"uav{u}", s.lat, s.lon, m.alt * 1e-3)
        elif t == "EXTENDED_SYS_STATE":
            s.landed_state = m.landed_state
        elif t == "HEARTBEAT":
            s.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            s.mode = px4_decode_custom_mode(m.custom_mode)
            s.custom_mode, s.autopilot = m.custom_mode, m.autopilot
        elif t == "MISSION_ITEM_REACHED":
            s.reached = max(s.reached, m.seq)
        elif t == "MISSION_CURRENT":  # streamed: a lost MISSION_ITEM_REACHED still ends the leg
            if m.mission_state == mavlink.MISSION_STATE_COMPLETE:
                s.mission_complete = True
        elif t in ("COMMAND_ACK", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
            self.on_reply(u, m)

    def autopilot_speeds(self) -> list[float]:
        """Each UAV's autopilot clock (its GLOBAL_POSITION_INT time_boot_ms) in simulated seconds per
        wall second since it was first heard; NaN for one heard once or never. A PX4 or a SITL that
        cannot keep up with the speed-up asked runs slower: this says how much."""
        with self.lock:
            marks = [s.clock for s in self.uavs]
        return [(c[3] - c[1]) / 1000.0 / (c[2] - c[0]) if c is not None and c[2] > c[0] else math.nan for c in marks]

    def record_fleet(self) -> None:
        """Write the fleet's scene and transforms now (slot starts, offloads, landing)."""
        with self.lock:
            self._record_fleet()

    def _record_fleet(self) -> None:
        # Throttled on simulated time, so the scene's rate is the same at any speed-up (bounded
        # by the telemetry's own rate, which is per wall second).
        self._fleet_ms = self.sim_ms
        vehicles = {}
        for u, s in enumerate(self.uavs):
            if s.xy is None:
                continue
            z = s.rel_alt if math.isfinite(s.rel_alt) else 0.0
            offload = self.offloads.get(u)
            target = "" if offload is None else f" → {offload[2]}"
            vehicles[f"uav{u}"] = VehicleView(
                position=(s.xy[0], s.xy[1], z),
                track=s.track,
                area=self.serving.get(u),
                label=f"uav{u}{target}",
                link_to=None if offload is None else offload[1],
            )
        if vehicles:
            self.recorder.fleet(vehicles)

    def serve(self, serving: dict) -> None:
        """The subarea each UAV flying serves this slot ({index: (x0, y0, x1, y1)}), written into the
        scene at once."""
        with self.lock:
            self.serving = serving
            self._record_fleet()

    def landed(self) -> None:
        """The fleet landed: nothing served, nothing in flight, written into the scene at once."""
        with self.lock:
            self.serving, self.offloads = {}, {}
            self._record_fleet()

    def leg_uploading(self, uav: int) -> None:
        """A new leg is being uploaded to UAV index `uav`: no item of it is reached yet."""
        with self.lock:
            self.uavs[uav].reached = -1

    def leg_started(self, uav: int) -> None:
        """The new leg of UAV index `uav` started: frames relayed from here on are about it, and the
        previous leg's completion no longer counts."""
        with self.lock:
            self.uavs[uav].mission_complete = False

    def offloading(self, uav: int, task_id: int, kind: int, ger: int) -> None:
        """UAV index `uav` sent task `task_id` to a GER (`ger`), the airship or none (local), as in
        its RESCUE_OFFLOAD_COMMAND: until its result is in, the scene draws the link."""
        with self.lock:
            g = self.gers.get(ger)
            if kind == mavlink.RESCUE_TARGET_AIRSHIP:
                self.offloads[uav] = (task_id, tuple(map(float, self.scenario.airship_xyz)), "airship")
            elif kind == mavlink.RESCUE_TARGET_GER and g is not None:
                self.offloads[uav] = (
                    task_id,
                    (float(g[1]), float(g[2]), float(self.scenario.ger.height_m)),
                    f"ger{ger}",
                )
            self._record_fleet()

    def expect(self, task_id: int, uav: int, slot: int) -> None:
        """The controller sent task `task_id` to UAV index `uav` in `slot`: its result may come in."""
        with self.lock:
            self.expected[task_id] = (uav, slot)

    def _result(self, link: Link, u: int, m) -> None:
        if self.expected.get(m.task_id) != (u, m.slot) or m.get_srcComponent() != PAYLOAD_COMPID:
            self.on_reject(link, "offload result for no task sent")
        elif not all(math.isfinite(v) and v >= 0.0 for v in (m.latency, m.e_tran, m.e_comp, m.e_prop, m.e_dete)):
            self.on_reject(link, "implausible offload result")
        else:
            self.results.setdefault(m.task_id, m)  # the first answer counts; repeats are copies
            if self.offloads.get(u, (None,))[0] == m.task_id:
                self.offloads.pop(u)
                self._record_fleet()

    def ready(self, slot: int, alive_idx) -> bool:
        """Whether the telemetry of `slot` is complete: the gateway waits for commands, every GER,
        subarea and solid reported, and every UAV in `alive_idx` at this slot."""
        scn = self.scenario
        with self.lock:
            st = self.slot_status
            if st is None or st.slot != slot or st.state != mavlink.RESCUE_SLOT_WAITING:
                return False
            if len(self.gers) < scn.ger.count or any(g[0] != slot for g in self.gers.values()):
                return False
            if len(self.subareas) < self.grid.count or len(self.obstacles) < scn.obstacles.count:
                return False
            return all(self.uavs[i].state_slot == slot for i in alive_idx)

    def view(self, slot: int, visited: np.ndarray) -> WorldView:
        """The `WorldView` of `slot` (W = 1); `visited` (1, B) is the controller's own record."""
        scn = self.scenario
        with self.lock:
            j, b, z = scn.ger.count, self.grid.count, scn.obstacles.count
            gers = [self.gers[k] for k in range(j)]
            subs = [self.subareas[k] for k in range(b)]
            obst = np.array([self.obstacles[k] for k in range(z)], dtype=float).reshape(z, 4)
            uavs = self.uavs
            return WorldView(
                scenario=scn,
                grid=self.grid,
                slot=slot,
                uav_xy=np.array([[u.xy for u in uavs]], dtype=float),
                battery_wh=np.array([[u.battery_wh for u in uavs]]),
                visited=visited.copy(),
                subarea_data_bits=np.array([[s[0] for s in subs]]),
                subarea_intensity=np.array([[s[1] for s in subs]]),
                ger_xy=np.array([[(g[1], g[2]) for g in gers]]).reshape(1, j, 2),
                ger_available_hz=np.array([[g[3] for g in gers]]).reshape(1, j),
                cell_gers=self.cell_gers,
                uav_tx_power_w=np.array([[u.tx_power_w for u in uavs]]),
                uav_bandwidth_hz=np.array([[u.bandwidth_hz for u in uavs]]),
                obstacle_xy=obst[None, :, :2],
                obstacle_radius=obst[None, :, 2],
                obstacle_height=obst[None, :, 3],
            )


def _fields(m) -> dict:
    d = m.to_dict()
    d.pop("mavpackettype", None)
    return {k: _json_value(v) for k, v in d.items()}


def _json_value(v):
    """A field as JSON holds it: bytes and byte arrays (PX4 sends char and uint8 arrays) as hex,
    non-finite floats as null, arrays element by element."""
    if isinstance(v, (bytes, bytearray)):
        return bytes(v).hex()
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (list, tuple)):
        return [_json_value(x) for x in v]
    return v
