"""The Foxglove / Lichtblick layouts of a run's recording, built in code so that the per-UAV series
follow the fleet size: `docs/foxglove-layout.json` (3 UAVs, the default scenario) and
`docs/foxglove-layout-10.json` (10 UAVs, the `large` preset).

    python -m mavlink_bridge.foxglove_layout        # rewrites both files

The shape is what both apps' **Export layout** writes and **Import layout from file…** reads:
`configById` (panel id `Type!name` → config), a react-mosaic `layout` tree, `globalVariables`,
`userNodes`, `playbackConfig`. Each panel carries its title under both keys, because Foxglove
reads `foxglovePanelTitle` and Lichtblick `lichtblickPanelTitle`.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pymap3d

from .foxglove_scene import PALETTE

DOCS = Path(__file__).resolve().parents[1] / "docs"
FILES = {3: DOCS / "foxglove-layout.json", 10: DOCS / "foxglove-layout-10.json"}
ORIGIN = (25.2736, 110.2900)
"""Latitude and longitude of the zone's south-west corner in both presets (`[zone] origin_lat`,
`origin_lon`; the default's, which `large` keeps)."""
MAP_PX = 400
"""The height in pixels the Map panel's framing assumes: its share of a 1920 × 1200 window."""


def _hex(i: int) -> str:
    r, g, b = PALETTE[i % len(PALETTE)]
    return "#{:02x}{:02x}{:02x}".format(*(round(c * 255) for c in (r, g, b)))


def _title(text: str) -> dict:
    return {"foxglovePanelTitle": text, "lichtblickPanelTitle": text}


def _series(path: str, label: str, color: str) -> dict:
    return {"value": path, "label": label, "color": color, "enabled": True, "timestampMethod": "receiveTime"}


def _plot(title: str, series: list[dict], unit: str, **extra) -> dict:
    config = {
        **_title(title),
        "paths": series,
        "xAxisVal": "timestamp",
        "showLegend": True,
        # beside the plot, not over it: a floating legend covers half of a small plot
        "legendDisplay": "left",
        "sidebarDimension": 240,
        "showPlotValuesInLegend": True,
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "isSynced": True,
        "yAxisLabel": unit,
        "minYValue": 0,
        **extra,
    }
    return {k: v for k, v in config.items() if v is not None}


def _per_uav(topic: str, field: str, uavs: int) -> list[dict]:
    """One series per UAV, labelled by its name alone (the panel's title names the field and its
    unit), so that the legend beside the plot has room for the value at the playhead."""
    return [_series(f"{topic}.{field}[{i}]", f"uav{i}", _hex(i)) for i in range(uavs)]


def _raw(topic: str, diff: bool = False) -> dict:
    return {
        "topicPath": topic,
        "diffEnabled": diff,
        "diffMethod": "previous message" if diff else "custom",
        "diffTopicPath": "",
        "showFullMessageForDiff": False,
    }


def _split(direction: str, first, second, percent: float) -> dict:
    return {"direction": direction, "first": first, "second": second, "splitPercentage": percent}


def map_view(origin: tuple[float, float], width_m: float, height_m: float, px: int = MAP_PX) -> tuple[dict, int]:
    """The Map panel's centre (the zone's centre as latitude and longitude) and the largest whole
    zoom level (Leaflet's, 256-pixel Web Mercator tiles) at which the zone's larger side fits in
    `px` pixels."""
    lat, lon, _ = pymap3d.enu2geodetic(width_m / 2, height_m / 2, 0.0, origin[0], origin[1], 0.0)
    metres_per_px_at_zoom_0 = 2 * math.pi * 6_378_137 / 256 * math.cos(math.radians(float(lat)))
    zoom = math.floor(math.log2(metres_per_px_at_zoom_0 * px / max(width_m, height_m)))
    return {"lat": round(float(lat), 6), "lon": round(float(lon), 6)}, zoom


def layout(uavs: int, zone_m: float = 50_000.0, origin: tuple[float, float] = ORIGIN) -> dict:
    """The layout for a fleet of `uavs` over a square zone of side `zone_m` whose south-west corner
    is at `origin` (latitude, longitude): the 3D camera and the Map panel frame the whole zone."""
    half = zone_m / 2
    centre, zoom = map_view(origin, zone_m, zone_m)
    configs = {
        "3D!scene": {
            **_title("Scene (frame map, ENU m)"),
            "followTf": "map",
            "followMode": "follow-none",
            "cameraState": {
                "distance": 1.3 * zone_m,
                "perspective": True,
                "phi": 35,
                "thetaOffset": 0,
                "target": [0, 0, 0],
                "targetOffset": [half, half, 0],
                "targetOrientation": [0, 0, 0, 1],
                "fovy": 45,
                "near": 1,
                "far": 20 * zone_m,
            },
            "scene": {
                "enableStats": False,
                "backgroundColor": "#15171c",
                "labelScaleFactor": 1,
                # preloading: a seek shows every frame at its time (and the app asks for it);
                # no connector lines from map to each UAV frame, whose arrows /scene/fleet draws
                "transforms": {"showLabel": False, "lineWidth": 0, "enablePreloading": True},
            },
            "transforms": {"frame:map": {"visible": True}},
            "topics": {
                "/scene": {"visible": True, "showOutlines": True},
                "/scene/fleet": {"visible": True, "showOutlines": False},
            },
            "layers": {},
        },
        "map!uavs": {
            **_title("UAV fixes"),
            "layer": "map",
            # a fixed view: without a centre the panel centres on the first fix (a home at the
            # zone's foot) and, live, before any fix arrives, on latitude 0, longitude 0
            "center": centre,
            "zoomLevel": zoom,
            "disabledTopics": [],
            "topicColors": {f"/uav{i}/fix": _hex(i) for i in range(uavs)},
        },
        "Plot!latency": _plot(
            "Task latency per UAV (s; 0 where no result)", _per_uav("/controller/latency", "latency_s", uavs), "s"
        ),
        "Plot!energy": _plot(
            "Energy per slot vs budget Ē_u (Wh)",
            _per_uav("/controller/queues", "energy_wh", uavs)
            + [_series("/controller/queues.budget_wh", "budget Ē_u", "#000000")],
            "Wh",
        ),
        # no fixed y minimum: queues that stay at 0 (within budget) then draw mid-panel, not on the axis
        "Plot!queues": _plot(
            "Energy queue per UAV (Wh)", _per_uav("/controller/queues", "queue_wh", uavs), "Wh", minYValue=None
        ),
        "Plot!completion": _plot(
            "Task completion rate (so far)",
            [_series("/controller/latency.completion", "completion", "#9467bd")],
            "share",
            maxYValue=1.05,
        ),
        "Plot!share": _plot(
            "Local share ς per UAV", _per_uav("/controller/decisions", "local_share", uavs), "share", maxYValue=1
        ),
        "RosOut!events": {**_title("Events"), "topicToRender": "/events", "searchTerms": [], "minLogLevel": 1},
        "Tab!mavlink": {
            **_title("Messages"),
            "activeTabIdx": 0,
            "tabs": [
                {"title": "Decisions", "layout": "RawMessages!decisions"},
                {"title": "Local share", "layout": "Plot!share"},
                {"title": "MAVLink decoded", "layout": "RawMessages!decoded"},
                {"title": "MAVLink raw", "layout": "RawMessages!raw"},
                {"title": "Summary", "layout": "RawMessages!summary"},
            ],
        },
        "RawMessages!decisions": {
            **_title("Decisions (diff with the previous slot)"),
            **_raw("/controller/decisions", diff=True),
        },
        "RawMessages!decoded": {**_title("MAVLink decoded"), **_raw("/mavlink/decoded")},
        "RawMessages!raw": {**_title("MAVLink raw"), **_raw("/mavlink/raw")},
        "RawMessages!summary": {**_title("Run summary"), **_raw("/controller/summary")},
    }
    plots = _split(
        "column",
        _split("column", "Plot!latency", "Plot!energy", 50),
        _split("column", "Plot!queues", "Plot!completion", 50),
        50,
    )
    tree = _split(
        "row",
        _split("column", "3D!scene", "map!uavs", 58),
        _split("column", plots, _split("row", "RosOut!events", "Tab!mavlink", 60), 62),
        56,
    )
    return {
        "configById": configs,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": tree,
    }


def main(argv: list[str] | None = None) -> None:
    for uavs, path in FILES.items():
        path.write_text(json.dumps(layout(uavs), indent=2, ensure_ascii=False) + "\n")
        print(path, file=sys.stderr)


if __name__ == "__main__":
    main()
