"""The builtin autopilot against PX4 v1.16: the same client scripts against both, their answers compared.

`autopilot` gives, for `builtin` and for `px4`, one UAV's API link: the UDP port it sends to (the
client binds it, as MAVSDK's `udpin://` does) and its system id. The builtin is a one-UAV `Fleet` in
process; PX4 is one SIH instance (instance 5, system 6, so that it keeps clear of a run's instances
0 … U − 1) at speed factor 10, started once per module. Scripts:

* pymavlink, what QGroundControl asks on connect: HEARTBEAT identity, AUTOPILOT_VERSION
  capabilities, PARAM_REQUEST_LIST, HOME_POSITION, EXTENDED_SYS_STATE, SYS_STATUS sensor bits, and
  the mission protocol's edge cases (an empty list, a count of 0, CLEAR_ALL, a request past the end);
* MAVSDK: discovery, health, home, a mission round trip, arm, take-off, mission progress, RTL, land.

The table of docs/mavlink.md (behaviour | PX4 | builtin) is what these assert. MAVProxy's
commands are not in this suite yet (docs/mavlink.md says which differences are known).
"""

from __future__ import annotations

import asyncio
import math
import socket
import time

import pytest

from mavlink_bridge.dialect import rescue as mavlink
from ports import free_port_block
from px4_build import px4_build

pytestmark = [pytest.mark.interop, pytest.mark.slow]

PX4_INSTANCE = 5
PX4_SPEED = 10.0  # one instance holds 10× on 2 cores (../shared/px4-sitl/README.md)
BUILTIN_SPEED = 10.0
HOME = (47.397742, 8.545594, 489.0)  # PX4's default SIH home, for both


@pytest.fixture(scope="module", params=["builtin", "px4"])
def autopilot(request):
    """(kind, port the autopilot sends its API link to, its system id)."""
    if request.param == "builtin":
        from sitl.fleet import Fleet

        base = free_port_block(1)
        fleet = Fleet(1, base_port=base, speedup=BUILTIN_SPEED, gcs=None, origin=HOME)
        fleet.start()
        yield "builtin", base, 1
        fleet.stop()
        return
    from mavlink_bridge.contract import PX4_OFFBOARD_REMOTE
    from sitl.px4 import Px4Error, Px4Sitl

    build = px4_build()
    sitl = Px4Sitl(build, [HOME], speed=PX4_SPEED, first_instance=PX4_INSTANCE)
    try:
        sitl.start()
    except Px4Error as exc:
        pytest.skip(f"PX4 SITL instance {PX4_INSTANCE} cannot start here: {exc}")
    try:
        yield "px4", PX4_OFFBOARD_REMOTE + PX4_INSTANCE, PX4_INSTANCE + 1
    finally:
        sitl.stop()


class Gcs:
    """A pymavlink ground station (system 255) bound where the autopilot sends."""

    def __init__(self, port: int, sysid: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.mav.robust_parsing = True
        self.target = sysid
        self.peer = None

    def close(self):
        self.sock.close()

    def recv(self, want, timeout: float = 10.0):
        """Messages until want(msg) holds for one (returned), or None after `timeout` wall seconds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA" or m.get_srcSystem() != self.target or m.get_srcComponent() != 1:
                    continue
                self.peer = addr
                if want(m):
                    return m
        return None

    def send(self, msg):
        assert self.peer is not None
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def request(self, msg_id: int, t: str, timeout: float = 10.0):
        for _ in range(3):
            self.send(self.mav.command_long_encode(self.target, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, msg_id,
                                                   0, 0, 0, 0, 0, 0))
            m = self.recv(lambda m: m.get_type() == t, timeout / 3)
            if m is not None:
                return m
        return None


@pytest.fixture
def gcs(autopilot):
    kind, port, sysid = autopilot
    g = Gcs(port, sysid)
    g.kind = kind
    assert g.recv(lambda m: m.get_type() == "HEARTBEAT", 30.0) is not None
    yield g
    g.close()


# --------------------------------------------------------------------------- what QGC asks on connect
def test_heartbeat_says_px4_quadrotor(gcs):
    hb = gcs.recv(lambda m: m.get_type() == "HEARTBEAT")
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_autopilot_version_capabilities(gcs):
    v = gcs.request(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION")
    assert v is not None
    need = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
    assert v.capabilities & need == need


def test_param_request_list_gives_every_parameter_once_with_its_count(gcs):
    gcs.send(gcs.mav.param_request_list_encode(gcs.target, 1))
    seen, count = {}, None
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and (count is None or len(seen) < count):
        m = gcs.recv(lambda m: m.get_type() == "PARAM_VALUE", 2.0)
        if m is None:
            break
        count = m.param_count
        seen[m.param_index] = m.param_id
    assert count and len(seen) >= 0.95 * count  # UDP: a few may be lost, QGC asks for those again
    names = set(seen.values())
    assert {"MIS_TAKEOFF_ALT", "MPC_XY_CRUISE"} <= names


def test_home_position_is_the_home(gcs):
    h = gcs.request(mavlink.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION", 20.0)
    assert h is not None
    assert abs(h.latitude * 1e-7 - HOME[0]) < 1e-4 and abs(h.longitude * 1e-7 - HOME[1]) < 1e-4


def test_extended_sys_state_on_the_ground(gcs):
    m = gcs.recv(lambda m: m.get_type() == "EXTENDED_SYS_STATE", 20.0)
    assert m is not None and m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_sys_status_reports_gps_gyro_accel_present_enabled_healthy(gcs):
    m = gcs.recv(lambda m: m.get_type() == "SYS_STATUS", 20.0)
    bits = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS)
    assert m is not None
    for field in (m.onboard_control_sensors_present, m.onboard_control_sensors_enabled,
                  m.onboard_control_sensors_health):
        assert field & bits == bits, hex(field)


def test_mission_protocol_edge_cases(gcs):
    t = gcs.target
    gcs.send(gcs.mav.mission_clear_all_encode(t, 1, mavlink.MAV_MISSION_TYPE_MISSION))
    ack = gcs.recv(lambda m: m.get_type() == "MISSION_ACK")
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
    gcs.send(gcs.mav.mission_request_list_encode(t, 1, mavlink.MAV_MISSION_TYPE_MISSION))
    count = gcs.recv(lambda m: m.get_type() == "MISSION_COUNT")
    assert count is not None and count.count == 0
    gcs.send(gcs.mav.mission_count_encode(t, 1, 0, mavlink.MAV_MISSION_TYPE_MISSION))  # upload nothing
    ack = gcs.recv(lambda m: m.get_type() == "MISSION_ACK")
    # a known difference (docs/mavlink.md): PX4 v1.16 answers an upload of 0 items with MAV_MISSION_ERROR,
    # the builtin accepts it as an empty mission; clients clear with MISSION_CLEAR_ALL, which both accept
    want = {"px4": mavlink.MAV_MISSION_ERROR, "builtin": mavlink.MAV_MISSION_ACCEPTED}[gcs.kind]
    assert ack is not None and ack.type == want
    gcs.send(gcs.mav.mission_request_int_encode(t, 1, 3, mavlink.MAV_MISSION_TYPE_MISSION))  # past the end
    ans = gcs.recv(lambda m: m.get_type() in ("MISSION_ACK", "MISSION_ITEM_INT"), 3.0)
    assert ans is None or (ans.get_type() == "MISSION_ACK" and ans.type != mavlink.MAV_MISSION_ACCEPTED)


# --------------------------------------------------------------------------- MAVSDK
async def _first(gen, pred=lambda v: True, timeout: float = 60.0):
    async def run():
        async for v in gen:
            if pred(v):
                return v
    return await asyncio.wait_for(run(), timeout)


async def _mavsdk_flight(port: int, out: dict) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    out["steps"] = []
    step = out["steps"].append
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=30.0)
        assert system is not None, "no autopilot discovered"
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionRawAsync(system)
        step("discovered")
        await _first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok)
        step("healthy")
        home = await _first(tel.subscribe_home())
        out["home"] = (home.latitude_deg, home.longitude_deg)
        lat0, lon0 = home.latitude_deg, home.longitude_deg
        dlat, dlon = 40.0 / 111_320.0, 40.0 / (111_320.0 * math.cos(math.radians(lat0)))
        wps = [(lat0 + dlat, lon0), (lat0 + dlat, lon0 + dlon)]
        items = [MissionItem(i, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT,
                             1 if i == 0 else 0, 1, 0.0, 1.0, 0.0, float("nan"), int(la * 1e7), int(lo * 1e7),
                             10.0, 0) for i, (la, lo) in enumerate(wps)]
        for attempt in range(5):  # PX4 may still close another client's transfer (its timeouts are simulated)
            try:
                await mis.upload_mission(items)
                break
            except Exception:
                if attempt == 4:
                    raise
                await asyncio.sleep(1.0)
        step("uploaded")
        back = await mis.download_mission()
        out["round_trip"] = [(b.x, b.y, round(b.z, 2), b.command) for b in back] == \
            [(a.x, a.y, a.z, a.command) for a in items]
        await act.set_takeoff_altitude(10.0)
        await act.arm()
        await act.takeoff()
        step("taking off")
        await _first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 8.0)
        step("at 10 m")
        await mis.start_mission()
        prog = await _first(mis.subscribe_mission_progress(), lambda p: p.total == 2 and p.current == 2, 120.0)
        out["progress"] = (prog.current, prog.total)
        step("mission flown")
        await act.return_to_launch()
        def over_home(p) -> bool:
            dn = (p.latitude_deg - lat0) * 111_320.0
            de = (p.longitude_deg - lon0) * 111_320.0 * math.cos(math.radians(lat0))
            return math.hypot(dn, de) < 3.0

        await _first(tel.subscribe_position(), over_home, 120.0)
        out["rtl"] = True
        step("returning")
        await act.land()
        await _first(tel.subscribe_landed_state(), lambda s: getattr(s, "name", "") == "ON_GROUND", 120.0)
        out["landed"] = True
    return out


def test_mavsdk_discovers_flies_a_mission_returns_and_lands(autopilot):
    kind, port, _ = autopilot
    out = {}
    try:
        asyncio.run(_mavsdk_flight(port, out))
    except (asyncio.TimeoutError, TimeoutError):
        pytest.fail(f"{kind}: timed out after the steps {out['steps']}")
    assert abs(out["home"][0] - HOME[0]) < 1e-4 and abs(out["home"][1] - HOME[1]) < 1e-4
    assert out["round_trip"], kind
    assert out["progress"] == (2, 2)
    assert out["rtl"] and out["landed"]
