"""Upload a 4-waypoint square mission to UAV 0 of a running `rescue-ctl sitl` through MAVSDK.

    .venv/bin/python docs/examples/upload_square_mission.py [--port 14540]

`--port` is the UDP port MAVSDK listens on for UAV 0's API link (the SITL's base port,
`mavlink_bridge.contract.DEFAULT_BASE_PORT` unless `rescue-ctl sitl` was given another).
The square has 200 m sides, north then east of home, at 30 m.
"""

import argparse
import asyncio
import math

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from mavlink_bridge.contract import DEFAULT_BASE_PORT
from sitl.model.geodesy import Geodesy

SQUARE_NE_M = [(200, 0), (200, 200), (0, 200), (0, 0)]


async def main(port: int) -> None:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        tel = TelemetryAsync(system)
        for _ in range(100):  # home arrives with the first GPS fix
            home = await tel.home()
            if math.isfinite(home.latitude_deg) and home.latitude_deg != 0:
                break
            await asyncio.sleep(0.1)
        geo = Geodesy(home.latitude_deg, home.longitude_deg, 0.0)
        items = []
        for i, (dn, de) in enumerate(SQUARE_NE_M):
            lat, lon, _ = geo.to_geodetic(de, dn, 0.0)
            items.append(
                MissionItem(
                    seq=i,
                    frame=6,
                    command=16,
                    current=int(i == 0),
                    autocontinue=1,
                    param1=0.0,
                    param2=1.0,
                    param3=0.0,
                    param4=float("nan"),
                    x=round(lat * 1e7),
                    y=round(lon * 1e7),
                    z=30.0,
                    mission_type=0,
                )
            )
        await MissionRawAsync(system).upload_mission(items)
        print("uploaded", len(items), "waypoints")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--port",
        type=int,
        default=DEFAULT_BASE_PORT,
        help=f"UDP port of UAV 0's API link (default {DEFAULT_BASE_PORT})",
    )
    asyncio.run(main(ap.parse_args().port))
