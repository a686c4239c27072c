"""The builtin autopilot against PX4 v1.16: the same client scripts against both, their answers compared.

`autopilot` gives, for `builtin` and for `px4`, one UAV's API link: the UDP port it sends to (the
client binds it, as MAVSDK's `udpin://` does) and its system id. The builtin is a one-UAV `Fleet` in
process; PX4 is one SIH instance (instance 5, system 6, so that it keeps clear of a run's instances
0 … U − 1; $RESCUE_PX4_TEST_INSTANCE picks another) at speed factor 10, started once per module. Scripts:

* pymavlink, what QGroundControl asks on connect: HEARTBEAT identity, AUTOPILOT_VERSION
  capabilities, PARAM_REQUEST_LIST, a PARAM_SET outside PX4's metadata range, HOME_POSITION,
  EXTENDED_SYS_STATE, SYS_STATUS sensor bits, and the mission protocol's edge cases (an empty list,
  a count of 0, CLEAR_ALL, a request past the end);
* pymavlink, modes and landing: SET_MODE's ack, POSCTL while armed with and without manual control,
  DO_LAND_START with and without a landing sequence in the mission;
* MAVSDK: discovery, health, home, a mission round trip, arm, take-off, mission progress, RTL, land;
* MAVProxy 1.8 (one headless process per autopilot, its commands on stdin): connect and parameters,
  `param show`, `mode POSCTL|MISSION|RTL|LAND`, `wp load` + `wp list`, `land`, `arm throttle`, and the
  DO_SET_MODE each `mode` stands for, sent with its `long` command.

The table of docs/mavlink.md (behaviour | PX4 | builtin) is what these assert.
"""

from __future__ import annotations

import asyncio
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from peers import MavPeer
from px4_build import px4_build

from mavlink_bridge.contract import MODE_LOITER, MODE_MISSION, MODE_POSCTL, px4_custom_mode, px4_decode_custom_mode
from mavlink_bridge.dialect import rescue as mavlink

pytestmark = [pytest.mark.interop, pytest.mark.slow]

# another suite on the same host may hold instance 5: $RESCUE_PX4_TEST_INSTANCE picks another
PX4_INSTANCE = int(os.environ.get("RESCUE_PX4_TEST_INSTANCE", "5"))
PX4_SPEED = 10.0  # one instance holds 10× on 2 cores (../shared/px4-sitl/README.md)
BUILTIN_SPEED = 10.0
HOME = (47.397742, 8.545594, 489.0)  # PX4's default SIH home, for both


@pytest.fixture(scope="module", params=["builtin", "px4"])
def autopilot(request, port_block):
    """(kind, port the autopilot sends its API link to, its system id)."""
    if request.param == "builtin":
        from sitl.fleet import Fleet

        base = port_block(1)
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


@pytest.fixture
def gcs(autopilot):
    """A pymavlink ground station (system 255) bound where the autopilot sends; it reads the autopilot's
    frames alone (its system, component 1)."""
    kind, port, sysid = autopilot
    g = MavPeer(port, source=(sysid, 1), timeout=10.0)
    g.kind = kind
    assert g.recv("HEARTBEAT", 30.0) is not None
    yield g
    g.close()


# --------------------------------------------------------------------------- what QGC asks on connect
def test_heartbeat_says_px4_quadrotor(gcs):
    hb = gcs.recv("HEARTBEAT")
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_autopilot_version_capabilities(gcs):
    v = gcs.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 10.0, tries=3)
    assert v is not None
    need = (
        mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    )
    assert v.capabilities & need == need


def test_param_request_list_gives_every_parameter_once_with_its_count(gcs):
    seen, count = gcs.param_list(60.0, gap=2.0)
    assert count and len(seen) >= 0.95 * count  # UDP: a few may be lost, QGC asks for those again
    names = {m.param_id for m in seen.values()}
    assert {"MIS_TAKEOFF_ALT", "MPC_XY_CRUISE"} <= names


def test_parameter_bounds_are_px4s_metadata_where_it_has_them():
    """sitl/vehicle.py's PARAM_BOUNDS against the build's own parameter metadata (min, max, enum values)."""
    import json
    import lzma

    from sitl.vehicle import OWN_LIMITS, PARAM_BOUNDS

    with lzma.open(px4_build() / "etc" / "extras" / "parameters.json.xz") as f:
        meta = {p["name"]: p for p in json.load(f)["parameters"]}
    for name, (lo, hi) in PARAM_BOUNDS.items():
        p = meta[name]
        enum = [v["value"] for v in p.get("values", [])]
        px4 = {"min": p.get("min", min(enum, default=None)), "max": p.get("max", max(enum, default=None))}
        for side, ours in (("min", lo), ("max", hi)):
            if side in OWN_LIMITS.get(name, ()):
                assert px4[side] is None, f"{name}: PX4 has a {side} ({px4[side]}); use it"
            else:
                assert px4[side] == ours, f"{name} {side}: PX4 {px4[side]}, ours {ours}"
        assert lo <= p["default"] <= hi, name  # PX4's default is a value we accept


def _param_set(gcs, name: bytes, value: float, seconds: float = 3.0) -> tuple[list, list]:
    """PARAM_SET `name` = value (REAL32); the PARAM_VALUEs of `name` and the PARAM_ERRORs that follow."""
    gcs.param_set(name, value, mavlink.MAV_PARAM_TYPE_REAL32)
    values, errors = [], []
    for m in gcs.collect({"PARAM_VALUE", "PARAM_ERROR"}, seconds):
        if m.param_id == name.decode():
            (values if m.get_type() == "PARAM_VALUE" else errors).append(m)
    return values, errors


def test_param_set_outside_the_metadata_range(gcs):
    """MPC_TKO_SPEED: PX4's metadata range is 1…5 m/s. PX4 stores what it is sent and echoes it (its
    parameter server does not enforce the metadata; QGC does, in its editor); the builtin refuses it with
    PARAM_ERROR VALUE_OUT_OF_RANGE and echoes the value it keeps, since a take-off speed below zero would
    keep it on the ground for good."""
    name = b"MPC_TKO_SPEED"
    try:
        values, errors = _param_set(gcs, name, -1.0)
        assert values, "no PARAM_VALUE echo"
        print(
            f"{gcs.kind}: PARAM_SET {name.decode()} = -1 -> PARAM_VALUE {[v.param_value for v in values]}, "
            f"PARAM_ERROR {[e.error for e in errors]}"
        )
        if gcs.kind == "px4":
            assert values[-1].param_value == -1.0 and not errors
        else:
            assert values[-1].param_value == 1.5
            assert [e.error for e in errors] == [mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE]
    finally:
        values, _ = _param_set(gcs, name, 1.5)
    assert values and values[-1].param_value == 1.5


def test_home_position_is_the_home(gcs):
    h = gcs.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION, 20.0, tries=3)
    assert h is not None
    assert abs(h.latitude * 1e-7 - HOME[0]) < 1e-4 and abs(h.longitude * 1e-7 - HOME[1]) < 1e-4


def test_extended_sys_state_on_the_ground(gcs):
    m = gcs.recv("EXTENDED_SYS_STATE", 20.0)
    assert m is not None and m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_sys_status_reports_gps_gyro_accel_present_enabled_healthy(gcs):
    m = gcs.recv("SYS_STATUS", 20.0)
    bits = (
        mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
        | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    )
    assert m is not None
    for field in (
        m.onboard_control_sensors_present,
        m.onboard_control_sensors_enabled,
        m.onboard_control_sensors_health,
    ):
        assert field & bits == bits, hex(field)


def test_mission_protocol_edge_cases(gcs):
    t, c = gcs.target
    ack = gcs.clear_mission()
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
    gcs.send(gcs.mav.mission_request_list_encode(t, c, mavlink.MAV_MISSION_TYPE_MISSION))
    count = gcs.recv("MISSION_COUNT")
    assert count is not None and count.count == 0
    gcs.send(gcs.mav.mission_count_encode(t, c, 0, mavlink.MAV_MISSION_TYPE_MISSION))  # upload nothing
    ack = gcs.recv("MISSION_ACK")
    # a known difference (docs/mavlink.md): PX4 v1.16 answers an upload of 0 items with MAV_MISSION_ERROR,
    # the builtin accepts it as an empty mission; clients clear with MISSION_CLEAR_ALL, which both accept
    want = {"px4": mavlink.MAV_MISSION_ERROR, "builtin": mavlink.MAV_MISSION_ACCEPTED}[gcs.kind]
    assert ack is not None and ack.type == want
    gcs.send(gcs.mav.mission_request_int_encode(t, c, 3, mavlink.MAV_MISSION_TYPE_MISSION))  # past the end
    ans = gcs.recv({"MISSION_ACK", "MISSION_ITEM_INT"}, 3.0)
    assert ans is None or (ans.get_type() == "MISSION_ACK" and ans.type != mavlink.MAV_MISSION_ACCEPTED)


def _mode_of(gcs, timeout: float = 5.0):
    hb = gcs.recv("HEARTBEAT", timeout)
    return None if hb is None else px4_decode_custom_mode(hb.custom_mode)


# Runs before the SET_MODE test: that one arms PX4 without manual control, and PX4 then answers DO_LAND_START
# from its failsafe (AUTO.RTL) instead of the mission.
def test_do_land_start_flies_the_missions_landing_sequence(gcs):
    lat, lon = HOME[0], HOME[1]
    d = 40.0 / 111_320.0
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [
        (mavlink.MAV_CMD_NAV_WAYPOINT, rel, lat + d, lon, 10.0),
        (mavlink.MAV_CMD_DO_LAND_START, mavlink.MAV_FRAME_MISSION, 0.0, 0.0, 0.0),
        (mavlink.MAV_CMD_NAV_WAYPOINT, rel, lat, lon + d, 10.0),
        (mavlink.MAV_CMD_NAV_LAND, rel, lat, lon + d, 0.0),
    ]
    assert _upload(gcs, items) == mavlink.MAV_MISSION_ACCEPTED
    # PX4 checks a new mission a cycle after its upload and may accept a command that needs it before
    # then without acting on it (as with MISSION_START), or answer an attempt otherwise (CANCELLED
    # once, on a loaded machine): send it again until the mission goes on
    cur, answers = None, []
    try:
        for _ in range(3):
            gcs.command(mavlink.MAV_CMD_DO_LAND_START, target=(gcs.target[0], 0))
            answers += gcs.acks(mavlink.MAV_CMD_DO_LAND_START, 1.5)
            # the mission goes on from the first item with a position after the marker, in AUTO.MISSION
            cur = gcs.recv("MISSION_CURRENT", 10.0, lambda m: m.seq >= 1)
            if cur is not None:
                break
        assert mavlink.MAV_RESULT_ACCEPTED in answers, answers
        assert cur is not None and cur.seq == 2
        assert _mode_of(gcs) == MODE_MISSION
    finally:  # the next tests start from hold with no mission, whatever happened here
        gcs.send(
            gcs.mav.set_mode_encode(
                gcs.target[0], mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_custom_mode(*MODE_LOITER)
            )
        )
        gcs.clear_mission()


def test_set_mode_acknowledged_and_posctl_armed_needs_manual_control(gcs):
    (t, c), A = gcs.target, mavlink.MAV_RESULT_ACCEPTED
    gcs.send(gcs.mav.set_mode_encode(t, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_custom_mode(*MODE_LOITER)))
    assert gcs.acks(mavlink.MAV_CMD_DO_SET_MODE, 1.5)[-1:] == [A]  # SET_MODE answered as its DO_SET_MODE
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert gcs.acks(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.5) == [A]
    posctl = gcs.mav.command_long_encode(
        t, c, mavlink.MAV_CMD_DO_SET_MODE, 0, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_POSCTL[0], 0, 0, 0, 0, 0
    )
    armed = gcs.recv("HEARTBEAT", 5.0, lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert armed is not None and px4_decode_custom_mode(armed.custom_mode) == MODE_LOITER
    gcs.acks(mavlink.MAV_CMD_DO_SET_MODE, 0.5)  # a late second answer to the SET_MODE above is not this one's
    gcs.send(posctl)
    # PX4 v1.16 answers this one twice, ACCEPTED then TEMPORARILY_REJECTED (on a loaded machine the
    # rejection once came more than 1.5 s after), and stays in hold; the builtin sends the rejection alone
    acks = gcs.acks(mavlink.MAV_CMD_DO_SET_MODE, 3.0)
    assert mavlink.MAV_RESULT_TEMPORARILY_REJECTED in acks, acks
    if gcs.kind == "builtin":
        assert acks == [mavlink.MAV_RESULT_TEMPORARILY_REJECTED]
    assert _mode_of(gcs) == MODE_LOITER
    # with a joystick's MANUAL_CONTROL (sticks centred) arriving, position mode is allowed
    switched, deadline = False, time.monotonic() + 10.0
    sent_mode_at = time.monotonic() + 1.0
    while time.monotonic() < deadline and not switched:
        gcs.send(gcs.mav.manual_control_encode(t, 0, 0, 500, 0, 0))
        if sent_mode_at is not None and time.monotonic() > sent_mode_at:
            gcs.send(posctl)
            sent_mode_at = None
        hb = gcs.recv("HEARTBEAT", 0.05)
        switched = hb is not None and px4_decode_custom_mode(hb.custom_mode)[0] == MODE_POSCTL[0]
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    gcs.acks(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    gcs.send(gcs.mav.set_mode_encode(t, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_custom_mode(*MODE_LOITER)))
    assert switched


def _upload(gcs, items) -> int:
    """Upload (command, frame, lat, lon, alt) items with MISSION_ITEM_INT; the MISSION_ACK type."""
    t, c = gcs.target
    return gcs.upload_mission(
        [
            gcs.mav.mission_item_int_encode(
                t,
                c,
                seq,
                frame,
                cmd,
                0,
                1,
                0,
                0,
                0,
                0,
                int(la * 1e7),
                int(lo * 1e7),
                alt,
                mavlink.MAV_MISSION_TYPE_MISSION,
            )
            for seq, (cmd, frame, la, lo, alt) in enumerate(items)
        ]
    )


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
    from mavsdk.asyncio.plugins.param import ParamAsync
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
        items = [
            MissionItem(
                i,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                mavlink.MAV_CMD_NAV_WAYPOINT,
                1 if i == 0 else 0,
                1,
                0.0,
                1.0,
                0.0,
                float("nan"),
                int(la * 1e7),
                int(lo * 1e7),
                10.0,
                0,
            )
            for i, (la, lo) in enumerate(wps)
        ]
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
        out["round_trip"] = [(b.x, b.y, round(b.z, 2), b.command) for b in back] == [
            (a.x, a.y, a.z, a.command) for a in items
        ]
        await act.set_takeoff_altitude(10.0)
        # MAVSDK passes the altitude on to PX4 (MIS_TAKEOFF_ALT) only once it has identified PX4, and
        # may otherwise send it in NAV_TAKEOFF's param7, which PX4 reads as AMSL: set it itself
        await ParamAsync(system).set_param_float("MIS_TAKEOFF_ALT", 10.0)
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


# --------------------------------------------------------------------------- MAVProxy
# One MAVProxy 1.8 per autopilot, headless, fed its commands on stdin one by one; each answer is read
# from MAVProxy's own output. Its default modules include a console, a map and terrain downloads:
# only those the script uses are loaded.
MAVPROXY_MODULES = "mode,wp,param,arm,cmdlong,misc,fence"
_ACK = re.compile(
    r"COMMAND_ACK: (?P<cmd>\w+): (?P<res>\w+)|COMMAND_ACK \{command : (?P<cid>\d+), result : (?P<rid>\d+)"
)


def _mavproxy_exe() -> str:
    exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")
    if exe is None:
        pytest.skip("MAVProxy is not installed (mavproxy.py; the `test` extra has it)")
    return exe


class MavProxy:
    """mavproxy.py on `udpin:127.0.0.1:PORT`, its stdin a pipe; `expect` waits for a line of its output."""

    def __init__(self, port: int, sysid: int, workdir: Path):
        env = {**os.environ, "HOME": str(workdir), "PYTHONUNBUFFERED": "1"}  # no ~/.mavinit.scr of the user's
        self.proc = subprocess.Popen(
            [
                sys.executable,
                _mavproxy_exe(),
                f"--master=udpin:127.0.0.1:{port}",
                f"--target-system={sysid}",
                "--target-component=1",
                "--no-state",
                f"--default-modules={MAVPROXY_MODULES}",
            ],
            cwd=workdir,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            process_group=0,
        )
        self.lines: list[str] = []
        self.mark = 0  # where the answer to the last command starts
        self._cv = threading.Condition()
        self._eof = False
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._cv:
                self.lines.append(line.rstrip("\n"))
                self._cv.notify_all()
        with self._cv:
            self._eof = True
            self._cv.notify_all()

    def send(self, command: str) -> None:
        with self._cv:
            self.mark = len(self.lines)
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern, timeout: float = 20.0, since: int | None = None):
        """The first match of `pattern` in a line from `since` (default: the last command) on, or None."""
        rx = re.compile(pattern) if isinstance(pattern, str) else pattern
        i = self.mark if since is None else since
        deadline = time.monotonic() + timeout
        with self._cv:
            while True:
                while i < len(self.lines):
                    m = rx.search(self.lines[i])
                    i += 1
                    if m:
                        return m
                left = deadline - time.monotonic()
                if left <= 0 or self._eof:
                    return None
                self._cv.wait(left)

    def acks(self) -> list[tuple[str, str]]:
        """(command, result) of every COMMAND_ACK MAVProxy printed since the last command."""
        with self._cv:
            found = [_ACK.search(line) for line in self.lines[self.mark :]]
        return [_ack_names(m) for m in found if m]

    def close(self) -> None:
        try:
            self.proc.stdin.close()  # end of input: MAVProxy stops
        except OSError:
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)


def _ack_names(m) -> tuple[str, str]:
    if m.group("cmd"):
        return m.group("cmd"), m.group("res")
    cmd, res = int(m.group("cid")), int(m.group("rid"))
    names = {6: "CANCELLED"}  # MAVProxy prints acks it has no name for as numbers
    enum = mavlink.enums["MAV_RESULT"]
    name = names.get(res) or (enum[res].name.removeprefix("MAV_RESULT_") if res in enum else str(res))
    return mavlink.enums["MAV_CMD"][cmd].name.removeprefix("MAV_CMD_") if cmd in mavlink.enums["MAV_CMD"] else str(
        cmd
    ), name


def _mode_seen(mp: MavProxy, name: str, timeout: float) -> bool:
    """Whether MAVProxy shows mode `name` (its "Mode X" line or its "X>" prompt) after the last command."""
    return mp.expect(rf"\bMode {name}\b|\b{name}> ", timeout) is not None


def _mavproxy_script(mp: MavProxy, sysid: int, workdir: Path) -> dict:
    from pymavlink import mavutil

    out: dict = {}
    out["detected"] = mp.expect(rf"Detected vehicle {sysid}:1\b", 60.0, since=0) is not None
    m = mp.expect(r"Received (\d+) parameters", 90.0, since=0)
    out["parameters"] = int(m.group(1)) if m else None
    out["fence breach on connect"] = mp.expect(r"fence breach", 1.0, since=0) is not None
    mp.send("param show MPC_XY_CRUISE")
    m = mp.expect(r"MPC_XY_CRUISE\s+(\S+)")
    out["MPC_XY_CRUISE"] = float(m.group(1)) if m else None
    for name in ("POSCTL", "MISSION", "RTL", "LAND"):
        mp.send(f"mode {name}")
        m = mp.expect(rf"ERROR in command.*|\bMode {name}\b|Unknown mode.*", 5.0)
        out[f"mode {name}"] = m.group(0) if m else None
    lat, lon = HOME[0], HOME[1]
    d = 40.0 / 111_320.0
    square = [(lat + d, lon), (lat + d, lon + d), (lat, lon + d)]
    (workdir / "square.txt").write_text(
        "QGC WPL 110\n"
        + "".join(
            f"{i}\t0\t{mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT}\t{mavlink.MAV_CMD_NAV_WAYPOINT}\t0\t0\t0\t0\t"
            f"{la:.7f}\t{lo:.7f}\t10\t1\n"
            for i, (la, lo) in enumerate(square)
        )
    )
    mp.send(f"wp load {workdir / 'square.txt'}")
    m = mp.expect(r"MISSION_ACK: TYPE_MISSION: (\w+)", 30.0)
    out["wp load"] = m.group(1) if m else None
    mp.send("wp list")
    m = mp.expect(r"Requesting (\d+) waypoints", 20.0)
    out["wp list"] = int(m.group(1)) if m else None
    mp.send("land")  # MAVProxy's `land` is MAV_CMD_DO_LAND_START; the mission has no landing sequence
    mp.expect(_ACK, 10.0)
    out["land"] = mp.acks()
    mp.send("arm throttle")
    mp.expect(_ACK, 10.0)
    out["arm throttle"] = mp.acks()
    out["armed"] = mp.expect(r"\bARMED\b", 5.0) is not None
    # what `mode X` would send for a PX4 had MAVProxy unpacked pymavlink's px4_map entry (see the table)
    for name in ("POSCTL", "MISSION", "RTL", "LAND"):
        base, main, sub = mavutil.px4_map[name]
        mp.send(f"long DO_SET_MODE {base} {main} {sub}")
        seen = mp.expect(rf"\bMode {name}\b|\b{name}> |COMMAND_ACK: DO_SET_MODE: (?!ACCEPTED)", 10.0)
        time.sleep(0.5)  # a second ack (PX4 sends two) comes with the first
        out[f"DO_SET_MODE {name}"] = (
            [r for c, r in mp.acks() if c == "DO_SET_MODE"],
            seen is not None and "ACK" not in seen.group(0) or _mode_seen(mp, name, 0.0),
        )
        if name == "MISSION":
            out["waypoint reached"] = mp.expect(r"^(\S+> )?waypoint \d", 30.0) is not None
    out["landed"] = mp.expect(r"\bDISARMED\b", 60.0) is not None
    return out


@pytest.fixture(scope="module")
def mavproxy_answers(autopilot, tmp_path_factory):
    """The MAVProxy script's answers from this autopilot (MAVProxy has ended when the tests read them)."""
    kind, port, sysid = autopilot
    _mavproxy_exe()
    workdir = tmp_path_factory.mktemp(f"mavproxy-{kind}")
    mp = MavProxy(port, sysid, workdir)
    try:
        out = _mavproxy_script(mp, sysid, workdir)
    finally:
        mp.close()
    out["kind"] = kind
    out["transcript"] = "\n".join(mp.lines[-60:])
    return out


def test_mavproxy_connects_reads_parameters_and_reports_no_fence(mavproxy_answers):
    s = mavproxy_answers
    assert s["detected"], s["transcript"]
    assert s["parameters"] and s["parameters"] >= {"px4": 800, "builtin": 10}[s["kind"]]
    assert s["MPC_XY_CRUISE"] == 5.0
    # MAVProxy's fence module starts "healthy" and says "fence breach" at the first SYS_STATUS without
    # the GEOFENCE bits; PX4 v1.16 with no fence sets none of them, and neither does the builtin
    assert s["fence breach on connect"]


def test_mavproxy_mode_command_fails_alike_on_both(mavproxy_answers):
    # MAVProxy 1.8.75's `mode` passes pymavlink's px4_map tuple to set_mode, which packs it as a float:
    # the command never leaves MAVProxy, for any PX4 (a client defect, the same on both autopilots)
    for name in ("POSCTL", "MISSION", "RTL", "LAND"):
        answer = mavproxy_answers[f"mode {name}"]
        assert answer is not None and ("required argument is not a float" in answer or f"Mode {name}" in answer)


def test_mavproxy_waypoints_load_and_list(mavproxy_answers):
    assert mavproxy_answers["wp load"] == "ACCEPTED"
    assert mavproxy_answers["wp list"] == 3


def test_mavproxy_land_without_a_landing_sequence_is_cancelled(mavproxy_answers):
    assert mavproxy_answers["land"] == [("DO_LAND_START", "CANCELLED")], mavproxy_answers["transcript"]


def test_mavproxy_arms_and_changes_modes(mavproxy_answers):
    s = mavproxy_answers
    assert s["arm throttle"] == [("COMPONENT_ARM_DISARM", "ACCEPTED")] and s["armed"]
    # PX4 acknowledges DO_SET_MODE twice (ACCEPTED, then its verdict); the builtin once, with the verdict
    twice = s["kind"] == "px4"
    acks, switched = s["DO_SET_MODE POSCTL"]
    assert acks == (["ACCEPTED"] if twice else []) + ["TEMPORARILY_REJECTED"] and not switched, s["transcript"]
    for name in ("MISSION", "RTL", "LAND"):
        acks, switched = s[f"DO_SET_MODE {name}"]
        assert acks == ["ACCEPTED"] * (2 if twice else 1) and switched, (name, s["transcript"])
    assert s["waypoint reached"] and s["landed"], s["transcript"]
