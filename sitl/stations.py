"""The SITL's non-flying systems: the GER gateway and the airship, on the shared MAVLink services.

Each is a `Station`: a heartbeat, health and its own streams, REQUEST_MESSAGE and
SET_MESSAGE_INTERVAL over the command protocol (UNSUPPORTED for the rest); what
they stream comes from the rescue world (`sitl.rescue_world.MissionWorld`).
"""

from __future__ import annotations

from mavlink_bridge.contract import MODE_LOITER, px4_custom_mode
from mavlink_bridge.dialect import rescue as mavlink

from .services import CommandServer, MavNode, StreamServer
from .services.telemetry import heartbeat_msg

STATION_MIN_INTERVAL_S = 0.01  # the fastest a station streams: its lists (one frame per GER) are long


class Station(MavNode):
    """A non-flying system: heartbeat, health, position; REQUEST_MESSAGE and
    SET_MESSAGE_INTERVAL over the command protocol, UNSUPPORTED for the rest."""

    MAV_TYPE = mavlink.MAV_TYPE_GENERIC
    STREAMS: dict[int, float] = {}  # msg id -> default Hz

    def __init__(self, sysid: int, *, clock, world, targets: list, **kw):
        super().__init__(sysid, clock=clock, targets=targets, **kw)
        self.world = world
        self.telemetry = StreamServer(self, self.STREAMS, min_interval_s=STATION_MIN_INTERVAL_S)
        self.commands = CommandServer(self)
        self.telemetry.serve_commands(self.commands)
        self.telemetry.provide(mavlink.MAVLINK_MSG_ID_HEARTBEAT, self._heartbeat_msg)
        self.telemetry.provide(mavlink.MAVLINK_MSG_ID_SYS_STATUS, self._sys_status_msg)

    commands_received = property(lambda self: self.commands.received)
    acks_sent = property(lambda self: self.commands.acks_sent)

    def _heartbeat_msg(self):
        return heartbeat_msg(
            self.mav,
            self.MAV_TYPE,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED,
            px4_custom_mode(*MODE_LOITER),
            mavlink.MAV_STATE_ACTIVE,
        )

    def _sys_status_msg(self):
        s = mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        return self.mav.sys_status_encode(s, s, s, 100, 24000, 100, 100, 0, 0, 0, 0, 0, 0)

    def _position_msg(self, xyz):
        lat, lon, h = self.world.geodesy.to_geodetic(*xyz)
        return self.mav.global_position_int_encode(
            self.time_boot_ms(),
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(h * 1000)),
            int(round(xyz[2] * 1000)),
            0,
            0,
            0,
            0,
        )


class Airship(Station):
    NAME = "airship"
    MAV_TYPE = mavlink.MAV_TYPE_AIRSHIP
    STREAMS = {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0,
    }

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.telemetry.provide(
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, lambda: self._position_msg(self.world.scenario.airship_xyz)
        )


class GerGateway(Station):
    """One system for the whole GER network (J may exceed the usable system ids)."""

    NAME = "ger-gateway"
    MAV_TYPE = mavlink.MAV_TYPE_GROUND_ROVER
    STREAMS = {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
        mavlink.MAVLINK_MSG_ID_RESCUE_SLOT_STATUS: 2.0,
        mavlink.MAVLINK_MSG_ID_RESCUE_GER_STATUS: 0.5,
        mavlink.MAVLINK_MSG_ID_RESCUE_SUBAREA: 0.5,
        mavlink.MAVLINK_MSG_ID_RESCUE_OBSTACLE: 0.2,
    }

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        w, t = self.world, self.telemetry
        t.provide(mavlink.MAVLINK_MSG_ID_RESCUE_SLOT_STATUS, lambda: w.slot_status_msg(self.mav, self.time_boot_ms()))
        t.provide(mavlink.MAVLINK_MSG_ID_RESCUE_GER_STATUS, lambda: w.ger_status_msgs(self.mav, self.time_boot_ms()))
        t.provide(mavlink.MAVLINK_MSG_ID_RESCUE_SUBAREA, lambda: w.subarea_msgs(self.mav))
        t.provide(mavlink.MAVLINK_MSG_ID_RESCUE_OBSTACLE, lambda: w.obstacle_msgs(self.mav))
        # a new slot: its availability and visits go out at once
        t.watch(
            lambda: w.world.slot,
            (
                mavlink.MAVLINK_MSG_ID_RESCUE_SLOT_STATUS,
                mavlink.MAVLINK_MSG_ID_RESCUE_GER_STATUS,
                mavlink.MAVLINK_MSG_ID_RESCUE_SUBAREA,
            ),
        )
