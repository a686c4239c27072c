"""What a Foxglove-family user sees: recordings and the live view opened in the shared Lichtblick
build (../shared/lichtblick) in headless Chromium, with the shipped layout.

Two `view.py` runs (a complete default run, and a run killed with SIGKILL and then
recovered) and one live connection driven here with Playwright. Skips with one line where
Chromium, Playwright or the shared viewer is missing.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
from pathlib import Path

import numpy as np
import pytest

from mavlink_bridge.replay import summarise
from tests.ports import free_port_block

pytestmark = [pytest.mark.slow, pytest.mark.interop]

ROOT = Path(__file__).resolve().parents[1]
VIEWER = Path(os.environ.get("RESCUE_LICHTBLICK", ROOT.parent / "shared" / "lichtblick"))
LAYOUT = ROOT / "docs" / "foxglove-layout.json"
UAVS = 3  # the default scenario's fleet, which the shipped layout plots
ALLOWED_ALERTS = (
    "High frequency topics detected",
    "The current data source has one or more topics with message frequency higher than 60Hz",
)


def _chromium() -> str | None:
    for cand in (
        os.environ.get("CHROMIUM"),
        shutil.which("chromium"),
        shutil.which("chromium-browser"),
        shutil.which("google-chrome"),
        "/usr/bin/chromium",
    ):
        if cand and Path(cand).exists():
            return cand
    return None


def _missing() -> str | None:
    if not (VIEWER / "view.py").is_file() or not (VIEWER / "app" / "index.html").is_file():
        return f"no Lichtblick viewer at {VIEWER} (view.py and app/)"
    if importlib.util.find_spec("playwright") is None:
        return "Playwright is not installed (pip install 'playwright>=1.40,<2'; never `playwright install`)"
    if _chromium() is None:
        return "no Chromium (apt-get install -y chromium)"
    return None


if (_why := _missing()) is not None:
    pytest.skip(_why, allow_module_level=True)


def _run_cmd(record: Path, base: int, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "controller.cli",
        "run",
        "--sitl",
        "--speedup",
        "100",
        "--gcs",
        "none",
        "--base-port",
        str(base),
        "--record",
        str(record),
        *extra,
    ]


def _view(record: Path, out: Path, *extra: str) -> dict:
    proc = subprocess.run(
        [
            sys.executable,
            str(VIEWER / "view.py"),
            str(record),
            str(LAYOUT),
            str(out),
            "--chromium",
            _chromium(),
            "--settle",
            "8",
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=420,
        cwd=ROOT,
    )
    summary = json.loads((out / "summary.json").read_text())
    summary["rc"], summary["log"] = proc.returncode, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary["text"] = (out / "panels.txt").read_text() if (out / "panels.txt").exists() else ""
    return summary


def _unexpected(alerts: list[str]) -> list[str]:
    return [a for a in alerts if not a.startswith(ALLOWED_ALERTS)]


def _sidebar_counts(text: str) -> dict[str, int]:
    """{topic: message count} from the Topics sidebar's text (topic, schema, rate, count lines)."""
    part = text.split("===== sidebar topics =====", 1)[-1].split("=====", 1)[0]
    lines = [ln.strip() for ln in part.splitlines() if ln.strip()]
    counts = {}
    for i, ln in enumerate(lines):
        if ln.startswith("/") and i + 3 < len(lines) and re.fullmatch(r"[\d,]+", lines[i + 3]):
            counts[ln] = int(lines[i + 3].replace(",", ""))
    return counts


@pytest.fixture(scope="module")
def viewed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("viewer")
    record = tmp / "run.mcap"
    proc = subprocess.run(
        _run_cmd(record, free_port_block(above=4, below=10)), capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return {"record": record, "view": _view(record, tmp / "view"), "out": tmp / "view"}


def test_every_panel_of_the_layout_is_found(viewed):
    v = viewed["view"]
    assert v["rc"] == 0 and v["panels_missing"] == [], v["log"]
    layout = json.loads(LAYOUT.read_text())
    # found may also hold the active tab's child panel, once it has rendered
    assert set(v["expected_panels"]) <= set(v["panels_found"]) <= set(layout["configById"])
    assert {
        "3D!scene",
        "map!uavs",
        "Plot!latency",
        "Plot!energy",
        "Plot!queues",
        "Plot!completion",
        "RosOut!events",
        "Tab!mavlink",
    } <= set(v["expected_panels"])


def test_no_alert_but_the_high_frequency_notice(viewed):
    v = viewed["view"]
    assert _unexpected(v["alerts"]) == [] and v["snackbars"] == [], v["alerts"]
    assert "Unsupported type" not in v["text"] and "without prior channel info" not in v["text"]


def _plot_text(text: str, pid: str) -> str:
    """A Plot panel's own text in panels.txt (its title, each series' label and legend value)."""
    for head in (f"===== {pid} =====", f"({pid.split('!')[1]}) =====", "(Local share) ====="):
        if head in text and (pid != "Plot!share" or "Local share" in head):
            return text.split(head, 1)[1].split("=====", 1)[0]
    raise AssertionError(f"{pid}: not in panels.txt")


def test_every_plot_has_data_points(viewed):
    """Each series of each Plot shows its value at the playhead in the legend (the layout turns on
    showPlotValuesInLegend), which it has only when a data point was plotted; and the panel's
    screenshot has its series' colours drawn beyond the legend's swatches."""
    from PIL import Image

    layout = json.loads(LAYOUT.read_text())["configById"]
    text = viewed["view"]["text"]
    for pid in [p for p in layout if p.startswith("Plot!")]:
        lines = [ln.strip() for ln in _plot_text(text, pid).splitlines() if ln.strip()]
        for series in layout[pid]["paths"]:
            assert series["label"] in lines, (pid, lines)
            value = lines[lines.index(series["label"]) + 1]
            assert re.fullmatch(r"-?[\d.]+(e-?\d+)?", value), (pid, series["label"], value)
        if pid == "Plot!share" or len(series_colors := layout[pid]["paths"]) < 2:
            # in a tab (captured after a click, maybe still drawing), or one thin antialiased line
            # whose pixels are mostly blends: the legend value above is the check there
            continue
        im = Image.open(viewed["out"] / f"panel-{pid.replace('!', '_')}.png").convert("RGB")
        rgb = [tuple(int(s["color"][k : k + 2], 16) for k in (1, 3, 5)) for s in series_colors]
        colors = [c for c in rgb if max(c) - min(c) > 60]  # the chromatic ones: black and grey are also text
        px = np.asarray(im, dtype=int).reshape(-1, 1, 3)
        drawn = int((np.abs(px - np.array(colors)).sum(axis=2) < 40).any(axis=1).sum())
        # an empty plot shows only the legend's swatches, about 52 pixels per series
        assert drawn > 52 * len(colors) + 60, f"{pid}: only {drawn} pixels in its series' colours"


def test_3d_panel_has_every_uavs_transform_and_the_scene_topics(viewed):
    text = viewed["view"]["text"]
    settings = text.split("===== settings of 3D!scene =====", 1)[1].split("=====", 1)[0]
    assert f"Transforms ({UAVS + 1})" in settings  # map and uav0 … uav2
    assert "/scene" in settings and "/scene/fleet" in settings
    counts = _sidebar_counts(text)
    assert counts["/tf"] == counts["/scene/fleet"] > 0  # one /tf message (every UAV) per fleet update
    s = summarise(viewed["record"])
    assert counts == s["topics"]  # the viewer reads every message of the file


def test_a_recovered_killed_recording_opens_with_every_flushed_message(tmp_path):
    record = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        _run_cmd(record, free_port_block(above=4, below=10)),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        process_group=0,
    )
    try:
        deadline = time.monotonic() + 240
        while not (record.exists() and summarise(record)["decisions"] >= 1):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.5)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the run and its SITL child, by their group id
        proc.wait(30)
    cut = summarise(record)
    assert not cut["complete"]
    fixed = tmp_path / "recovered.mcap"
    res = subprocess.run(
        [sys.executable, "-m", "controller.cli", "recover", str(record), "--out", str(fixed)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert res.returncode == 0, res.stderr
    v = _view(fixed, tmp_path / "view", "--no-panels", "--no-settings")
    assert v["rc"] == 0, v["log"]
    assert not any("Error initializing" in a for a in v["alerts"]) and _unexpected(v["alerts"]) == [], v["alerts"]
    assert _sidebar_counts(v["text"]) == cut["topics"]  # every message read from the cut file


def test_live_view_in_lichtblick_over_its_websocket_subprotocol(tmp_path):
    """Lichtblick offers only `foxglove.websocket.v1`; through `--live`'s port it connects, lists
    every channel with its schema before anything is written, and receives what is logged."""
    from playwright.sync_api import sync_playwright

    from mavlink_bridge.foxglove_scene import VehicleView
    from mavlink_bridge.recorder import Recorder

    spec = importlib.util.spec_from_file_location("lichtblick_view", VIEWER / "view.py")
    view = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(view)  # its static HTTP server for the app
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rec = Recorder(tmp_path / "live.mcap", live_port=port, vehicles=[f"uav{i}" for i in range(UAVS)])
    stop = threading.Event()

    def feed() -> None:
        i = 0
        while not stop.wait(0.2):
            rec.fleet({f"uav{u}": VehicleView((100.0 * i, 1000.0 * u, 50.0)) for u in range(UAVS)})
            rec.log("info", f"tick {i}")
            i += 1

    App = type("App", (view.Handler,), {"root": VIEWER / "app", "files": {}, "log_file": None})
    srv = view.start_server(App)
    url = f"http://127.0.0.1:{srv.server_address[1]}/?" + urllib.parse.urlencode(
        {"openIn": "web", "ds": "foxglove-websocket", "ds.url": f"ws://127.0.0.1:{port}"}
    )
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=_chromium(),
                headless=True,
                args=["--no-sandbox", "--disable-dev-shm-usage", "--enable-unsafe-swiftshader"],
            )
            try:
                page = browser.new_context(viewport={"width": 1600, "height": 1000}).new_page()
                page.goto(url)
                left = page.get_by_test_id("sidebar-left")
                page.wait_for_selector(
                    "[data-testid='left-sidebar-button'], [data-testid='sidebar-left']", timeout=60_000
                )
                if not left.is_visible():
                    page.get_by_test_id("left-sidebar-button").click()
                page.get_by_test_id("topics-left").first.click()
                # every channel is advertised before the first message
                page.wait_for_function("() => document.body.innerText.includes('/controller/summary')", timeout=60_000)
                threading.Thread(target=feed, daemon=True).start()
                deadline = time.monotonic() + 60
                while True:  # the default layout's 3D panel subscribes to /tf: its count must grow
                    counts = _sidebar_counts("===== sidebar topics =====\n" + left.inner_text())
                    if counts.get("/tf", 0) > 0:
                        break
                    assert time.monotonic() < deadline, left.inner_text()
                    page.wait_for_timeout(1000)
                text = left.inner_text()
                page.screenshot(path=str(tmp_path / "live.png"))
            finally:
                browser.close()
    finally:
        stop.set()
        srv.shutdown()
        rec.close()
    for topic, schema in [
        ("/controller/decisions", "rescue.ControllerDecisions"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/scene/fleet", "foxglove.SceneUpdate"),
        ("/uav2/fix", "foxglove.LocationFix"),
        ("/controller/summary", "rescue.ControllerSummary"),
    ]:
        assert f"{topic}\n{schema}" in text, text
