"""The SITL UAV over real UDP, against real clients: MAVSDK 4.x (the ctypes
package with its bundled libcmavsdk) and a bare pymavlink client.

Every test starts its own in-process `Fleet` on free UDP ports, stops it in
teardown, and bounds every wait. Speed-up 40: sim time runs 40x wall time while
the protocol I/O answers in wall time.
"""

from __future__ import annotations

import asyncio
import math
import struct
import time

import pytest
from peers import MavPeer
from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.contract import (
    MODE_LOITER,
    PX4_AUTO_MISSION,
    PX4_MAIN_AUTO,
    px4_custom_mode,
    px4_decode_custom_mode,
)
from sitl.fleet import Fleet
from sitl.model.geodesy import DEFAULT_ORIGIN, Geodesy

pytestmark = pytest.mark.interop

SPEEDUP = 40.0
LAT0, LON0, H0 = DEFAULT_ORIGIN


@pytest.fixture
def make_fleet(port_block):
    fleets = []

    def make(count=1, **kw):
        base = port_block(count)
        kw.setdefault("speedup", SPEEDUP)
        kw.setdefault("gcs", None)
        f = Fleet(count, base_port=base, **kw)
        fleets.append(f)
        f.start()
        return f, base

    yield make
    for f in fleets:
        f.stop()


def _dist_m(lat1, lon1, lat2, lon2) -> float:
    dn = (lat2 - lat1) * 111_320.0
    de = (lon2 - lon1) * 111_320.0 * math.cos(math.radians(lat1))
    return math.hypot(dn, de)


def _offset(dn: float, de: float) -> tuple[float, float]:
    lat = LAT0 + dn / 111_320.0
    lon = LON0 + de / (111_320.0 * math.cos(math.radians(LAT0)))
    return lat, lon


# --------------------------------------------------------------------------- MAVSDK
async def _until(get, pred, timeout: float, what: str, period: float = 0.05):
    """Poll the coroutine function `get` until pred(value); return the value."""
    deadline = time.monotonic() + timeout
    value = None
    while True:
        value = await get()
        if pred(value):
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}; last value {value!r}")
        await asyncio.sleep(period)


async def _mavsdk_flight(fleet: Fleet, port: int) -> None:
    from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

    uav = fleet.vehicles[0]
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK found no autopilot"
        assert await system.get_system_id() == 1
        assert await system.autopilot_type() == Autopilot.PX4
        assert await system.vehicle_type() == Vehicle.MULTICOPTER

        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionRawAsync(system)

        # --- telemetry on the ground
        health = await _until(
            tel.health, lambda h: h.is_armable and h.is_home_position_ok and h.is_global_position_ok, 10, "health"
        )
        assert all(vars(health).values()), vars(health)
        assert await _until(tel.health_all_ok, bool, 5, "health_all_ok")
        home = await _until(tel.home, lambda h: h.latitude_deg != 0 and math.isfinite(h.latitude_deg), 10, "home")
        assert _dist_m(LAT0, LON0, home.latitude_deg, home.longitude_deg) < 1.0
        assert home.absolute_altitude_m == pytest.approx(H0, abs=0.5)
        pos = await _until(tel.position, lambda p: p.latitude_deg != 0 and math.isfinite(p.latitude_deg), 5, "position")
        assert _dist_m(LAT0, LON0, pos.latitude_deg, pos.longitude_deg) < 50.0
        assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.2)
        bat = await _until(tel.battery, lambda b: b.remaining_percent > 0, 5, "battery")
        assert bat.remaining_percent > 90 and 12.0 < bat.voltage_v < 17.5
        assert await tel.in_air() is False
        assert await tel.landed_state() == LandedState.ON_GROUND
        assert await tel.armed() is False
        assert await _until(tel.flight_mode, lambda m: m == FlightMode.HOLD, 5, "HOLD at boot") == FlightMode.HOLD

        # --- a parameter through MAVSDK (PX4: MIS_TAKEOFF_ALT)
        await act.set_takeoff_altitude(5.0)
        assert await act.get_takeoff_altitude() == pytest.approx(5.0)
        assert uav.param("MIS_TAKEOFF_ALT") == pytest.approx(5.0)

        # --- upload a 4-waypoint mission (relative altitude 15 m, a 40 m square)
        corners = [(40.0, 0.0), (40.0, 40.0), (0.0, 40.0), (0.0, 0.0)]
        items = []
        for i, (dn, de) in enumerate(corners):
            lat, lon = _offset(dn, de)
            items.append(
                MissionItem(
                    seq=i,
                    frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    command=mavlink.MAV_CMD_NAV_WAYPOINT,
                    current=1 if i == 0 else 0,
                    autocontinue=1,
                    param1=0.0,
                    param2=1.0,
                    param3=0.0,
                    param4=float("nan"),
                    x=int(round(lat * 1e7)),
                    y=int(round(lon * 1e7)),
                    z=15.0,
                    mission_type=0,
                )
            )
        await asyncio.wait_for(mis.upload_mission(items), 10)
        assert len(uav.missions[0]) == 4

        # --- arm, take off
        await asyncio.wait_for(act.arm(), 5)
        assert await _until(tel.armed, bool, 5, "armed")
        await asyncio.wait_for(act.takeoff(), 5)
        await _until(tel.in_air, bool, 5, "in_air after takeoff")
        pos = await _until(tel.position, lambda p: p.relative_altitude_m > 4.5, 10, "take-off altitude 5 m")
        await _until(tel.flight_mode, lambda m: m == FlightMode.HOLD, 5, "HOLD after take-off")

        # --- fly the mission, watching progress
        seen_modes = set()
        await asyncio.wait_for(mis.start_mission(), 5)

        async def progress():
            seen_modes.add(await tel.flight_mode())
            return await mis.mission_progress()

        p = await _until(progress, lambda p: p.total == 4 and p.current == 4, 20, "mission progress 4/4")
        assert (p.current, p.total) == (4, 4)
        assert FlightMode.MISSION in seen_modes, seen_modes
        assert await asyncio.wait_for(mis.is_mission_finished(), 5) is True
        # it holds at the last waypoint (telemetry lags the 40x-fast vehicle by a few frames)
        lat, lon = _offset(*corners[-1])
        await _until(
            tel.position,
            lambda p: (
                _dist_m(lat, lon, p.latitude_deg, p.longitude_deg) < 1.0 and abs(p.relative_altitude_m - 15.0) < 0.5
            ),
            5,
            "holding at the last waypoint",
        )

        # --- download and compare with what was uploaded
        down = await asyncio.wait_for(mis.download_mission(), 10)
        assert len(down) == len(items)
        keys = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "x", "y", "z", "mission_type")
        for a, b in zip(items, down):
            for k in keys:
                assert getattr(a, k) == pytest.approx(getattr(b, k)), (k, vars(a), vars(b))
            assert math.isnan(b.param4)

        # --- land, see landed, auto-disarm
        await asyncio.wait_for(act.land(), 5)
        await _until(tel.in_air, lambda v: v is False, 15, "landed (in_air False)")
        assert (
            await _until(tel.landed_state, lambda s: s == LandedState.ON_GROUND, 5, "ON_GROUND")
            == LandedState.ON_GROUND
        )
        await _until(tel.armed, lambda v: v is False, 5, "auto-disarm after landing")
        await _until(tel.position, lambda p: abs(p.relative_altitude_m) < 0.2, 5, "on the ground")
        assert uav.acks_sent == uav.commands_received


@pytest.mark.slow
def test_mavsdk_discover_telemetry_mission_flight(make_fleet):
    fleet, port = make_fleet(1)
    asyncio.run(asyncio.wait_for(_mavsdk_flight(fleet, port), 45))


# --------------------------------------------------------------------------- pymavlink client
@pytest.fixture
def client_for(make_fleet):
    clients = []

    def make(count=1, index=0, **kw):
        """A bare pymavlink GCS (system 255, component 190) bound on UAV `index`'s API port."""
        fleet, base = make_fleet(count, **kw)
        c = MavPeer(base + index, target=(index + 1, 1), dialect=mavlink)
        clients.append(c)
        hb = c.recv({"HEARTBEAT"}, timeout=5)
        assert hb is not None, "no heartbeat"
        return fleet, c, hb

    yield make
    for c in clients:
        c.close()


def test_pymavlink_params_list_and_set(client_for):
    fleet, c, hb = client_for(1)
    values, count = c.param_list(5)
    assert count is not None and sorted(values) == list(range(count))
    names = {m.param_id: m for m in values.values()}
    for n in ("MIS_TAKEOFF_ALT", "MPC_XY_CRUISE", "RTL_RETURN_ALT"):
        assert n in names and names[n].param_type == mavlink.MAV_PARAM_TYPE_REAL32
    # INT32 params are byte-wise encoded, as PX4 does
    sysid = names["MAV_SYS_ID"]
    assert sysid.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1

    c.param_set("MPC_XY_CRUISE", 8.5, mavlink.MAV_PARAM_TYPE_REAL32)
    m = c.param_value("MPC_XY_CRUISE", timeout=2)
    assert m is not None and m.param_value == pytest.approx(8.5)
    assert fleet.vehicles[0].param("MPC_XY_CRUISE") == pytest.approx(8.5)
    c.param_read("MPC_XY_CRUISE")
    m = c.param_value("MPC_XY_CRUISE", timeout=2)
    assert m is not None and m.param_value == pytest.approx(8.5)
    # unknown parameter: ignored, nothing changes
    c.param_set("NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert c.param_value("NO_SUCH_PARAM", timeout=0.3) is None


@pytest.mark.slow
def test_pymavlink_heartbeat_commands_and_bad_input(client_for):
    fleet, c, hb = client_for(2, index=1)
    uav = fleet.vehicles[1]
    # identity and PX4 custom_mode
    assert hb.get_srcSystem() == 2 and hb.get_srcComponent() == 1
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert px4_decode_custom_mode(hb.custom_mode) == MODE_LOITER
    assert px4_custom_mode(PX4_MAIN_AUTO, PX4_AUTO_MISSION) == 0x04040000

    # garbage, truncated frames and frames for other systems never crash it or get answers
    good = c.mav.command_long_encode(2, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(c.mav)
    for junk in (b"", b"\x00" * 7, b"\xfd" * 300, bytes(range(256)), good[:10], good[:-3] + b"\x00\x00\x00"):
        c.send_raw(junk)
    c.send(c.mav.command_long_encode(99, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    c.send(c.mav.command_long_encode(2, 77, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert c.recv({"COMMAND_ACK"}, timeout=0.4) is None
    assert not uav.armed

    # exactly one COMMAND_ACK, addressed to the sender
    c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    acks = c.collect({"COMMAND_ACK"}, 0.5)
    assert len(acks) == 1
    a = acks[0]
    assert (a.command, a.result) == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_ACCEPTED)
    assert (a.target_system, a.target_component) == (255, 190)
    assert uav.armed
    hb2 = c.recv({"HEARTBEAT"}, timeout=2, pred=lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb2 is not None
    # unsupported command
    c.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500)
    acks = c.collect({"COMMAND_ACK"}, 0.4)
    assert [(a.command, a.result) for a in acks] == [(mavlink.MAV_CMD_DO_SET_SERVO, mavlink.MAV_RESULT_UNSUPPORTED)]
    # COMMAND_INT: DO_SET_MODE to mission with no mission is denied; REQUEST_MESSAGE answers
    c.send(
        c.mav.command_int_encode(
            2,
            1,
            0,
            mavlink.MAV_CMD_DO_SET_MODE,
            0,
            0,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            PX4_MAIN_AUTO,
            PX4_AUTO_MISSION,
            0,
            0,
            0,
            0,
        )
    )
    a = c.recv({"COMMAND_ACK"}, timeout=1)
    assert a is not None and a.result == mavlink.MAV_RESULT_DENIED
    av = c.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout=1)
    assert av is not None
    need = (
        mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    )
    assert av.capabilities & need == need
    # disarm
    a = c.command_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, timeout=1)
    assert a is not None and a.result == mavlink.MAV_RESULT_ACCEPTED and not uav.armed

    # PING and TIMESYNC
    c.send(c.mav.ping_encode(123456, 7, 0, 0))
    p = c.recv({"PING"}, timeout=1)
    assert p is not None and (p.time_usec, p.seq, p.target_system, p.target_component) == (123456, 7, 255, 190)
    c.send(c.mav.timesync_encode(0, 987654321))
    ts = c.recv({"TIMESYNC"}, timeout=1, pred=lambda m: m.ts1 == 987654321)
    assert ts is not None and ts.tc1 > 0

    # the other UAV is alive and distinct
    assert fleet.vehicles[0].sysid == 1 and fleet.vehicles[0].sock is not None


def test_pymavlink_mission_upload_with_lost_item_and_clear(client_for):
    """Upload by hand, dropping one MISSION_REQUEST_INT answer: the vehicle re-requests."""
    fleet, c, _ = client_for(1)
    uav = fleet.vehicles[0]
    n = 3

    def item(seq):
        lat, lon = _offset(10.0 * seq, 0.0)
        return c.mav.mission_item_int_encode(
            1,
            1,
            seq,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mavlink.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0,
            0,
            0,
            float("nan"),
            int(lat * 1e7),
            int(lon * 1e7),
            10.0,
            0,
        )

    c.send(c.mav.mission_count_encode(1, 1, n, 0))
    req = c.recv({"MISSION_REQUEST_INT"}, timeout=1)
    assert req is not None and req.seq == 0
    c.send(item(0))
    req = c.recv({"MISSION_REQUEST_INT"}, timeout=1)
    assert req is not None and req.seq == 1
    # ignore that request: the vehicle asks again for seq 1
    req = c.recv({"MISSION_REQUEST_INT"}, timeout=2)
    assert req is not None and req.seq == 1
    c.send(item(1))
    assert c.recv({"MISSION_REQUEST_INT"}, timeout=1, pred=lambda m: m.seq == 2) is not None
    c.send(item(0))  # a stale duplicate: re-request 2
    assert c.recv({"MISSION_REQUEST_INT"}, timeout=1, pred=lambda m: m.seq == 2) is not None
    c.send(item(2))
    ack = c.recv({"MISSION_ACK"}, timeout=1)
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert [it.seq for it in uav.missions[0]] == [0, 1, 2]
    # the last item again (as if our ACK was lost): ACK again
    c.send(item(2))
    ack = c.recv({"MISSION_ACK"}, timeout=1)
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED

    # download by hand
    c.send(c.mav.mission_request_list_encode(1, 1, 0))
    cnt = c.recv({"MISSION_COUNT"}, timeout=1)
    assert cnt is not None and cnt.count == n
    c.send(c.mav.mission_request_int_encode(1, 1, 1, 0))
    it = c.recv({"MISSION_ITEM_INT"}, timeout=1)
    assert it is not None and it.seq == 1 and it.z == pytest.approx(10.0)
    c.send(c.mav.mission_request_int_encode(1, 1, 9, 0))
    ack = c.recv({"MISSION_ACK"}, timeout=1)
    assert ack is not None and ack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE

    # set current, clear all
    c.send(c.mav.mission_set_current_encode(1, 1, 2))
    cur = c.recv({"MISSION_CURRENT"}, timeout=1, pred=lambda m: m.seq == 2)
    assert cur is not None and cur.total == n
    ack = c.clear_mission(timeout=1)
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert uav.missions[0] == []


async def _mavsdk_mission_plugin_goto_rtl(fleet: Fleet, port: int) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    uav = fleet.vehicles[0]
    nan = float("nan")
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        await _until(tel.health_all_ok, bool, 10, "health_all_ok")

        # Mission plugin: 3 waypoints at 10 m; MAVSDK adds DO_CHANGE_SPEED items
        corners = [(20.0, 0.0), (20.0, 20.0), (0.0, 20.0)]
        wps = [
            MissionItem(
                *_offset(dn, de),
                10.0,
                5.0,
                True,
                nan,
                nan,
                MissionItem.CameraAction.NONE,
                nan,
                nan,
                1.0,
                nan,
                nan,
                MissionItem.VehicleAction.NONE,
            )
            for dn, de in corners
        ]
        await asyncio.wait_for(mis.upload_mission(MissionPlan(wps)), 10)
        assert len(uav.missions[0]) >= 3
        # arming in a mission starts it from the ground (PX4 climbs to MIS_TAKEOFF_ALT first)
        await asyncio.wait_for(act.arm(), 5)
        await asyncio.wait_for(mis.start_mission(), 5)
        await _until(mis.mission_progress, lambda p: p.total == 3 and p.current == 3, 20, "progress 3/3")
        assert await mis.is_mission_finished() is True
        plan = await asyncio.wait_for(mis.download_mission(), 10)
        assert len(plan.mission_items) == 3
        for a, b in zip(wps, plan.mission_items):
            assert (b.latitude_deg, b.longitude_deg) == pytest.approx((a.latitude_deg, a.longitude_deg), abs=1e-7)
            assert b.relative_altitude_m == pytest.approx(10.0)

        # goto (DO_REPOSITION), then RTL to home and auto-disarm
        lat, lon = _offset(-15.0, 10.0)
        await asyncio.wait_for(act.goto_location(lat, lon, H0 + 12.0, 0.0), 5)
        await _until(
            tel.position,
            lambda p: (
                _dist_m(lat, lon, p.latitude_deg, p.longitude_deg) < 1.0 and abs(p.relative_altitude_m - 12.0) < 0.5
            ),
            10,
            "reached the goto target",
        )
        await act.set_return_to_launch_altitude(20.0)
        assert uav.param("RTL_RETURN_ALT") == pytest.approx(20.0)
        await asyncio.wait_for(act.return_to_launch(), 5)
        await _until(tel.flight_mode, lambda m: m == FlightMode.RETURN_TO_LAUNCH, 5, "RTL mode")
        await _until(tel.armed, lambda v: v is False, 20, "landed at home and disarmed")
        p = await _until(tel.position, lambda p: abs(p.relative_altitude_m) < 0.2, 5, "on the ground")
        assert _dist_m(LAT0, LON0, p.latitude_deg, p.longitude_deg) < 1.0
        assert await tel.in_air() is False


@pytest.mark.slow
def test_mavsdk_mission_plugin_goto_and_rtl(make_fleet):
    fleet, port = make_fleet(1)
    asyncio.run(asyncio.wait_for(_mavsdk_mission_plugin_goto_rtl(fleet, port), 45))


@pytest.mark.slow
def test_rescue_ctl_sitl_subprocess_serves_every_uav_and_stops_on_sigterm(port_block):
    """`rescue-ctl sitl` as a user runs it: every UAV heartbeats to its API port, MAVSDK
    discovers UAV 0 at its scenario start position, SIGTERM stops it cleanly."""
    import signal
    import subprocess
    import sys

    from pymavlink import mavutil

    from sitl.model.scenario import load
    from sitl.model.world import uav_start_positions

    scn = load("tiny")
    base = port_block(scn.uav.count)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "sitl",
            "--scenario",
            "tiny",
            "--speedup",
            "20",
            "--base-port",
            str(base),
            "--gcs",
            "none",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines = [proc.stdout.readline() for _ in range(2 + scn.uav.count)]
        assert lines[0].startswith("sitl: scenario tiny, seed 0, 2 UAVs, 4 GERs"), lines
        assert f"127.0.0.1:{base + 1}" in lines[2]
        # UAV 1 (sysid 2) on its own port, through a bare pymavlink link.
        link = mavutil.mavlink_connection(f"udpin:0.0.0.0:{base + 1}", source_system=250)
        try:
            # the autopilot's heartbeat (component 1; the rescue payload beside it is component 191)
            hb = link.recv_match(
                type="HEARTBEAT", blocking=True, timeout=10, condition="HEARTBEAT.get_srcComponent() == 1"
            )
            assert hb is not None and hb.get_srcSystem() == 2
            assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        finally:
            link.close()
        # UAV 0 through MAVSDK, at the scenario's start position.
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        async def where():
            cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            async with Mavsdk(cfg) as sdk:
                await sdk.add_any_connection(f"udpin://0.0.0.0:{base}")
                system = await sdk.first_autopilot(timeout_s=10.0)
                assert system is not None
                tel = TelemetryAsync(system)
                for _ in range(100):
                    pos = await tel.position()
                    if pos is not None and math.isfinite(pos.latitude_deg):
                        return pos
                    await asyncio.sleep(0.1)
                raise AssertionError("no position from MAVSDK")

        pos = asyncio.run(asyncio.wait_for(where(), 30))
        z = scn.zone
        lat, lon, _ = Geodesy(z.origin_lat, z.origin_lon, z.origin_alt_m).to_geodetic(*uav_start_positions(scn)[0], 0.0)
        assert _dist_m(pos.latitude_deg, pos.longitude_deg, lat, lon) < 50.0
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=15)
    assert proc.returncode == 0, err
    assert "sitl: stopped" in out
    assert "Traceback" not in err


@pytest.mark.slow
def test_fuzz_100k_mutated_frames_then_mission_upload(client_for, caplog):
    """≥ 100 000 mutated MAVLink frames (bit flips, truncation, bad CRC, wrong target, random
    bytes, floods of valid commands, parameter writes and commands with absurd, NaN and infinite
    values) never stop the vehicle: afterwards every parameter is within its range, every stream
    flows, and a 4-waypoint mission flies in full."""
    import random

    from sitl.vehicle import DEFAULT_STREAMS, PARAM_BOUNDS

    fleet, c, _ = client_for(1)
    uav = fleet.vehicles[0]
    start = uav.rx_datagrams
    rng = random.Random(1234)
    valid = [
        c.mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0),
        c.mav.mission_count_encode(1, 1, 3, 0),
        c.mav.mission_item_int_encode(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 252736000, 1102900000, 10, 0),
        c.mav.param_set_encode(1, 1, b"MPC_XY_CRUISE", 7.0, mavlink.MAV_PARAM_TYPE_REAL32),
        c.mav.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4 << 16),
        c.mav.heartbeat_encode(6, 8, 0, 0, 0),
        c.mav.command_long_encode(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),  # wrong target
    ]
    frames = [m.pack(c.mav) for m in valid]
    absurd = [float("nan"), float("inf"), float("-inf"), -1e30, 1e30, -1.0, 0.0, 1e9, -1e9, 3.4e38]
    names = [n.encode() for n in PARAM_BOUNDS]
    refused = (
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        mavlink.MAV_CMD_REQUEST_MESSAGE,
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink.MAV_CMD_DO_CHANGE_SPEED,
        mavlink.MAV_CMD_NAV_TAKEOFF,
    )

    def hostile() -> bytes:
        """A well-formed frame carrying values no autopilot may take: out-of-range or non-finite
        parameter writes, commands whose needed parameters are NaN or infinite."""
        if rng.random() < 0.5:
            v = rng.choice(absurd)
            name = rng.choice(names)
            lo, hi = PARAM_BOUNDS[name.decode()]
            if math.isfinite(v) and lo <= v <= hi:
                v = hi * 2 + 1
            if name in (b"BAT1_N_CELLS", b"MAV_SYS_ID", b"SYS_AUTOSTART") and rng.random() < 0.5:
                iv = rng.choice([-1, 1 << 30, -(1 << 31)])  # below or above each of their ranges
                v = struct.unpack("<f", struct.pack("<i", iv))[0]
                return c.mav.param_set_encode(1, 1, name, v, mavlink.MAV_PARAM_TYPE_INT32).pack(c.mav)
            return c.mav.param_set_encode(1, 1, name, v, mavlink.MAV_PARAM_TYPE_REAL32).pack(c.mav)
        bad = rng.choice([float("nan"), float("inf"), float("-inf")])
        cmd = rng.choice(refused)
        p = [0.0] * 7
        p[{mavlink.MAV_CMD_DO_CHANGE_SPEED: 1, mavlink.MAV_CMD_NAV_TAKEOFF: 6}.get(cmd, 0)] = (
            float("inf") if cmd == mavlink.MAV_CMD_NAV_TAKEOFF else bad
        )
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and rng.random() < 0.5:
            p[0], p[1] = rng.choice(list(DEFAULT_STREAMS)), bad
        return c.mav.command_long_encode(1, 1, cmd, 0, *p).pack(c.mav)

    sent = lost = 0
    deadline = time.monotonic() + 60
    # Until the vehicle has taken in 100 000 of them: bursts of 200, each let through before
    # the next (a burst the kernel dropped in part is written off after 0.2 s).
    while uav.rx_datagrams - start < 100_000 and time.monotonic() < deadline:
        for _ in range(200):
            f = bytearray(rng.choice(frames))
            kind = rng.randrange(7)
            if kind == 0:  # bit flips
                for _ in range(rng.randint(1, 4)):
                    i = rng.randrange(len(f))
                    f[i] ^= 1 << rng.randrange(8)
            elif kind == 1:  # truncation
                f = f[: rng.randrange(1, len(f))]
            elif kind == 2:  # bad CRC
                f[-1] ^= 0xFF
            elif kind == 3:  # random bytes behind a MAVLink 2 start marker
                f = bytearray([0xFD]) + bytearray(rng.randbytes(rng.randint(1, 300)))
            elif kind == 4:  # several frames glued, one damaged
                f = f + bytearray(rng.choice(frames))[:-2] + bytearray(rng.choice(frames))
            elif kind == 6:  # values out of range, NaN, inf
                f = bytearray(hostile())
            # kind 5: a valid frame (a flood of real commands and mission starts)
            c.send_raw(bytes(f))
            sent += 1
        wait = time.monotonic() + 0.2
        while uav.rx_datagrams - start + lost < sent and time.monotonic() < wait:
            c.collect(set(), 0.001)
        lost = sent - (uav.rx_datagrams - start)
    assert uav.rx_datagrams - start >= 100_000
    assert uav.rx_bad > 10_000  # the damage was seen as damage
    time.sleep(0.5)
    c.collect(set(), 0.5)  # drain what the flood provoked
    # every parameter within its range
    for name, (lo, hi) in PARAM_BOUNDS.items():
        assert lo <= uav.param(name) <= hi, (name, uav.param(name))
    assert uav.params.refused > 1000
    # every stream flows, heartbeats without a gap (no I/O thread blocked)
    c.send(c.mav.heartbeat_encode(6, 8, 0, 0, 0))
    seen: dict = {}
    t_end = time.monotonic() + 4.0
    while time.monotonic() < t_end:
        for m in c.collect(set(_stream_names()), 0.1):
            seen.setdefault(m.get_type(), []).append(time.monotonic())
    missing = [n for n in _stream_names() if n not in seen]
    assert not missing, missing
    beats = seen["HEARTBEAT"]
    assert len(beats) >= 3 and max(b - a for a, b in zip(beats, beats[1:])) < 1.5
    # survived failures are counted, logged rate-limited and without tracebacks
    sitl_logs = [r for r in caplog.records if r.name.startswith("sitl")]
    assert len(sitl_logs) <= 20 * (len(uav.faults) + 1) and not any(r.exc_info for r in sitl_logs)
    # a 4-waypoint mission, flown in full (retrying the count once if a stale transfer is open)
    c.clear_mission(timeout=2)
    n = 4
    c.send(c.mav.mission_count_encode(1, 1, n, 0))
    for seq in range(n):
        req = c.recv({"MISSION_REQUEST_INT"}, timeout=3, pred=lambda m, s=seq: m.seq == s)
        assert req is not None, f"no request for item {seq} after the fuzz"
        lat, lon = _offset(20.0 * seq, 10.0 * (seq % 2))
        c.send(
            c.mav.mission_item_int_encode(
                1,
                1,
                seq,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                mavlink.MAV_CMD_NAV_WAYPOINT,
                0,
                1,
                0,
                1,
                0,
                float("nan"),
                int(lat * 1e7),
                int(lon * 1e7),
                12.0,
                0,
            )
        )
    ack = c.recv({"MISSION_ACK"}, timeout=3)
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert [it.seq for it in fleet.vehicles[0].missions[0]] == list(range(n))
    for cmd, p1 in ((mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), (mavlink.MAV_CMD_MISSION_START, 0.0)):
        a = c.command_ack(cmd, p1, timeout=3)
        assert a is not None and a.result == mavlink.MAV_RESULT_ACCEPTED, (cmd, a)
    reached = set()
    t_end = time.monotonic() + 60
    while len(reached) < n and time.monotonic() < t_end:
        m = c.recv({"MISSION_ITEM_REACHED"}, timeout=0.5)
        if m is not None:
            reached.add(m.seq)
    assert reached == set(range(n)), f"flew {len(reached)}/{n}: {sorted(reached)}"
    print(
        f"fuzz: {uav.rx_datagrams - start} datagrams, {uav.rx_bad} bad, {uav.params.refused} parameter "
        f"writes refused, faults {dict(uav.faults)}, worst heartbeat gap {max(b - a for a, b in zip(beats, beats[1:])):.2f} s, "
        f"mission {len(reached)}/{n}"
    )


def _stream_names() -> list[str]:
    from sitl.vehicle import DEFAULT_STREAMS

    return [mavlink.mavlink_map[mid].msgname for mid in DEFAULT_STREAMS]
