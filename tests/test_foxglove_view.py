"""What the viewers need from a recording: one JSON-schema type per field, every channel advertised
from the start, the fleet scene and its single /tf message, the --live port for either subprotocol."""

from __future__ import annotations

import json
import math
import time

import pytest

from mavlink_bridge.recorder import Recorder
from tests.test_recorder import _free_tcp_port, _WsClient, read_all

_VIEWER_TYPES = {"boolean", "string", "number", "integer", "object", "array"}


def _one_type_everywhere(schema: dict, where: str) -> list[str]:
    """The places in `schema` that a viewer's JSON-schema parser (one type per field and per
    array item, as Lichtblick's and Foxglove's) refuses."""
    bad = []
    for name, prop in schema.get("properties", {}).items():
        at = f"{where}.{name}"
        kind = prop.get("type")
        if not isinstance(kind, str) or kind not in _VIEWER_TYPES:
            bad.append(f"{at}: {kind!r}")
        elif kind == "object":
            bad += _one_type_everywhere(prop, at)
        elif kind == "array":
            item = prop.get("items", {}).get("type")
            if not isinstance(item, str) or item not in _VIEWER_TYPES - {"array"}:
                bad.append(f"{at}[]: {item!r}")
            elif item == "object":
                bad += _one_type_everywhere(prop["items"], f"{at}[]")
    return bad


def test_json_schemas_have_one_type_per_field_and_array_item():
    from mavlink_bridge.recorder import JSON_SCHEMAS

    for topic, schema in JSON_SCHEMAS.items():
        assert schema["type"] == "object" and schema["title"].startswith("rescue."), topic
        assert _one_type_everywhere(schema, topic) == []
    assert JSON_SCHEMAS["/controller/summary"]["properties"]["rejected"]["type"] == "object"


def test_summary_message_has_no_nulls():
    from mavlink_bridge.recorder import summary_message

    summary = {
        "scenario": "tiny",
        "slots": [{"slot": 0, "latency_s": [1.5, None]}],
        "mean_latency_s": float("nan"),
        "rejected": {},
    }
    msg = summary_message(summary)
    assert msg["slots"][0]["latency_s"] == [1.5, 0.0] and msg["slots"][0]["answered"] == [True, False]
    assert (msg["mean_latency_s"], msg["answered"]) == (0.0, 1)
    assert "null" not in json.dumps(msg)


def test_every_channel_is_advertised_before_the_first_message(tmp_path):
    """A live client that connects before anything is written already sees every topic, so it
    is subscribed when slot 0's decisions and the first fixes are written."""
    port = _free_tcp_port()
    with Recorder(tmp_path / "early.mcap", live_port=port, vehicles=["uav0", "uav1"]):
        client = _WsClient(port)
        try:
            expected = {
                "/mavlink/raw",
                "/scene",
                "/tf",
                "/events",
                "/uav0/fix",
                "/uav1/fix",
                "/controller/decisions",
                "/controller/latency",
                "/controller/queues",
                "/controller/summary",
                "/mavlink/decoded",
            }
            topics: set[str] = set()
            deadline = time.monotonic() + 10
            while not expected <= topics:
                assert time.monotonic() < deadline
                opcode, payload = client.recv()
                if opcode == 1 and (msg := json.loads(payload))["op"] == "advertise":
                    topics |= {c["topic"] for c in msg["channels"]}
                    schemas = {c["topic"]: c.get("schemaName") for c in msg["channels"]}
                    assert schemas.get("/controller/summary", "rescue.ControllerSummary") == "rescue.ControllerSummary"
        finally:
            client.close()


def test_fleet_is_one_scene_and_one_transform_message_with_every_uav(tmp_path):
    from mavlink_bridge.foxglove_scene import VehicleView, marker_size

    path = tmp_path / "fleet.mcap"
    with Recorder(path, vehicles=["uav0", "uav1"]) as rec:
        rec.scene(
            subareas=[(0, 0, 25000, 50000), (25000, 0, 50000, 50000)],
            gers=[(100.0, 100.0, 0.5)],
            airship=(25000.0, 25000.0, 600.0),
        )
        rec.fleet(
            {
                "uav0": VehicleView(
                    (1000.0, 0.0, 50.0),
                    track=[(0.0, 0.0, 50.0)],
                    area=(0, 0, 25000, 50000),
                    link_to=(100.0, 100.0, 0.5),
                    label="uav0 → ger0",
                ),
                "uav1": VehicleView((30000.0, 5000.0, 50.0), track=[(30000.0, 0.0, 50.0)]),
            }
        )
    msgs = read_all(path)
    (tf,) = [v for t, _, v in msgs if t == "/tf"]
    assert [(x.child_frame_id, x.translation.x) for x in tf.transforms] == [("uav0", 1000.0), ("uav1", 30000.0)]
    # heading along the motion: uav0 flew +x (yaw 0), uav1 +y (yaw 90°)
    assert tf.transforms[0].rotation.w == pytest.approx(1.0)
    assert tf.transforms[1].rotation.z == pytest.approx(math.sin(math.pi / 4))
    (world,) = [v for t, _, v in msgs if t == "/scene"]
    assert {e.id for e in world.entities} == {"subareas", "gers", "airship"}
    (fleet,) = [v for t, _, v in msgs if t == "/scene/fleet"]
    ents = {e.id: e for e in fleet.entities}
    assert set(ents) == {"uav/uav0", "trajectory/uav0", "uav/uav1", "trajectory/uav1"}
    m = marker_size(50000.0)
    assert m == 500.0
    (arrow,) = ents["uav/uav0"].arrows
    assert arrow.shaft_length == 4 * m  # at zone scale
    assert [t.text for t in ents["uav/uav0"].texts] == ["uav0 → ger0"]
    assert ents["uav/uav0"].texts[0].scale_invariant and ents["uav/uav0"].texts[0].billboard
    (link,) = ents["uav/uav0"].lines
    assert [(p.x, p.y) for p in link.points] == [(1000.0, 0.0), (100.0, 100.0)]
    (served,) = ents["uav/uav0"].cubes
    assert (served.pose.position.x, served.size.y) == (12500.0, 50000.0) and served.color.a < 1
    assert not ents["uav/uav1"].lines and not ents["uav/uav1"].cubes
    assert [(p.x, p.y) for p in ents["trajectory/uav1"].lines[0].points] == [(30000.0, 0.0), (30000.0, 5000.0)]


def test_trajectories_are_thinned_keeping_both_ends():
    from mavlink_bridge.foxglove_scene import thin

    pts = list(range(10_000))
    out = thin(pts, keep=100)
    assert len(out) == 100 and out[0] == 0 and out[-1] == 9_999 and out == sorted(out)
    assert thin(pts[:5], keep=100) == pts[:5]


@pytest.mark.parametrize(
    "offered, answered",
    [
        ("foxglove.websocket.v1", "foxglove.websocket.v1"),  # Lichtblick, older Foxglove Studio
        ("foxglove.sdk.v1", "foxglove.sdk.v1"),  # current Foxglove
        ("foxglove.websocket.v1, foxglove.sdk.v1", "foxglove.sdk.v1"),
    ],
)
def test_live_view_takes_either_subprotocol_name(tmp_path, offered, answered):
    port = _free_tcp_port()
    with Recorder(tmp_path / "proto.mcap", live_port=port) as rec:
        client = _WsClient(port, offered)
        try:
            assert client.status.startswith("HTTP/1.1 101"), client.status
            assert client.headers["sec-websocket-protocol"] == answered
            opcode, payload = client.recv()
            assert opcode == 1 and json.loads(payload)["op"] == "serverInfo"
            rec.log("info", "still writing")
        finally:
            client.close()


@pytest.mark.parametrize("uavs", [3, 10])
def test_layout_frames_the_whole_zone_and_keeps_legends_off_the_plots(uavs):
    """The Map panel is centred on the zone's centre at a zoom where the 50 km zone fits the panel;
    every plot's legend stands beside it, not floating over it."""
    from mavlink_bridge.foxglove_layout import MAP_PX, ORIGIN, layout, map_view
    from sitl.model.geodesy import Geodesy
    from sitl.model.scenario import load

    zone = load("default" if uavs == 3 else "large").zone
    assert (zone.origin_lat, zone.origin_lon) == ORIGIN and zone.width_m == zone.height_m == 50_000
    configs = layout(uavs)["configById"]
    m = configs["map!uavs"]
    lat, lon, _ = Geodesy(zone.origin_lat, zone.origin_lon, 0.0).to_geodetic(25_000, 25_000, 0.0)
    assert m["center"] == pytest.approx({"lat": lat, "lon": lon}, abs=1e-5)
    assert (m["center"], m["zoomLevel"]) == map_view(ORIGIN, 50_000, 50_000)
    metres_per_px = 156_543.034 * math.cos(math.radians(lat)) / 2 ** m["zoomLevel"]
    assert MAP_PX / 2 < 50_000 / metres_per_px <= MAP_PX  # fits, and one zoom level more would not
    for pid, cfg in configs.items():
        if pid.startswith("Plot!"):
            assert cfg["legendDisplay"] in ("left", "top"), pid
