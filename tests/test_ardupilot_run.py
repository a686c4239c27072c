"""`rescue-ctl run --sitl --autopilot ardupilot`: the rescue mission flown by ArduCopter SITL instances.

One run of `px4-tiny` (within ArduCopter's default WPNAV_SPEED of 10 m/s) at speed-up 5, two slots:
it exits 0, its recording holds ArduPilot's own HEARTBEATs (autopilot ARDUPILOTMEGA) from every UAV
and the payload components' results, its decisions equal the slot model's on both slots, and no
ArduCopter process outlives it.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from ardupilot_build import ardupilot_build

from mavlink_bridge.contract import AUTOPILOT_COMPID, PAYLOAD_COMPID
from mavlink_bridge.dialect import rescue as mavlink
from mavlink_bridge.replay import iter_raw

pytestmark = [pytest.mark.interop, pytest.mark.slow]


def _ardupilot_processes() -> list[str]:
    out = subprocess.run(["pgrep", "-af", "bin/arducopter"], capture_output=True, text=True).stdout
    return [ln for ln in out.splitlines() if "rescue-ardupilot-" in ln]


@pytest.fixture(scope="module")
def ardupilot_run(tmp_path_factory):
    build = ardupilot_build()
    if _ardupilot_processes():
        pytest.skip("an ArduPilot SITL of another rescue-ctl run is up on this host (instances 0, 1 are taken)")
    record = tmp_path_factory.mktemp("ardupilot") / "run.mcap"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "run",
            "--sitl",
            "--autopilot",
            "ardupilot",
            "--ardupilot",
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
        timeout=540,
    )
    return {"proc": proc, "record": record}


def test_the_run_exits_0_and_leaves_no_ardupilot_behind(ardupilot_run):
    proc = ardupilot_run["proc"]
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    assert _ardupilot_processes() == []


def test_decisions_equal_the_slot_models_on_both_slots(ardupilot_run):
    out = json.loads(ardupilot_run["proc"].stdout)
    slots, model = out["summary"]["slots"], out["slot_model"]
    assert len(slots) == len(model) == 2
    for live, m in zip(slots, model):
        assert (live["areas"], live["target"], live["local_share"]) == (m["area"], m["target"], m["local_share"])
        assert all(live["success"])


def test_the_recording_holds_ardupilots_heartbeats_and_the_payload_results(ardupilot_run):
    beats, others, results = set(), set(), set()
    for fr in iter_raw(ardupilot_run["record"], "rx"):
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        for m in p.parse_buffer(fr.data) or []:
            t, key = m.get_type(), (fr.link, m.get_srcSystem(), m.get_srcComponent())
            if t == "HEARTBEAT" and key[2] == AUTOPILOT_COMPID:
                (beats if m.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA else others).add(key)
            elif t == "RESCUE_OFFLOAD_RESULT":
                results.add(key)
    for i in range(2):
        autopilot = (f"uav{i}", i + 1, AUTOPILOT_COMPID)
        assert autopilot in beats and autopilot not in others
        assert (f"uav{i}", i + 1, PAYLOAD_COMPID) in results
