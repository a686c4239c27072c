"""A simulated PX4 quadrotor on MAVLink 2: the UAV system, one `Vehicle` per system id.

Each vehicle identifies as a PX4 quadrotor (``MAV_AUTOPILOT_PX4``,
``MAV_TYPE_QUADROTOR``, compid 1, PX4 ``custom_mode`` encoding) and composes the
shared services of `sitl.services`, so MAVSDK, MAVProxy and QGroundControl work
unmodified:

* streams: HEARTBEAT, SYS_STATUS (all sensors present/enabled/healthy, PREARM
  bit), GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE, ATTITUDE_QUATERNION,
  EXTENDED_SYS_STATE, HOME_POSITION, BATTERY_STATUS, MISSION_CURRENT,
  GPS_RAW_INT, VFR_HUD, ALTITUDE, SYSTEM_TIME; rates settable with
  MAV_CMD_SET_MESSAGE_INTERVAL, one-shots with MAV_CMD_REQUEST_MESSAGE;
* COMMAND_LONG / COMMAND_INT, answered by exactly one COMMAND_ACK addressed to
  the sender (system, component and UDP address); the handlers, with the mode and
  arming logic, are in `sitl.vehicle_commands`;
* SET_MODE (answered with a COMMAND_ACK for DO_SET_MODE, as PX4 does); the
  mission protocol (INT and legacy float items, upload, download, CLEAR_ALL,
  SET_CURRENT, MISSION_ITEM_REACHED / MISSION_CURRENT in flight) for mission,
  fence and rally lists;
* a small parameter server (PX4 names; INT32 values byte-wise encoded as PX4
  does), PING and TIMESYNC; its table, the stream rates and the identity
  constants are in `sitl.vehicle_profile`;
* nothing of the rescue mission: the payload (`sitl.payload`) is a component of its
  own beside the autopilot, as it is beside a PX4.

Sockets (PX4 convention, see DESIGN.md "MAVLink contract"): UAV i (0-based) has
sysid i+1 and a UDP socket bound to ``local_port`` (0 = ephemeral); it *sends* its
streams to 127.0.0.1:(base_port + i) — where MAVSDK listens with
``udpin://0.0.0.0:14540`` — and, when configured, to a GCS address (14550), and to
every address that has sent it a valid MAVLink frame in the last few seconds.
Replies (acks, mission and parameter transfers) go to the address they answer.

Threads: each vehicle runs its protocol I/O in its own thread (wall-clock
timing: MAVSDK retries after 0.5 s whatever the speed-up); a `sitl.fleet.Fleet`
steps the flight model (`sitl.flight`) of all its vehicles in one physics
thread on a shared `SimClock`. The two only share a short lock around the
vehicle state, so physics never stalls the protocol.
"""

from __future__ import annotations

import math
import time
from typing import Callable, Optional

import numpy as np

from mavlink_bridge.contract import MODE_MISSION, PX4_MAIN_AUTO, px4_custom_mode
from mavlink_bridge.dialect import rescue as mavlink
from sitl.model.geodesy import Geodesy

from .clock import SimClock
from .flight import FlightModel
from .services import CommandServer, MavNode, MissionServer, ParamServer, StreamServer
from .services.link import answer_timesync
from .services.telemetry import heartbeat_msg
from .vehicle_commands import FORCE_MAGIC as FORCE_MAGIC
from .vehicle_commands import MANUAL_CONTROL_TIMEOUT_S as MANUAL_CONTROL_TIMEOUT_S
from .vehicle_commands import MAV_RESULT_CANCELLED as MAV_RESULT_CANCELLED
from .vehicle_commands import VehicleCommands
from .vehicle_profile import (
    _SENSORS,
    CAPABILITIES,
    DEFAULT_PARAMS,
    DEFAULT_STREAMS,
    FLIGHT_SW_VERSION,
    OWN_LIMITS,  # noqa: F401  (importable from here, beside PARAM_BOUNDS)
    PARAM_BOUNDS,
)


class Vehicle(VehicleCommands, MavNode):
    """One simulated PX4 quadrotor answering MAVLink 2 over UDP.

    `start()` opens the socket and starts the I/O thread; physics is advanced by
    calling `step(dt)` (a `Fleet` does that from its own thread).
    """

    NAME = "uav"

    def __init__(
        self,
        sysid: int,
        *,
        clock: SimClock,
        geodesy: Geodesy = Geodesy(),
        home_enu: tuple[float, float] = (0.0, 0.0),
        api_addr: Optional[tuple[str, int]] = None,
        gcs_addr: Optional[tuple[str, int]] = None,
        bind_host: str = "127.0.0.1",
        local_port: int = 0,
        params: Optional[dict[str, float]] = None,
        signing_key: Optional[bytes] = None,
    ):
        super().__init__(
            sysid,
            clock=clock,
            targets=[api_addr, gcs_addr],
            bind_host=bind_host,
            local_port=local_port,
            signing_key=signing_key,
        )
        self.geo = geodesy
        self.params = ParamServer(self, DEFAULT_PARAMS, {"MAV_SYS_ID": sysid, **(params or {})}, bounds=PARAM_BOUNDS)
        self.flight = FlightModel(
            clock=clock, geodesy=geodesy, param=self.params.value, home_enu=home_enu, on_item_reached=self._item_reached
        )
        self.telemetry = StreamServer(self, DEFAULT_STREAMS)
        self.commands = CommandServer(self, answers_every_broadcast=True)  # the autopilot, as PX4's
        self.mission_server = MissionServer(self, self.flight, self._mission_current_msg)
        self.energy_used_wh: Optional[Callable[[], float]] = None
        """The mission energy (Wh, SPEC §6) when a rescue world accounts it; else a nominal battery drain."""
        self._provide_streams()
        self._serve_commands()
        self.on("TIMESYNC", answer_timesync(self))
        self.on("SET_MODE", self._h_set_mode)
        self.on("MANUAL_CONTROL", self._h_manual_control)
        self._manual_control_at: Optional[float] = None  # wall time of the last MANUAL_CONTROL for us

    # ------------------------------------------------------------------ state seen from outside
    def param(self, name: str) -> float:
        return self.params.value(name)

    pos = property(lambda self: self.flight.pos)
    vel = property(lambda self: self.flight.vel)
    home = property(lambda self: self.flight.home)
    armed = property(lambda self: self.flight.armed)
    mode = property(lambda self: self.flight.mode)
    landed_state = property(lambda self: self.flight.landed_state)
    in_air = property(lambda self: self.flight.in_air)
    battery = property(lambda self: self.flight.battery)
    missions = property(lambda self: self.flight.missions)
    commands_received = property(lambda self: self.commands.received)
    acks_sent = property(lambda self: self.commands.acks_sent)

    def geodetic(self) -> tuple[float, float, float]:
        """(lat, lon, alt AMSL) of the vehicle."""
        return self.flight.geodetic()

    # ------------------------------------------------------------------ physics
    def step(self, dt: float) -> None:
        """Advance the flight model by dt sim seconds."""
        if dt <= 0:
            return
        with self.lock:
            self.flight.step(dt)
            if self.energy_used_wh is None:
                self.flight.drain_battery(dt)

    def _item_reached(self, seq: int) -> None:
        self.queue(self.mav.mission_item_reached_encode(seq))
        self.queue(self._mission_current_msg())

    # ------------------------------------------------------------------ telemetry
    def _provide_streams(self) -> None:
        t, f = self.telemetry, self.flight
        for mid, build in {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat_msg,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status_msg,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda: self.mav.extended_sys_state_encode(
                mavlink.MAV_VTOL_STATE_UNDEFINED, f.landed_state
            ),
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_msg,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lambda: self.mav.local_position_ned_encode(
                self.time_boot_ms(), *self._ned(f.pos), *self._ned(f.vel)
            ),
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self._attitude_msg,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_q_msg,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_msg,
            mavlink.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud_msg,
            mavlink.MAVLINK_MSG_ID_ALTITUDE: self._altitude_msg,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_msg,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._home_msg,
            mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current_msg,
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: lambda: self.mav.system_time_encode(
                int(time.time() * 1e6), self.time_boot_ms()
            ),
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version_msg,
            mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: lambda: self.mav.gps_global_origin_encode(
                int(self.geo.lat0 * 1e7), int(self.geo.lon0 * 1e7), int(self.geo.h0 * 1000), int(time.time() * 1e6)
            ),
        }.items():
            t.provide(mid, build)
        # state changes go out at once (a 1 Hz heartbeat would miss short modes at high speed-up)
        t.watch(lambda: (f.mode, f.armed), [mavlink.MAVLINK_MSG_ID_HEARTBEAT])
        t.watch(lambda: f.landed_state, [mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE])

    @staticmethod
    def _ned(v) -> tuple[float, float, float]:
        return float(v[1]), float(v[0]), float(-v[2])

    def _heartbeat_msg(self):
        f = self.flight
        main, sub = f.mode
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if main == PX4_MAIN_AUTO:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        else:
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if f.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if f.armed else mavlink.MAV_STATE_STANDBY
        return heartbeat_msg(self.mav, mavlink.MAV_TYPE_QUADROTOR, base, px4_custom_mode(main, sub), status)

    def _voltage(self) -> float:
        f = self.flight
        return float(self.params.get("BAT1_N_CELLS", 4)) * (3.5 + 0.7 * f.battery)

    def _current_a(self) -> float:
        f = self.flight
        if not f.armed:
            return 0.3
        return 15.0 if f.in_air else 1.0

    def _sys_status_msg(self):
        f = self.flight
        return self.mav.sys_status_encode(
            _SENSORS,
            _SENSORS,
            _SENSORS,
            200,
            int(self._voltage() * 1000),
            int(self._current_a() * 100),
            int(round(f.battery * 100)),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _global_position_msg(self):
        f = self.flight
        lat, lon, h = f.geodetic()
        vn, ve, vd = self._ned(f.vel)
        hdg = int(round(math.degrees(f.yaw) * 100)) % 36000
        return self.mav.global_position_int_encode(
            self.time_boot_ms(),
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(h * 1000)),
            int(round((f.pos[2] - f.home[2]) * 1000)),
            int(round(vn * 100)),
            int(round(ve * 100)),
            int(round(vd * 100)),
            hdg,
        )

    def _tilt(self) -> tuple[float, float]:
        f = self.flight
        sp = float(np.hypot(f.vel[0], f.vel[1]))
        pitch = -min(0.35, 0.35 * sp / max(self.params.value("MPC_XY_VEL_MAX"), 0.1))
        return 0.0, pitch

    def _attitude_msg(self):
        f = self.flight
        roll, pitch = self._tilt()
        return self.mav.attitude_encode(self.time_boot_ms(), roll, pitch, _wrap(f.yaw), 0.0, 0.0, 0.0)

    def _attitude_q_msg(self):
        f = self.flight
        roll, pitch = self._tilt()
        q = _euler_to_quat(roll, pitch, f.yaw)
        return self.mav.attitude_quaternion_encode(self.time_boot_ms(), *q, 0.0, 0.0, 0.0)

    def _gps_raw_msg(self):
        f = self.flight
        lat, lon, h = f.geodetic()
        sp = float(np.hypot(f.vel[0], f.vel[1]))
        cog = int(round(math.degrees(math.atan2(f.vel[0], f.vel[1])) * 100)) % 36000 if sp > 0.3 else 65535
        return self.mav.gps_raw_int_encode(
            int(self.clock.time * 1e6),
            mavlink.GPS_FIX_TYPE_3D_FIX,
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(h * 1000)),
            70,
            90,
            int(round(sp * 100)),
            cog,
            16,
        )

    def _vfr_hud_msg(self):
        f = self.flight
        sp = float(np.hypot(f.vel[0], f.vel[1]))
        hdg = int(round(math.degrees(f.yaw))) % 360
        thr = 0 if not f.armed else (50 if f.in_air else 5)
        return self.mav.vfr_hud_encode(sp, sp, hdg, thr, float(f.pos[2] + self.geo.h0), float(f.vel[2]))

    def _altitude_msg(self):
        f = self.flight
        amsl = float(f.pos[2] + self.geo.h0)
        rel = float(f.pos[2] - f.home[2])
        return self.mav.altitude_encode(int(self.clock.time * 1e6), amsl, amsl, float(f.pos[2]), rel, rel, rel)

    def _battery_msg(self):
        f = self.flight
        volts = [65535] * 10
        volts[0] = int(self._voltage() * 1000)
        cap = self.params.get("BAT1_CAPACITY", 5000.0)
        return self.mav.battery_status_encode(
            0,
            mavlink.MAV_BATTERY_FUNCTION_ALL,
            mavlink.MAV_BATTERY_TYPE_LIPO,
            2500,
            volts,
            int(self._current_a() * 100),
            int((1.0 - f.battery) * cap),
            self._energy_consumed_hj(),
            int(round(f.battery * 100)),
        )

    def _energy_consumed_hj(self) -> int:
        """BATTERY_STATUS.energy_consumed (hJ): the mission energy of SPEC §6, −1 without a rescue world."""
        if self.energy_used_wh is None:
            return -1
        return int(round(self.energy_used_wh() * 36.0))

    def _home_msg(self):
        f = self.flight
        lat, lon, h = self.geo.to_geodetic(*f.home)
        n, e, d = self._ned(f.home)
        return self.mav.home_position_encode(
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(h * 1000)),
            n,
            e,
            d,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(self.clock.time * 1e6),
        )

    def _mission_current_msg(self):
        f = self.flight
        n = len(f.missions[0])
        state = f.mission_state if n else mavlink.MISSION_STATE_NO_MISSION
        seq = min(f.mission_current, n) if n else 0
        in_mission = 1 if f.mode == MODE_MISSION else 2
        return self.mav.mission_current_encode(seq, n if n else 0, state, in_mission)

    def _autopilot_version_msg(self):
        return self.mav.autopilot_version_encode(
            CAPABILITIES,
            FLIGHT_SW_VERSION,
            0,
            0,
            1,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0x26AC,
            0x0011,
            0x52455343_00000000 + self.sysid,
        )


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
