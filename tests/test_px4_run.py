"""`rescue-ctl run --sitl --autopilot px4`: the rescue mission flown by PX4 SITL instances (SIH quads).

One run of `px4-tiny` (a `tiny` within a PX4 quad's limits) at PX4's speed factor 5, two slots:
it exits 0, its recording holds PX4's own frames from every UAV (HEARTBEAT with autopilot PX4,
AUTOPILOT_VERSION of PX4 1.16, not the builtin's) and the payload components' results, its
decisions equal the slot model's on every slot, and no PX4 process outlives it.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from px4_build import px4_build

from mavlink_bridge.contract import AUTOPILOT_COMPID, PAYLOAD_COMPID
from mavlink_bridge.dialect import rescue as mavlink
from mavlink_bridge.replay import iter_raw

pytestmark = [pytest.mark.interop, pytest.mark.slow]

BUILTIN_UID = 0x52455343_00000000  # the builtin autopilot's uid prefix ("RESC")


def _px4_processes(build) -> list[str]:
    out = subprocess.run(["pgrep", "-af", "bin/px4 -d"], capture_output=True, text=True).stdout
    return [ln for ln in out.splitlines() if "rescue-px4-" in ln]


@pytest.fixture(scope="module")
def px4_run(tmp_path_factory):
    build = px4_build()
    if _px4_processes(build):
        pytest.skip("a PX4 SITL of another rescue-ctl run is up on this host (instances 0, 1 are taken)")
    record = tmp_path_factory.mktemp("px4") / "run.mcap"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "run",
            "--sitl",
            "--autopilot",
            "px4",
            "--px4",
            str(build),
            "--scenario",
            "px4-tiny",
            "--policy",
            "greedy",
            "--slots",
            "2",
            "--speedup",
            "5",
            "--gcs",
            "none",
            "--json",
            "--record",
            str(record),
        ],
        capture_output=True,
        text=True,
        timeout=420,
    )
    return {"proc": proc, "record": record, "build": build}


def test_the_run_exits_0_and_leaves_no_px4_behind(px4_run):
    proc = px4_run["proc"]
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    assert _px4_processes(px4_run["build"]) == []


def test_decisions_equal_the_slot_models_on_every_slot(px4_run):
    out = json.loads(px4_run["proc"].stdout)
    slots, model = out["summary"]["slots"], out["slot_model"]
    assert len(slots) == len(model) == 2
    for live, m in zip(slots, model):
        assert (live["areas"], live["target"], live["local_share"]) == (m["area"], m["target"], m["local_share"])
        assert all(live["success"])


def test_the_recording_holds_px4s_own_frames_and_the_payload_results(px4_run):
    beats, versions, results = set(), {}, set()
    for fr in iter_raw(px4_run["record"], "rx"):
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        for m in p.parse_buffer(fr.data) or []:
            t, key = m.get_type(), (fr.link, m.get_srcSystem(), m.get_srcComponent())
            if t == "HEARTBEAT" and m.autopilot == mavlink.MAV_AUTOPILOT_PX4:
                beats.add(key)
            elif t == "AUTOPILOT_VERSION":
                versions[key] = m
            elif t == "RESCUE_OFFLOAD_RESULT":
                results.add(key)
    for i in range(2):
        autopilot = (f"uav{i}", i + 1, AUTOPILOT_COMPID)
        assert autopilot in beats
        v = versions[autopilot]
        assert (v.flight_sw_version >> 24, (v.flight_sw_version >> 16) & 0xFF) == (1, 16)  # PX4 v1.16
        assert v.uid >> 32 != BUILTIN_UID >> 32
        assert (f"uav{i}", i + 1, PAYLOAD_COMPID) in results
