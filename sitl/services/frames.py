"""MAVLink coordinate frames and the NaN convention of command and mission-item parameters."""

from __future__ import annotations

import math

from mavlink_bridge.dialect import rescue as mavlink

GLOBAL_FRAMES_AMSL = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT}
GLOBAL_FRAMES_REL = {
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,  # flat ground: terrain == home
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
GLOBAL_FRAMES = GLOBAL_FRAMES_AMSL | GLOBAL_FRAMES_REL


def finite(v) -> bool:
    """A usable parameter value: MAVLink sends NaN (or garbage) for "not given"."""
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False
