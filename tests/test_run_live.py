"""`rescue-ctl run --sitl` end to end, as a user runs it: the CLI in a subprocess starts the
SITL as its child, flies the tiny scenario through real MAVLink over UDP (MAVSDK and
pymavlink) and writes an MCAP recording, read back here with the mcap reader.

Each run uses free ports (the UAV API links P + i, the gateway P − 10, the airship P − 9)
and a ground-station socket of its own; nothing is mocked.
"""

from __future__ import annotations

import json
import os
import re
import resource
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from ports import free_port_block

from controller.live.liveness import LOST_AFTER_S
from mavlink_bridge.dialect import rescue as mavlink
from mavlink_bridge.replay import iter_raw, summarise
from sitl.model.scenario import load

pytestmark = [pytest.mark.slow, pytest.mark.interop]

REQUIRED_TOPICS = {
    "/mavlink/raw",
    "/mavlink/decoded",
    "/uav0/fix",
    "/uav1/fix",
    "/scene",
    "/tf",
    "/controller/decisions",
    "/controller/queues",
    "/controller/latency",
    "/events",
}


class GroundStation(threading.Thread):
    """A UDP socket where the SITL's systems stream their GCS copy; parses everything."""

    def __init__(self):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.msgs: list = []
        self.stop = threading.Event()

    def run(self):
        parser = mavlink.MAVLink(None, 255, 190)
        parser.robust_parsing = True
        while not self.stop.is_set():
            r, _, _ = select.select([self.sock], [], [], 0.1)
            while r:
                try:
                    data, _ = self.sock.recvfrom(65535)
                except BlockingIOError:
                    break
                self.msgs += [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]

    def close(self):
        self.stop.set()
        self.join(2)
        self.sock.close()


def _run_cmd(tmp: Path, *extra: str, base: int, gcs: str = "none", record: Path | None = None) -> list[str]:
    return [
        sys.executable,
        "-m",
        "controller.cli",
        "run",
        "--sitl",
        "--scenario",
        "tiny",
        "--policy",
        "greedy",
        "--base-port",
        str(base),
        "--gcs",
        gcs,
        "--record",
        str(record or tmp / "run.mcap"),
        *extra,
    ]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("run")
    base = free_port_block(above=4, below=10)
    gcs = GroundStation()
    gcs.start()
    try:
        proc = subprocess.run(
            _run_cmd(tmp, "--slots", "2", "--speedup", "100", "--json", base=base, gcs=f"127.0.0.1:{gcs.port}"),
            capture_output=True,
            text=True,
            timeout=240,
        )
    finally:
        gcs.close()
    return {
        "proc": proc,
        "out": json.loads(proc.stdout) if proc.returncode == 0 else None,
        "record": tmp / "run.mcap",
        "base": base,
        "gcs": gcs.msgs,
    }


def test_run_sitl_tiny_exits_0_and_prints_the_recording(tiny_run):
    proc = tiny_run["proc"]
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tiny_run["out"]
    assert out["error"] is None and out["record"] == str(tiny_run["record"])
    assert [s["slot"] for s in out["summary"]["slots"]] == [0, 1]
    assert "Traceback" not in proc.stderr


def _topics(path: Path) -> dict:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()  # a closed recording is indexed
        schemas = {
            cid: summary.schemas[ch.schema_id].name
            for cid, ch in summary.channels.items()
            if ch.schema_id in summary.schemas
        }
        return {ch.topic: schemas.get(cid) for cid, ch in summary.channels.items()}


def test_recording_has_the_required_topics_and_schemas(tiny_run):
    topics = _topics(tiny_run["record"])
    assert REQUIRED_TOPICS <= set(topics), sorted(topics)
    assert topics["/uav0/fix"] == "foxglove.LocationFix"
    assert topics["/scene"] == "foxglove.SceneUpdate"
    assert topics["/tf"] in ("foxglove.FrameTransforms", "foxglove.FrameTransform")
    assert topics["/events"] == "foxglove.Log"
    assert topics["/mavlink/raw"] == "rescue.MavlinkFrame"


def test_every_raw_frame_parses_with_a_valid_crc_and_counts_match_both_sides(tiny_run):
    out, base = tiny_run["out"], tiny_run["base"]
    counts: dict = {}
    for fr in iter_raw(tiny_run["record"]):
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        msgs = p.parse_buffer(fr.data) or []
        assert msgs and all(m.get_type() != "BAD_DATA" for m in msgs), (fr.link, fr.direction, fr.data.hex())
        assert p.total_receive_errors == 0
        c = counts.setdefault(fr.link, {"rx": 0, "tx": 0})
        c[fr.direction] += len(msgs)
    stats = out["sitl_stats"]
    addr = {
        "uav0": ("uav1", base),
        "uav1": ("uav2", base + 1),
        "ger-gateway": ("ger-gateway201", base - 10),
        "airship": ("airship200", base - 9),
    }
    for link, (node, port) in addr.items():
        key = f"127.0.0.1:{port}"
        nodes = [node, "payload" + node[3:]] if node.startswith("uav") else [node]  # a UAV: two components
        # what the SITL sent to the controller's link = what the recording holds as received …
        assert counts[link]["rx"] == sum(stats[n]["tx_frames"].get(key, 0) for n in nodes), link
        # … and what the controller sent = what the SITL received from it
        assert counts[link]["tx"] == sum(stats[n]["rx_frames"].get(key, 0) for n in nodes), link
        assert all(stats[n]["rx_bad"] == 0 for n in nodes)
    assert counts["uav0"]["tx"] > 0 and counts["ger-gateway"]["rx"] > 0
    assert out["summary"]["frames"] == {k: v for k, v in counts.items()}


def test_decisions_channel_matches_the_summary_and_the_slot_model(tiny_run):
    out = tiny_run["out"]
    with open(tiny_run["record"], "rb") as f:
        rows = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/controller/decisions"])]
    slots = out["summary"]["slots"]
    assert [r["slot"] for r in rows] == [s["slot"] for s in slots]
    for r, s in zip(rows, slots):
        assert (r["area"], r["target"], r["local_share"]) == (s["areas"], s["target"], s["local_share"])
    # the same scenario, seed and policy in the slot model: identical decisions; latency and
    # energy within 0.5 % (the live run integrates the flown track and the rate per physics step)
    for s, m in zip(slots, out["slot_model"]):
        assert s["areas"] == m["area"] and s["target"] == m["target"]
        np.testing.assert_allclose(s["local_share"], m["local_share"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(s["latency_s"], m["latency_s"], rtol=5e-3)
        np.testing.assert_allclose(s["energy_wh"], m["energy_wh"], rtol=5e-3)
    summ = summarise(tiny_run["record"])
    assert summ["complete"] and summ["decisions"] == len(slots)
    assert summ["mean_latency_s"] == pytest.approx(out["summary"]["mean_latency_s"])


def test_ground_station_sees_every_vehicle_and_the_current_mission(tiny_run):
    msgs = tiny_run["gcs"]
    beats = {(m.get_srcSystem(), m.get_srcComponent()): m.type for m in msgs if m.get_type() == "HEARTBEAT"}
    assert beats.get((1, 1)) == beats.get((2, 1)) == mavlink.MAV_TYPE_QUADROTOR
    assert beats.get((1, 191)) == beats.get((2, 191)) == mavlink.MAV_TYPE_ONBOARD_CONTROLLER  # the payloads
    beats = {s: t for (s, c), t in beats.items() if c == 1}
    assert beats.get(200) == mavlink.MAV_TYPE_AIRSHIP and beats.get(201) == mavlink.MAV_TYPE_GROUND_ROVER
    assert {m.get_srcSystem() for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"} >= {1, 2}
    assert {m.get_srcSystem() for m in msgs if m.get_type() == "MISSION_CURRENT" and m.total > 0} == {1, 2}


def test_fault_injection_replans_and_finishes(tmp_path):
    base = free_port_block(above=4, below=10)
    proc = subprocess.run(
        _run_cmd(tmp_path, "--slots", "3", "--speedup", "100", "--fail", "uav1@slot1", "--json", base=base),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    s = out["summary"]
    # declared lost once silent for LOST_AFTER_S, at the slot it fell silent in (not a wall-clock race)
    assert set(s["lost"]) == {"uav1"} and s["lost"]["uav1"]["silent_s"] >= LOST_AFTER_S
    assert s["lost"]["uav1"]["slot"] == 1
    assert [r["alive"] for r in s["slots"]] == [[True, True], [True, False], [True, False]]
    assert s["slots"][0]["latency_s"][1] is not None  # uav1's last result still arrived
    assert all(r["latency_s"][0] is not None for r in s["slots"])  # uav0 flew every slot
    areas = [r["areas"][0] for r in s["slots"]] + [s["slots"][0]["areas"][1]]
    assert len(set(areas)) == len(areas)  # the Hungarian step kept sending uav0 to new subareas
    with open(tmp_path / "run.mcap", "rb") as f:
        events = [m.data for _, _, m in make_reader(f).iter_messages(topics=["/events"])]
    assert any(b"uav1 lost" in e for e in events)


def _start_long_run(tmp_path: Path, sigint=signal.SIG_DFL) -> tuple[subprocess.Popen, Path]:
    """A run at speed-up 10, returned once frames are on disk. By default with SIGINT as a
    terminal's foreground job has it; `sigint=signal.SIG_IGN` as a shell without job control
    starts a background job (and as pytest may pass it on)."""
    record = tmp_path / "long.mcap"
    proc = subprocess.Popen(
        _run_cmd(tmp_path, "--speedup", "10", base=free_port_block(above=4, below=10), record=record),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        process_group=0,
        preexec_fn=lambda: signal.signal(signal.SIGINT, sigint),
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # until frames are on disk (the recorder flushes every 2 s)
        time.sleep(0.5)
        if record.exists() and record.stat().st_size > 20_000:
            try:
                if summarise(record)["frames"].get("uav0", {}).get("rx", 0) > 50:
                    return proc, record
            except Exception:
                pass
    os.killpg(proc.pid, signal.SIGKILL)
    pytest.fail("the run never flushed frames to its recording")


def test_kill_9_midway_leaves_a_file_readable_up_to_its_last_flush(tmp_path):
    proc, record = _start_long_run(tmp_path)
    before = summarise(record)["frames"]["uav0"]["rx"]
    time.sleep(2.5)
    os.killpg(proc.pid, signal.SIGKILL)  # the run and its SITL child
    proc.wait(10)
    s = summarise(record)
    assert not s["complete"] and s["error"]
    assert s["frames"]["uav0"]["rx"] >= before > 0
    assert {"/mavlink/raw", "/uav0/fix", "/events"} <= set(s["topics"])


def test_ctrl_c_stops_everything_and_still_closes_the_recording(tmp_path):
    proc, record = _start_long_run(tmp_path)
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the process group, as in a terminal
    _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr
    s = summarise(record)
    assert s["complete"] and s["error"] is None
    with open(record, "rb") as f:
        events = [m.data for _, _, m in make_reader(f).iter_messages(topics=["/events"])]
    assert any(b"interrupted" in e for e in events)


def _children(pid: int) -> list[int]:
    """The processes whose parent is `pid` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_end_a_run_as_ctrl_c_does(tmp_path, sig):
    """`kill`, `timeout`, systemd and a closed terminal: the recording finished and indexed, the SITL
    stopped, one line, exit 128 + the signal. SIGINT ignored, as in a shell's background job."""
    proc, record = _start_long_run(tmp_path, sigint=signal.SIG_IGN)
    sitl = _children(proc.pid)
    assert sitl, "the run has no SITL child"
    proc.send_signal(sig)  # to the controller alone
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, stderr[-2000:]
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1] == f"rescue-ctl: run stopped by {sig.name}"
    with open(record, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.channel_message_counts
    assert not [pid for pid in sitl if Path(f"/proc/{pid}").exists()]


def test_a_recording_that_cannot_be_written_stops_once_and_the_run_flies_on(tmp_path):
    """A file-size limit (`ulimit -f`) reached mid-run: one line about the recording, no
    traceback and no message per dropped frame, the whole run's summary, exit 1, and the file
    readable up to the failure."""
    record, limit = tmp_path / "cut.mcap", 150_000  # a whole tiny run records about 400 kB
    proc = subprocess.run(
        _run_cmd(tmp_path, "--speedup", "100", base=free_port_block(above=4, below=10), record=record),
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)),
    )
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and "error logging message" not in proc.stderr
    about = [line for line in proc.stderr.splitlines() if "recording" in line and not line.startswith("run: scenario")]
    assert len(about) == 1 and "file-size limit" in about[0] and "rescue-ctl recover" in about[0], about
    assert f"over {load('tiny').episode.slots} slots" in proc.stdout
    assert record.stat().st_size <= limit
    s = summarise(record)
    assert not s["complete"] and s["frames"]["uav0"]["rx"] > 0


@pytest.mark.parametrize(
    "args, needle",
    [
        (["run"], "exactly one of --sitl or --connect"),
        (["run", "--sitl", "--fail", "uav9@slot1", "--scenario", "tiny"], "uav0…uav1"),
        (["run", "--sitl", "--fail", "bogus"], "uavN@slotK"),
        (["run", "--sitl", "--fail", "uav1@slot3", "--scenario", "tiny"], "flies slots 0…2"),
        (["run", "--sitl", "--fail", "uav1@slot1", "--scenario", "tiny", "--slots", "1"], "flies slots 0…0"),
        (["run", "--sitl", "--policy", "oracle"], "oracle"),
        (["run", "--sitl", "--policy", "no/such.pt"], "checkpoint"),
        (["run", "--sitl", "--speedup", "0"], "--speedup"),
        (["run", "--connect", "tcp://x"], "udpin://HOST:PORT"),
        (["replay", "no-such-file.mcap"], "no such file"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, needle):
    proc = subprocess.run([sys.executable, "-m", "controller.cli", *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr


def test_existing_recording_is_never_overwritten(tmp_path):
    rec = tmp_path / "keep.mcap"
    rec.write_bytes(b"precious")
    proc = subprocess.run(
        [sys.executable, "-m", "controller.cli", "run", "--sitl", "--record", str(rec)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "already exists" in proc.stderr
    assert rec.read_bytes() == b"precious"


def test_replay_summarises_and_resends_the_recording(tiny_run):
    rec = tiny_run["record"]
    proc = subprocess.run(
        [sys.executable, "-m", "controller.cli", "replay", str(rec), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["decisions"] == 2 and s["vehicles"] == ["uav0", "uav1"]
    assert s["frames"] == tiny_run["out"]["summary"]["frames"]
    # re-sent to a ground station: every received frame, byte for byte
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    # --speed inf sends faster than a busy machine lets this test read: room for the whole recording
    gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(5)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "replay",
            str(rec),
            "--to",
            f"127.0.0.1:{gcs.getsockname()[1]}",
            "--speed",
            "inf",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    want = [fr.data for fr in iter_raw(rec, "rx")]
    got = []
    try:
        while len(got) < len(want):
            got.append(gcs.recv(65535))
    except socket.timeout:
        pass
    proc.wait(30)
    gcs.close()
    assert proc.returncode == 0 and got == want


def test_run_connect_flies_against_a_sitl_started_by_hand(tmp_path):
    """The controller listens on the HOST of udpin://HOST:PORT: 127.0.0.2, a loopback address apart from the
    127.0.0.1 the links use by default, which the SITL sends to with --api-host."""
    base = free_port_block(above=4, below=10)
    sitl = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "sitl",
            "--scenario",
            "tiny",
            "--speedup",
            "100",
            "--base-port",
            str(base),
            "--gcs",
            "none",
            "--api-host",
            "127.0.0.2",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    _set_param_before_the_controller(base, b"MIS_TAKEOFF_ALT", 10.0)  # uav0 takes off to 10 m, not H
    # the controller's own waits run on the SITL's clock (100x here), so it fails well inside this timeout
    try:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "controller.cli",
                "run",
                "--connect",
                f"udpin://127.0.0.2:{base}",
                "--scenario",
                "tiny",
                "--policy",
                "greedy",
                "--slots",
                "1",
                "--record",
                str(tmp_path / "c.mcap"),
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=240,
        )
    finally:
        sitl.send_signal(signal.SIGTERM)
        _, sitl_err = sitl.communicate(timeout=20)
    assert proc.returncode == 0, proc.stderr[-3000:] + "\n--- SITL ---\n" + sitl_err[-2000:]
    out = json.loads(proc.stdout)
    # Unless MAVSDK itself wrote MIS_TAKEOFF_ALT = H, uav0 stopped low (at 10 m, or at 0.5 m where
    # MAVSDK put its altitude in param7) and was sent on up to H; either way the leg was flown at H.
    parser = mavlink.MAVLink(None)
    sdk_set_alt = any(
        m.get_type() == "PARAM_SET" and m.param_id == "MIS_TAKEOFF_ALT"
        for fr in iter_raw(tmp_path / "c.mcap", "tx")
        if fr.link == "uav0"
        for m in parser.parse_buffer(fr.data) or []
    )
    assert sdk_set_alt or re.search(r"uav0 holds at (10\.0|0\.5) m after take-off: climbing to 50 m", proc.stderr)
    assert [s["slot"] for s in out["summary"]["slots"]] == [0]
    assert out["summary"]["slots"][0]["areas"] == out["slot_model"][0]["area"]
    assert sitl.returncode == 0


def _set_param_before_the_controller(base: int, name: bytes, value: float) -> None:
    """Set a parameter of uav0 over pymavlink on the API port, then free the port for the controller."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.2", base))
    sock.settimeout(20)
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    _, addr = sock.recvfrom(65535)  # any frame of uav0 tells where it listens
    sends, sent = 0, 0.0
    while True:
        if time.monotonic() - sent > 0.5:  # PARAM_SET again until its PARAM_VALUE comes back
            assert sends < 200, f"uav0 never confirmed {name.decode()} after {sends} PARAM_SETs"
            sock.sendto(mav.param_set_encode(1, 1, name, value, mavlink.MAV_PARAM_TYPE_REAL32).pack(mav), addr)
            sends, sent = sends + 1, time.monotonic()
        data, _ = sock.recvfrom(65535)
        msgs = mav.parse_buffer(data) or []
        if any(m.get_type() == "PARAM_VALUE" and m.param_id == name.decode() and m.param_value == value for m in msgs):
            break
    sock.close()
