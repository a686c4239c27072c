"""The MAVLink contract between the SITL, the controller and ground stations.

System and component ids, UDP port layout and PX4's ``custom_mode`` encoding,
in one place for both sides (docs/mavlink.md documents the same table).

Ports follow PX4's SITL convention: UAV i (0-based) has system id i + 1 and
sends its API link to 127.0.0.1:`uav_port(base_port, i)` (base_port + i for the
first ten, where MAVSDK listens with ``udpin://0.0.0.0:14540``); every system
also sends to the ground-station port.
"""

from __future__ import annotations

from .dialect import rescue as mavlink

# -- ids ------------------------------------------------------------------------------
AUTOPILOT_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1: every simulated system's autopilot
CONTROLLER_SYSID = 246  # MAVSDK's own ground-station identity is 245
CONTROLLER_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191: the mission controller
# Each UAV's rescue payload is a companion computer beside its autopilot: component 191 of the UAV's
# own system (MAVLink's id for an onboard computer; no collision with the controller's 191, which
# belongs to system 246). Offload commands are addressed to it, its results and RESCUE_UAV_STATE come
# from it, so the autopilot (component 1) can be any PX4.
PAYLOAD_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
AIRSHIP_SYSID = 200
GATEWAY_SYSID = 201


def uav_sysid(index: int) -> int:
    """UAV i (0-based) is system i + 1."""
    return index + 1


# -- ports ----------------------------------------------------------------------------
DEFAULT_BASE_PORT = 14540
DEFAULT_GCS = ("127.0.0.1", 14550)
AIRSHIP_PORT_OFFSET = -9  # the airship sends its API link to base_port − 9 (14531)
GATEWAY_PORT_OFFSET = -10  # the GER gateway to base_port − 10 (14530)
FIRST_BLOCK = 10  # UAVs 0…9 at base + i, as PX4's SITL numbers its offboard links (14540…14549)
SECOND_BLOCK_OFFSET = 20  # UAVs 10 and up at base + 20 + i (14570…): clear of base + 10 = 14550, the GCS port


def uav_port(base_port: int, index: int) -> int:
    """UAV i's API link port: base + i for i < 10, then base + 20 + i, so that no fleet size reaches
    the ground-station port 14550 (= the default base + 10) or MAVProxy's and QGC's 14551…14559."""
    return base_port + index + (SECOND_BLOCK_OFFSET if index >= FIRST_BLOCK else 0)


def port_plan(base_port: int, uavs: int) -> dict[str, int]:
    """Every API link port of a run, by system name (docs/mavlink.md, "Ports")."""
    plan = {f"uav{i}": uav_port(base_port, i) for i in range(uavs)}
    plan["ger-gateway"] = base_port + GATEWAY_PORT_OFFSET
    plan["airship"] = base_port + AIRSHIP_PORT_OFFSET
    return plan


# -- PX4 SITL's own ports (etc/init.d-posix/px4-rc.mavlink), instance n -------------------
PX4_OFFBOARD_REMOTE = 14540  # PX4 sends its API/offboard link to 14540 + n
PX4_OFFBOARD_LOCAL = 14580  # and listens for it on 14580 + n
PX4_PAYLOAD_REMOTE = 14030  # its onboard-payload link goes to 14030 + n (where the rescue payload listens)
PX4_PAYLOAD_LOCAL = 14280
PX4_GCS_LOCAL = 18570  # its GCS link listens on 18570 + n and sends to 14550
PX4_MAX_INSTANCES = 10  # from instance 10 on, rcS sends every offboard link to 14549

# -- PX4 modes (px4_custom_mode.h) ------------------------------------------------------
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7

PX4_AUTO_READY = 1
PX4_AUTO_TAKEOFF = 2
PX4_AUTO_LOITER = 3
PX4_AUTO_MISSION = 4
PX4_AUTO_RTL = 5
PX4_AUTO_LAND = 6

MODE_POSCTL = (PX4_MAIN_POSCTL, 0)
MODE_TAKEOFF = (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF)
MODE_LOITER = (PX4_MAIN_AUTO, PX4_AUTO_LOITER)
MODE_MISSION = (PX4_MAIN_AUTO, PX4_AUTO_MISSION)
MODE_RTL = (PX4_MAIN_AUTO, PX4_AUTO_RTL)
MODE_LAND = (PX4_MAIN_AUTO, PX4_AUTO_LAND)
MODE_NAMES = {
    MODE_POSCTL: "POSCTL",
    MODE_TAKEOFF: "AUTO.TAKEOFF",
    MODE_LOITER: "AUTO.LOITER",
    MODE_MISSION: "AUTO.MISSION",
    MODE_RTL: "AUTO.RTL",
    MODE_LAND: "AUTO.LAND",
}


def px4_custom_mode(main: int, sub: int) -> int:
    """PX4's ``px4_custom_mode`` union as the uint32 in HEARTBEAT.custom_mode."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def px4_decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def digest64(digest_hex: str) -> int:
    """The first 8 bytes of a scenario digest (hex), as RESCUE_SLOT_STATUS carries it."""
    return int(digest_hex[:16], 16)
