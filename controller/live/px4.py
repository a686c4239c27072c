"""PX4 (`--autopilot px4`) or ArduCopter (`--autopilot ardupilot`) SITL instances as the UAVs'
autopilots: their homes and their start-up.

The checks of the command line's `--autopilot`, `--px4` and `--ardupilot` are
`controller.cli.autopilot`'s; here is what the live run needs once they passed: the scenario's
start positions as the instances' homes, and the instances started for the length of a block.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Optional


def homes_geodetic(scn) -> list[tuple[float, float, float]]:
    """Each UAV's start (`uav_start_positions`) as PX4's home: latitude, longitude, ground altitude AMSL."""
    from sitl.model.geodesy import Geodesy
    from sitl.model.world import uav_start_positions

    z = scn.zone
    geo = Geodesy(z.origin_lat, z.origin_lon, z.origin_alt_m)
    return [geo.to_geodetic(float(x), float(y), 0.0) for x, y in uav_start_positions(scn)]


def px4_sitl(build: Optional[Path], scn, speedup: float, family: str = "px4"):
    """The PX4 (`family` "px4") or ArduCopter ("ardupilot") instances for the UAVs of `scn` from `build`,
    not yet started (None without a build)."""
    if build is None:
        return None
    if family == "ardupilot":
        from sitl.ardupilot import ArduPilotSitl

        return ArduPilotSitl(build, homes_geodetic(scn), speed=speedup, v_max=scn.uav.v_max)
    from sitl.px4 import Px4Sitl

    return Px4Sitl(build, homes_geodetic(scn), speed=speedup, v_max=scn.uav.v_max)


@contextlib.contextmanager
def px4_autopilots(build: Optional[Path], scn, speedup: float, family: str = "px4"):
    """PX4 or ArduCopter instances for the UAVs of `scn` while the block runs (nothing when `build` is
    None); one that does not start, or never holds a position, raises `sitl.px4.Px4Error` or
    `sitl.ardupilot.ArduPilotError` (the build is not usable: the command line answers it as bad input)."""
    px4 = px4_sitl(build, scn, speedup, family)
    if px4 is None:
        yield None
        return
    with px4:
        yield px4
