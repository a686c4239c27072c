"""Upload a 4-waypoint mission to UAV 0 of a running `rescue-ctl sitl` through MAVSDK."""
import asyncio, math
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

async def main():
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection("udpin://0.0.0.0:14540")
        system = await sdk.first_autopilot(timeout_s=10.0)
        tel = TelemetryAsync(system)
        for _ in range(100):
            home = await tel.home()
            if math.isfinite(home.latitude_deg) and home.latitude_deg != 0:
                break
            await asyncio.sleep(0.1)
        items = []
        for i, (dn, de) in enumerate([(200, 0), (200, 200), (0, 200), (0, 0)]):
            lat = home.latitude_deg + dn / 111_320.0
            lon = home.longitude_deg + de / (111_320.0 * math.cos(math.radians(home.latitude_deg)))
            items.append(MissionItem(seq=i, frame=6, command=16, current=int(i == 0), autocontinue=1,
                                     param1=0.0, param2=1.0, param3=0.0, param4=float("nan"),
                                     x=round(lat * 1e7), y=round(lon * 1e7), z=30.0, mission_type=0))
        await MissionRawAsync(system).upload_mission(items)
        print("uploaded", len(items), "waypoints")

asyncio.run(main())
