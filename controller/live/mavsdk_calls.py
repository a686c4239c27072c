"""The live controller's calls into MAVSDK: its log lines routed to the recording, retried calls with
one-line errors, a leg as MissionRaw items, and the private loopback ports MAVSDK listens on."""

from __future__ import annotations

import asyncio
import socket

import numpy as np

from mavlink_bridge.dialect import rescue as mavlink


class LiveError(RuntimeError):
    """The live run could not go on (a system never appeared, a slot timed out, every peer went silent)."""


def route_mavsdk_logs(recorder) -> None:
    """MAVSDK's own log lines go to the recording's /events (name "mavsdk"), not to the terminal."""
    from mavsdk.logging import LogLevel, log_subscribe

    levels = {LogLevel.WARN: "warning", LogLevel.ERROR: "error"}

    def handler(level, message, file, line) -> bool:
        recorder.log(levels.get(level, "info"), message, name="mavsdk")
        return True

    log_subscribe(handler)


async def retry(call, what: str, tries: int = 5):
    """Await a MAVSDK call up to `tries` times (10 s each): MAVSDK gives up on a transfer after its own few
    retries, which a lossy link exhausts now and then (every call used here may be repeated safely)."""
    last = None
    for _ in range(tries):
        try:
            return await asyncio.wait_for(call(), 10.0)
        except Exception as exc:  # MAVSDK raises its own error types per plugin
            last = exc
            await asyncio.sleep(0.2)
    raise LiveError(f"could not {what}: {reason(last)}")


def reason(exc: Exception) -> str:
    """A MAVSDK error's result and the call that failed, without its parameters (raw item reprs)."""
    result, origin = getattr(exc, "result", None), getattr(exc, "origin", None)
    if result is not None and origin is not None:
        return f"{getattr(result, 'name', result)} ({origin})"
    return str(exc) or type(exc).__name__


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def leg_items(geodesy, altitude_m: float, path: np.ndarray, speed: float) -> list:
    """A leg (ENU path, m; speed, m/s) as MissionRaw items: DO_CHANGE_SPEED, then a waypoint at each
    distinct point after the first, at `altitude_m` above home."""
    from mavsdk.asyncio.plugins.mission_raw import MissionItem

    nan = float("nan")
    items = [
        MissionItem(
            0,
            mavlink.MAV_FRAME_MISSION,
            mavlink.MAV_CMD_DO_CHANGE_SPEED,
            1,
            1,
            1.0,
            float(max(speed, 0.1)),
            -1.0,
            0.0,
            0,
            0,
            nan,
            0,
        )
    ]
    pts = [path[0]]
    for p in path[1:]:
        if np.hypot(*(p - pts[-1])) > 0.01:
            pts.append(p)
    for p in pts[1:] if len(pts) > 1 else pts:
        lat, lon, _ = geodesy.to_geodetic(float(p[0]), float(p[1]), 0.0)
        items.append(
            MissionItem(
                len(items),
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                mavlink.MAV_CMD_NAV_WAYPOINT,
                0,
                1,
                0.0,
                1.0,
                0.0,
                nan,
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                float(altitude_m),
                0,
            )
        )
    return items
