"""SITL performance figures for `rescue-ctl bench`: real-time factor and MAVLink frames handled per vehicle.

* **Real-time factor** at U = 10, J = 300: the `large` scenario's fleet with
  its GER gateway and airship, every system streaming its telemetry and one
  client connected (a UDP socket that receives and parses everything the
  systems send and keeps them streaming with its heartbeat). The fleet is run
  at a speed-up far above what it can reach and the simulated time it covers
  per wall second is measured. The anchor is cited, not measured: PyFlyt and
  gym-pybullet-drones reach about 1.6–2.3× real time with 10 drones on this
  class of machine (full rigid-body models; ours is kinematic by design), so
  the ratio is against 2.3×.
* **MAVLink frames handled per second per vehicle**: a vehicle's whole receive
  path (`MavNode.on_datagram`: per-peer parser, statistics, dispatch and the
  handler) on a stream of GCS heartbeats and parameter reads, against a bare
  pymavlink `parse_buffer` of the same datagrams, measured in the same run.
"""

from __future__ import annotations

import select
import socket
import threading
import time

import numpy as np

from mavlink_bridge.dialect import rescue as mavlink

CITED_RTF_ANCHOR = 2.3  # PyFlyt / gym-pybullet-drones, 10 drones


def real_time_factor(seconds: float = 3.0, preset: str = "large") -> dict:
    from sitl.model import scenario as scenario_mod
    from sitl.model.world import uav_start_positions

    from .fleet import Fleet

    scn = scenario_mod.load(preset)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.setblocking(False)
    port = client.getsockname()[1]
    # every system sends to the client (as to a GCS); the API ports go nowhere
    fleet = Fleet(
        scn.uav.count,
        speedup=1e6,
        base_port=_unused_base(scn.uav.count),
        gcs=("127.0.0.1", port),
        homes=[tuple(p) for p in uav_start_positions(scn)],
        scenario=scn,
        seed=0,
    )
    received = {"frames": 0}
    stop = threading.Event()

    def listen():
        parser = mavlink.MAVLink(None, 255, 190)
        parser.robust_parsing = True
        hb = mavlink.MAVLink(None, 255, 190)
        beat = hb.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(hb)
        next_beat = 0.0
        while not stop.is_set():
            if time.monotonic() > next_beat:
                for node in fleet.nodes:
                    if node.local_address:
                        client.sendto(beat, ("127.0.0.1", node.local_address[1]))
                next_beat = time.monotonic() + 1.0
            r, _, _ = select.select([client], [], [], 0.05)
            while r:
                try:
                    data, _ = client.recvfrom(65535)
                except BlockingIOError:
                    break
                received["frames"] += len(parser.parse_buffer(data) or [])

    with fleet:
        t = threading.Thread(target=listen, daemon=True)
        t.start()
        _fly_everyone(fleet, client, scn)
        time.sleep(0.5)
        sim0, wall0 = fleet.clock.time, time.monotonic()
        frames0 = received["frames"]
        time.sleep(seconds)
        sim1, wall1 = fleet.clock.time, time.monotonic()
        frames = received["frames"] - frames0
        flying = sum(v.in_air and float(np.hypot(*v.vel[:2])) > 1.0 for v in fleet.vehicles)
        stop.set()
        t.join(1.0)
    client.close()
    rtf = (sim1 - sim0) / (wall1 - wall0)
    return {
        "name": f"SITL real-time factor ({preset}: U={scn.uav.count}, J={scn.ger.count}, one client)",
        "value": rtf,
        "unit": "× real time",
        "anchor": CITED_RTF_ANCHOR,
        "anchor_note": "cited: PyFlyt / gym-pybullet-drones, 10 drones",
        "ratio": rtf / CITED_RTF_ANCHOR,
        "target": "≥ 100× real time",
        "client_frames_per_s": frames / (wall1 - wall0),
        "uavs_flying": int(flying),
    }


def _fly_everyone(fleet, client, scn) -> None:
    """Over MAVLink: arm, take off and send every UAV across the zone (DO_REPOSITION at 2 m/s, so
    that they are still flying when the measurement ends); waits until all are in the air."""
    from .vehicle import FORCE_MAGIC

    mav = mavlink.MAVLink(None, 255, 190)
    far = fleet.geodesy.to_geodetic(scn.zone.width_m / 2, scn.zone.height_m, 0.0)
    deadline = time.monotonic() + 10.0
    while not all(v.in_air for v in fleet.vehicles) and time.monotonic() < deadline:
        for v in fleet.vehicles:
            if v.local_address is None:
                continue
            to = ("127.0.0.1", v.local_address[1])
            cmds = [
                (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1, FORCE_MAGIC, 0, 0, 0, 0, 0]),
                (mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, float("nan"), float("nan"), float("nan"), scn.uav.altitude_m]),
            ]
            for cmd, prm in cmds:
                client.sendto(mav.command_long_encode(v.sysid, 1, cmd, 0, *prm).pack(mav), to)
        time.sleep(0.2)
    for v in fleet.vehicles:
        to = ("127.0.0.1", v.local_address[1])
        client.sendto(
            mav.command_int_encode(
                v.sysid,
                1,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                mavlink.MAV_CMD_DO_REPOSITION,
                0,
                0,
                2.0,
                0,
                0,
                float("nan"),
                int(far[0] * 1e7),
                int(far[1] * 1e7),
                scn.uav.altitude_m,
            ).pack(mav),
            to,
        )
    time.sleep(0.3)


def frame_rate(seconds: float = 2.0) -> dict:
    """Frames per second through a vehicle's receive path vs a bare pymavlink parse."""
    from .clock import SimClock
    from .vehicle import Vehicle

    gcs = mavlink.MAVLink(None, 255, 190)
    frames = []
    for k in range(2000):
        if k % 2:
            m = gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        else:
            m = gcs.param_request_read_encode(1, 1, b"MPC_XY_CRUISE", -1)
        frames.append(m.pack(gcs))
    v = Vehicle(1, clock=SimClock(1.0))
    v.sock = _Discard()  # replies are packed and "sent" to a sink: the whole path runs
    addr = ("127.0.0.1", 9)

    def vehicle_pass() -> int:
        for f in frames:
            v.on_datagram(f, addr)
        return len(frames)

    def bare_pass() -> int:
        p = mavlink.MAVLink(None, 1, 1)
        p.robust_parsing = True
        for f in frames:
            p.parse_buffer(f)
        return len(frames)

    best = {"vehicle": 0.0, "bare": 0.0}
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:  # interleaved, best of many: robust to a noisy machine
        for name, fn in (("vehicle", vehicle_pass), ("bare", bare_pass)):
            t0 = time.perf_counter()
            n = fn()
            best[name] = max(best[name], n / (time.perf_counter() - t0))
    v.sock = None
    return {
        "name": "MAVLink frames handled per vehicle (receive path incl. replies)",
        "value": best["vehicle"],
        "unit": "frames/s",
        "anchor": best["bare"],
        "ratio": best["vehicle"] / best["bare"],
        "target": "report (anchor: bare pymavlink parse)",
    }


class _Discard:
    def sendto(self, data, addr) -> int:
        return len(data)


def _unused_base(count: int) -> int:
    """A base port whose API ports nobody listens on (datagrams to them are dropped)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return max(1034, min(port, 65535 - count))
