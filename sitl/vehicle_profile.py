"""The builtin PX4 quadrotor's static profile: what each `sitl.vehicle.Vehicle` declares of itself.

The tables the vehicle is built from, kept apart from the code that serves them:

* the SYS_STATUS sensor set (all present, enabled and healthy, PREARM bit),
  the AUTOPILOT_VERSION capabilities and the flight software version (PX4 1.15.0);
* the parameter table: PX4 names with their defaults and MAV_PARAM_TYPE
  (`DEFAULT_PARAMS`), the range a PARAM_SET must respect (`PARAM_BOUNDS`) and
  which of those bounds are the project's own rather than PX4's (`OWN_LIMITS`);
* the default telemetry stream rates (`DEFAULT_STREAMS`).

`sitl.vehicle` imports them all, so they stay importable from there.
"""

from __future__ import annotations

from mavlink_bridge.dialect import rescue as mavlink

_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
# PX4 1.15.0 release (major.minor.patch.type, type 0xFF = release)
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF

# name -> (default, MAV_PARAM_TYPE); PX4 names. NAV_ACC_RAD defaults to 2 m here
# (PX4: 10 m) so waypoints are met closely in the kinematic model.
DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    "MIS_TAKEOFF_ALT": (2.5, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_XY_CRUISE": (5.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_XY_VEL_MAX": (12.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_Z_VEL_MAX_UP": (3.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_Z_VEL_MAX_DN": (1.5, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_TKO_SPEED": (1.5, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_LAND_SPEED": (0.7, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_ACC_HOR": (3.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "RTL_RETURN_ALT": (60.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "NAV_ACC_RAD": (2.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "COM_DISARM_LAND": (2.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "BAT1_CAPACITY": (5000.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "BAT1_N_CELLS": (4, mavlink.MAV_PARAM_TYPE_INT32),
    "MAV_SYS_ID": (1, mavlink.MAV_PARAM_TYPE_INT32),
    "SYS_AUTOSTART": (10015, mavlink.MAV_PARAM_TYPE_INT32),
}
# name -> (min, max) a PARAM_SET must respect. Where PX4 v1.16's parameter metadata (the build's
# etc/extras/parameters.json.xz) gives a minimum, a maximum or an enum's values, the bound is PX4's
# (tests/test_px4_conformance.py checks it against a build); OWN_LIMITS names the bounds PX4 leaves
# open, which are ours: what the kinematic model can fly, so that one write cannot freeze a UAV.
PARAM_BOUNDS: dict[str, tuple[float, float]] = {
    "MIS_TAKEOFF_ALT": (0.0, 80.0),
    "MPC_XY_CRUISE": (3.0, 20.0),
    "MPC_XY_VEL_MAX": (0.0, 20.0),
    "MPC_Z_VEL_MAX_UP": (0.5, 8.0),
    "MPC_Z_VEL_MAX_DN": (0.5, 4.0),
    "MPC_TKO_SPEED": (1.0, 5.0),
    "MPC_LAND_SPEED": (0.6, 4.0),
    "MPC_ACC_HOR": (2.0, 15.0),
    "RTL_RETURN_ALT": (0.0, 150.0),
    "NAV_ACC_RAD": (0.05, 200.0),
    "COM_DISARM_LAND": (-1.0, 20.0),
    "BAT1_CAPACITY": (-1.0, 100000.0),
    "BAT1_N_CELLS": (0, 16),
    "MAV_SYS_ID": (1, 250),
    "SYS_AUTOSTART": (0, 9999999),
}
OWN_LIMITS: dict[str, tuple[str, ...]] = {
    "MIS_TAKEOFF_ALT": ("max",),
    "MPC_LAND_SPEED": ("max",),
    "RTL_RETURN_ALT": ("max",),
    "COM_DISARM_LAND": ("min", "max"),  # PX4: ≤ 0 disables the auto-disarm, any positive time is allowed
}
# default stream rates, Hz of wall-clock time
DEFAULT_STREAMS: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: 4.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}
