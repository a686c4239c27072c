"""The MCAP recorder, read back by the independent Python `mcap` reader: every channel, raw
MAVLink byte-exact (pymavlink-packed, CRC checked on the way back), a SIGKILLed writer, cut and
garbage files, UDP re-send, and the live Foxglove WebSocket view with a minimal real client.

No timing is asserted; every wait polls with a deadline.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from pymavlink.dialects.v20 import common

from mavlink_bridge.recorder import Recorder, RecordingError
from mavlink_bridge.recorder_bench import bench_recorder
from mavlink_bridge.replay import iter_raw, resend, summarise

REPO = Path(__file__).resolve().parents[1]


def read_all(path: Path) -> list[tuple[str, str | None, object]]:
    """(topic, schema name, decoded message) for every message, via a seeking reader and the
    file's own schemas; JSON channels decode to dicts."""
    out = []
    factory = DecoderFactory()
    decoders: dict[int, object] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                value = json.loads(message.data)
            else:
                if channel.id not in decoders:
                    decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                value = decoders[channel.id](message.data)
            out.append((channel.topic, schema.name if schema else None, value))
    return out


def mavlink_frames() -> list[bytes]:
    """A few real MAVLink 2 frames of different types and systems, packed by pymavlink."""
    frames = []
    for sysid in (1, 2):
        mav = common.MAVLink(None, srcSystem=sysid, srcComponent=1)
        msgs = [
            common.MAVLink_heartbeat_message(
                common.MAV_TYPE_QUADROTOR,
                common.MAV_AUTOPILOT_PX4,
                common.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                0,
                common.MAV_STATE_ACTIVE,
                3,
            ),
            common.MAVLink_global_position_int_message(1000, 473977418, 85455939, 550000, 50000, 120, -40, 3, 9000),
            common.MAVLink_attitude_message(1000, 0.1, -0.2, 1.5, 0.01, 0.02, 0.03),
        ]
        for msg in msgs:
            frames.append(bytes(msg.pack(mav)))
            mav.seq = (mav.seq + 1) % 256
    return frames


def test_round_trip_every_method(tmp_path):
    path = tmp_path / "run.mcap"
    t0 = 1_700_000_000.0
    with Recorder(path, metadata={"scenario": "tiny", "seed": "0"}) as rec:
        rec.raw("uav0", "rx", b"\x01\x02\x03", t=t0)
        rec.raw("uav0", "tx", b"\x04\x05", t=t0 + 0.1)
        rec.raw("uav1", "rx", b"\x06", t=t0 + 0.2)
        rec.json(
            "/controller/decisions",
            {
                "slot": 0,
                "area": [1, 2],
                "target": [0, 3],
                "target_name": ["ger0", "airship"],
                "local_share": [0.25, 1.0],
            },
            t=t0 + 0.3,
        )
        rec.json("/controller/latency", {"slot": 0, "latency_s": [0.5, None], "success": [True, False]}, t=t0 + 0.4)
        rec.json("/controller/latency", {"slot": 1, "latency_s": [1.0, 2.0], "success": [True, True]}, t=t0 + 0.5)
        rec.json("/custom", {"nan": float("nan"), "n": 3}, t=t0 + 0.55)
        rec.location("uav0", 47.397742, 8.545594, 550.0, t=t0 + 0.6)
        rec.scene(
            obstacles=[(100.0, 200.0, 30.0, 80.0)],
            subareas=[(0, 0, 500, 500), (500, 0, 1000, 500)],
            gers=[(10.0, 20.0, 0.0), (30.0, 40.0, 1.0)],
            trajectories={"uav0": [(0, 0, 50), (10, 0, 50), (20, 5, 50)]},
            t=t0 + 0.7,
        )
        rec.transforms(
            {"uav0": (1.0, 2.0, 50.0, 0.0, 0.0, 0.7071068, 0.7071068), "uav1": (-1.0, 0.0, 40.0, 0.0, 0.0, 0.0, 1.0)},
            t=t0 + 0.8,
        )
        rec.log("warning", "uav1 link lost", t=t0 + 0.9)
        assert rec.counts == {("uav0", "rx"): 1, ("uav0", "tx"): 1, ("uav1", "rx"): 1}

    msgs = read_all(path)
    schemas = {topic: schema for topic, schema, _ in msgs}
    assert schemas.pop("/custom").startswith("schema-")  # schemaless JSON: the SDK names it
    assert schemas == {
        "/mavlink/raw": "rescue.MavlinkFrame",
        "/controller/decisions": "rescue.ControllerDecisions",
        "/controller/latency": "rescue.ControllerLatency",
        "/uav0/fix": "foxglove.LocationFix",
        "/scene": "foxglove.SceneUpdate",
        "/tf": "foxglove.FrameTransforms",
        "/events": "foxglove.Log",
    }
    by_topic: dict[str, list] = {}
    for topic, _, value in msgs:
        by_topic.setdefault(topic, []).append(value)

    raw = by_topic["/mavlink/raw"]
    assert [
        (f.data, f.link, f.DESCRIPTOR.enum_types_by_name["Direction"].values_by_number[f.direction].name) for f in raw
    ] == [(b"\x01\x02\x03", "uav0", "RX"), (b"\x04\x05", "uav0", "TX"), (b"\x06", "uav1", "RX")]
    assert raw[1].time_unix_nano == 1_700_000_000_100_000_000

    assert by_topic["/controller/decisions"][0]["target_name"] == ["ger0", "airship"]
    assert by_topic["/controller/latency"][0]["latency_s"] == [0.5, None]
    assert by_topic["/custom"] == [{"nan": None, "n": 3}]  # NaN is not JSON: written as null

    (fix,) = by_topic["/uav0/fix"]
    assert (fix.latitude, fix.longitude, fix.altitude, fix.frame_id) == (47.397742, 8.545594, 550.0, "uav0")
    assert fix.timestamp.seconds == 1_700_000_000 and abs(fix.timestamp.nanos - 600_000_000) < 1000

    (scene,) = by_topic["/scene"]
    entities = {e.id: e for e in scene.entities}
    assert set(entities) == {"obstacles", "subareas", "gers", "trajectory/uav0"}
    assert all(e.frame_id == "map" for e in scene.entities)
    cyl, halo = entities["obstacles"].cylinders  # the true solid, and its disc legible at zone scale
    assert (cyl.pose.position.x, cyl.pose.position.y, cyl.pose.position.z) == (100.0, 200.0, 40.0)
    assert (cyl.size.x, cyl.size.y, cyl.size.z) == (60.0, 60.0, 80.0)
    assert (halo.pose.position.x, halo.pose.position.y) == (100.0, 200.0) and halo.size.x >= 60.0
    assert halo.color.a < cyl.color.a
    outlines = entities["subareas"].lines
    assert len(outlines) == 2
    assert [(p.x, p.y) for p in outlines[1].points] == [(500, 0), (1000, 0), (1000, 500), (500, 500)]
    red, green = entities["gers"].cubes
    assert (red.color.r, red.color.g) == (1.0, 0.0) and (green.color.r, green.color.g) == (0.0, 1.0)
    (strip,) = entities["trajectory/uav0"].lines
    assert [(p.x, p.y, p.z) for p in strip.points] == [(0, 0, 50), (10, 0, 50), (20, 5, 50)]

    (tf,) = by_topic["/tf"]
    assert [(x.parent_frame_id, x.child_frame_id) for x in tf.transforms] == [("map", "uav0"), ("map", "uav1")]
    assert (tf.transforms[0].translation.z, tf.transforms[0].rotation.w) == (50.0, pytest.approx(0.7071068))

    (event,) = by_topic["/events"]
    assert (event.message, event.name, event.level) == ("uav1 link lost", "controller", 3)  # WARNING

    summary = summarise(path)
    assert summary["complete"] is True and summary["error"] is None
    assert summary["frames"] == {"uav0": {"rx": 1, "tx": 1}, "uav1": {"rx": 1, "tx": 0}}
    assert summary["vehicles"] == ["uav0"]
    assert summary["decisions"] == 1
    assert summary["mean_latency_s"] == pytest.approx((0.5 + 1.0 + 2.0) / 3)
    assert summary["start_time"] == pytest.approx(t0) and summary["duration_s"] == pytest.approx(0.9)
    assert summary["topics"]["/controller/latency"] == 2 and summary["messages"] == 11
    assert summary["metadata"] == {"rescue-ctl": {"scenario": "tiny", "seed": "0"}}


def test_pymavlink_frames_recorded_and_parsed_back_with_valid_crc(tmp_path):
    path = tmp_path / "mav.mcap"
    frames = mavlink_frames()
    with Recorder(path) as rec:
        for i, frame in enumerate(frames):
            rec.raw(f"uav{i % 2}", "rx" if i % 3 else "tx", frame)
    back = list(iter_raw(path))
    assert [f.data for f in back] == frames
    parser = common.MAVLink(None)
    parsed = [m for f in back for m in parser.parse_buffer(f.data)]
    assert [m.get_type() for m in parsed] == ["HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE"] * 2
    assert [m.get_srcSystem() for m in parsed] == [1, 1, 1, 2, 2, 2]
    assert parsed[1].lat == 473977418 and parser.total_receive_errors == 0
    # sysids come from received frames only: frames 0 and 3 (one per system) were sent
    assert summarise(path)["sysids"] == [1, 2]


def test_several_threads_write_one_file(tmp_path):
    path = tmp_path / "threads.mcap"
    n, links = 2000, ["uav0", "uav1", "uav2", "uav3"]
    with Recorder(path) as rec:

        def work(link: str) -> None:
            for i in range(n):
                rec.raw(link, "rx", link.encode() + i.to_bytes(4, "little"))
                if i % 100 == 0:
                    rec.json("/controller/queues", {"slot": i, "queue_wh": [float(i)], "energy_wh": [1.0]})
                    rec.location(link, 47.0, 8.0, 500.0 + i)

        threads = [threading.Thread(target=work, args=(link,)) for link in links]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        assert rec.counts == {(link, "rx"): n for link in links}
    summary = summarise(path)
    assert summary["complete"] and summary["frames"] == {link: {"rx": n, "tx": 0} for link in links}
    per_link = {}
    for f in iter_raw(path):
        per_link.setdefault(f.link, []).append(int.from_bytes(f.data[-4:], "little"))
    assert per_link == {link: list(range(n)) for link in links}  # each thread's order kept, nothing lost


def test_bad_arguments_and_use_after_close(tmp_path):
    rec = Recorder(tmp_path / "a.mcap")
    with pytest.raises(RecordingError, match="direction"):
        rec.raw("uav0", "up", b"x")
    with pytest.raises(RecordingError, match="level"):
        rec.log("loud", "x")
    with pytest.raises(RecordingError, match="object"):
        rec.json("/x", [1, 2])  # type: ignore[arg-type]
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(RecordingError, match="closed"):
        rec.raw("uav0", "rx", b"x")
    with pytest.raises(RecordingError, match="exists"):
        Recorder(tmp_path / "a.mcap")
    with pytest.raises(RecordingError, match="flush_s"):
        Recorder(tmp_path / "b.mcap", flush_s=0)


WRITER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from mavlink_bridge.recorder import Recorder
    rec = Recorder(Path(sys.argv[1]), flush_s=float(sys.argv[2]))
    i = 0
    while True:  # never flushes or closes by itself: only the timer puts data on disk
        rec.raw("uav0", "rx", bytes([0xFD, 1, 0, 0, i % 256, 1, 1, 0, 0, 0, i % 256, 0, 0]))
        rec.json("/controller/latency", {"slot": i, "latency_s": [0.25]})
        i += 1
        if i == 50:
            print("50", flush=True)
        time.sleep(0.01)
""")


def test_sigkill_leaves_file_readable_up_to_last_flush(tmp_path):
    path, flush_s = tmp_path / "killed.mcap", 0.3
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path), str(flush_s)], stdout=subprocess.PIPE, cwd=REPO, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "50"
        # At ~100 frames/s a 1 MiB chunk takes minutes to fill, so frames seen on disk while the
        # writer runs got there through the flush timer.
        deadline, seen = time.monotonic() + 30, 0
        while time.monotonic() < deadline:
            seen = sum(d["rx"] for d in summarise(path)["frames"].values())
            if seen >= 50:
                break
            time.sleep(flush_s / 2)
        assert seen >= 50, "the flush timer never put the frames on disk"
        time.sleep(2.5 * flush_s)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL

    summary = summarise(path)
    frames = summary["frames"]["uav0"]["rx"]
    assert frames >= seen > 0
    assert summary["complete"] is False and "\n" not in summary["error"]
    assert summary["topics"]["/controller/latency"] in (frames - 1, frames, frames + 1)
    assert summary["mean_latency_s"] == pytest.approx(0.25)
    assert [f.data[4] for f in iter_raw(path)] == [i % 256 for i in range(frames)]  # a clean prefix
    assert summary["sysids"] == [1]


def _record_big(path: Path, n: int) -> list[bytes]:
    """n distinct frames, enough to span several 1 MiB chunks."""
    frames = [os.urandom(60) for _ in range(n)]
    with Recorder(path) as rec:
        for frame in frames:
            rec.raw("uav0", "rx", frame)
    return frames


def test_truncated_copy_and_garbage(tmp_path):
    path = tmp_path / "full.mcap"
    frames = _record_big(path, 40_000)
    data = path.read_bytes()
    assert summarise(path)["complete"] is True

    for cut in (len(data) // 2, len(data) - 40):
        short = tmp_path / f"cut-{cut}.mcap"
        short.write_bytes(data[:cut])
        summary = summarise(short)
        got = summary["frames"].get("uav0", {"rx": 0})["rx"]
        assert summary["complete"] is False and summary["error"] and "\n" not in summary["error"]
        assert 0 < got <= len(frames)
        assert [f.data for f in iter_raw(short)] == frames[:got]
    # a cut inside the summary keeps every message
    assert got == len(frames)

    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(flipped))
    summary = summarise(bad)
    assert summary["complete"] is False and summary["error"]

    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(RecordingError, match="not an MCAP recording") as err:
        summarise(garbage)
    assert "\n" not in str(err.value)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match="empty"):
        summarise(empty)
    with pytest.raises(RecordingError):
        resend(garbage, "127.0.0.1", 9, speed=math.inf)


def _receive(sock: socket.socket, count: int) -> list[bytes]:
    got = []
    sock.settimeout(10)
    while len(got) < count:
        got.append(sock.recv(65535))
    return got


def test_resend_is_byte_identical(tmp_path):
    path = tmp_path / "resend.mcap"
    frames = mavlink_frames()
    t0 = time.time()
    with Recorder(path) as rec:
        for i, frame in enumerate(frames):
            rec.raw("uav0", "rx", frame, t=t0 + 0.02 * i)
        rec.raw("uav0", "tx", b"\xfe\x00tx-only", t=t0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        port = sink.getsockname()[1]
        assert resend(path, "127.0.0.1", port, speed=math.inf) == len(frames)
        assert _receive(sink, len(frames)) == frames
        assert resend(path, "127.0.0.1", port, speed=4.0) == len(frames)  # timed path, 25 ms total
        assert _receive(sink, len(frames)) == frames
        assert resend(path, "127.0.0.1", port, speed=math.inf, direction="tx") == 1
        assert _receive(sink, 1) == [b"\xfe\x00tx-only"]
    with pytest.raises(RecordingError, match="speed"):
        resend(path, "127.0.0.1", port, speed=0)


class _WsClient:
    """Just enough of RFC 6455 to speak the Foxglove WebSocket protocol: text and binary frames."""

    def __init__(self, port: int, protocol: str = "foxglove.sdk.v1"):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: {protocol}\r\n\r\n"
            ).encode()
        )
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self.buf += self.sock.recv(4096)
        head, _, self.buf = self.buf.partition(b"\r\n\r\n")
        self.status = head.split(b"\r\n")[0].decode()
        self.headers = {
            k.strip().lower(): v.strip()
            for k, _, v in (line.decode().partition(":") for line in head.split(b"\r\n")[1:])
        }

    def _read(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("server closed the connection")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def recv(self) -> tuple[int, bytes]:
        b0, b1 = self._read(2)
        n = b1 & 0x7F
        if n == 126:
            n = int.from_bytes(self._read(2), "big")
        elif n == 127:
            n = int.from_bytes(self._read(8), "big")
        return b0 & 0x0F, self._read(n)

    def send_text(self, text: str) -> None:
        payload, mask = text.encode(), os.urandom(4)
        n = len(payload)
        head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + n.to_bytes(2, "big"))
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))

    def close(self) -> None:
        self.sock.close()


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_live_view_serves_the_recorded_channels(tmp_path):
    port = _free_tcp_port()
    path = tmp_path / "live.mcap"
    with Recorder(path, live_port=port) as rec:
        assert rec.live_port == port
        client = _WsClient(port)
        try:
            assert client.status.startswith("HTTP/1.1 101")
            channels: dict[str, int] = {}
            deadline = time.monotonic() + 10
            while not {"/mavlink/raw", "/scene", "/tf", "/events"} <= set(channels):
                assert time.monotonic() < deadline
                opcode, payload = client.recv()
                if opcode == 1:
                    msg = json.loads(payload)
                    if msg["op"] == "advertise":
                        channels |= {c["topic"]: c["id"] for c in msg["channels"]}
            client.send_text(
                json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels["/events"]}]})
            )
            # Subscriptions land asynchronously: log until the message comes back.
            received = None
            while received is None:
                assert time.monotonic() < deadline
                rec.log("info", "hello live view")
                client.sock.settimeout(0.2)
                try:
                    while True:
                        opcode, payload = client.recv()
                        if opcode == 2 and payload[0] == 0x01:  # binary MessageData
                            received = payload
                            break
                except TimeoutError:
                    pass
            assert int.from_bytes(received[1:5], "little") == 7  # our subscription id
            assert b"hello live view" in received[13:]
        finally:
            client.close()
    assert any(t == "/events" and v.message == "hello live view" for t, _, v in read_all(path))
    with socket.socket() as s:  # the server let go of its port
        deadline = time.monotonic() + 10
        while True:
            try:
                s.bind(("127.0.0.1", port))
                break
            except OSError:
                assert time.monotonic() < deadline
                time.sleep(0.1)


def test_live_port_in_use_is_a_clear_error(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        with pytest.raises(RecordingError, match="live view on port"):
            Recorder(tmp_path / "x.mcap", live_port=busy.getsockname()[1])


def test_bench_reports_a_positive_ratio():
    (figure,) = bench_recorder(quick=True)
    assert set(figure) >= {"name", "value", "unit", "anchor", "ratio", "target"}
    assert figure["value"] > 0 and figure["anchor"] > 0 and figure["ratio"] > 0
    assert figure["target"] == "≥ 0.8×"


def _snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


def _panels(node) -> list[str]:
    """Panel ids in a react-mosaic tree (a panel id, or {first, second, direction, ...})."""
    if isinstance(node, str):
        return [node]
    return _panels(node["first"]) + _panels(node["second"])


LICHTBLICK_KEYS = {"map": {"center"}}
"""Panel keys Lichtblick reads that the foxglove-sdk model lacks: the Map panel's `center` (its own
default layout sets `"center": {"lat": …, "lon": …}` beside `zoomLevel`)."""


@pytest.mark.parametrize("uavs", [3, 10])
def test_layout_files_are_consistent_with_foxglove_schema(uavs):
    """docs/foxglove-layout.json (3 UAVs) and -10.json: Foxglove's exported layout shape (configById +
    mosaic tree), what `mavlink_bridge.foxglove_layout` builds; each panel config uses only keys the
    foxglove-sdk layout model knows for that panel, plus both apps' title keys."""
    import foxglove.layouts as fl

    from mavlink_bridge.foxglove_layout import FILES
    from mavlink_bridge.foxglove_layout import layout as build

    layout = json.loads(FILES[uavs].read_text())
    assert layout == build(uavs), "regenerate with: python -m mavlink_bridge.foxglove_layout"
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    configs = layout["configById"]
    in_tabs = [tab["layout"] for pid, cfg in configs.items() if pid.startswith("Tab!") for tab in cfg["tabs"]]
    assert sorted(_panels(layout["layout"]) + in_tabs) == sorted(configs)

    known = {
        "map": fl.MapConfig,
        "3D": fl.ThreeDeeConfig,
        "Plot": fl.PlotConfig,
        "RosOut": fl.LogConfig,
        "RawMessages": fl.RawMessagesConfig,
    }
    kinds = {pid.split("!")[0] for pid in configs}
    assert kinds == set(known) | {"Tab"}
    for pid, cfg in configs.items():
        assert cfg["foxglovePanelTitle"] == cfg["lichtblickPanelTitle"], pid
        kind = pid.split("!")[0]
        if kind == "Tab":
            continue
        fields = {f.name for f in dataclasses.fields(known[kind])} | LICHTBLICK_KEYS.get(kind, set())
        assert {_snake(k) for k in cfg} - {"foxglove_panel_title", "lichtblick_panel_title"} <= fields, pid
        for series in cfg.get("paths", []):
            assert {_snake(k) for k in series} <= {f.name for f in dataclasses.fields(fl.PlotSeries)}

    text = json.dumps(layout)
    for topic in (
        "/uav0/fix",
        "/scene",
        "/scene/fleet",
        "/controller/latency.latency_s",
        "/controller/queues.queue_wh",
        "/controller/queues.energy_wh",
        "/controller/queues.budget_wh",
        "/controller/latency.completion",
        "/controller/decisions.local_share",
        "/events",
        "/mavlink/raw",
        "/mavlink/decoded",
        "/controller/summary",
    ):
        assert topic in text
    assert f"latency_s[{uavs - 1}]" in text and f"latency_s[{uavs}]" not in text
    assert configs["3D!scene"]["followTf"] == "map"
    assert configs["RawMessages!decisions"]["diffEnabled"] is True  # each slot against the one before
    # every JSON path the plots read is a field of the topic's schema
    from mavlink_bridge.recorder import JSON_SCHEMAS

    for pid, cfg in configs.items():
        for series in cfg.get("paths", []):
            topic, _, field = series["value"].partition(".")
            assert field.split("[")[0] in JSON_SCHEMAS[topic]["properties"], series["value"]
