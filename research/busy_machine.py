"""Diagnostic (docs/bench.md, "A busy machine"): live runs with CPU hogs beside them.

For each scenario, N runs of `rescue-ctl run --sitl --policy greedy --slots 2` with K pure-Python
busy loops beside (more than this machine's cores): the exit code, whether any UAV was lost,
whether every slot's decisions (areas, targets, shares) equal the slot model's for the same seed,
the SITL's achieved speed-up, and the largest gap between two HEARTBEATs of any one system as the
controller received them (from the recording).

    .venv/bin/python research/busy_machine.py [--scenario default large] [--runs 5] [--hogs 4]
        [--speedup 200] [--autopilot builtin|px4] [--px4 DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

from mavlink_bridge.dialect import rescue as mavlink
from mavlink_bridge.replay import iter_raw


def heartbeat_gaps(record: Path) -> tuple[str, float]:
    """(system/component, seconds) of the largest gap between two received HEARTBEATs of one system."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    last: dict = {}
    gap: dict = defaultdict(float)
    for frame in iter_raw(record, "rx"):
        t = frame.time_ns / 1e9
        for m in parser.parse_buffer(frame.data) or []:
            if m.get_type() != "HEARTBEAT":
                continue
            key = f"{m.get_srcSystem()}/{m.get_srcComponent()}"
            if key in last:
                gap[key] = max(gap[key], t - last[key])
            last[key] = t
    return max(gap.items(), key=lambda kv: kv[1], default=("-", 0.0))


def one_run(scenario: str, args, out: Path, k: int) -> dict:
    record = out / f"{scenario}-{k}.mcap"
    cmd = [sys.executable, "-m", "controller.cli", "run", "--sitl", "--scenario", scenario, "--policy", "greedy",
           "--slots", "2", "--speedup", f"{args.speedup:g}", "--gcs", "none", "--record", str(record), "--json"]  # fmt: skip
    if args.autopilot != "builtin":
        cmd += ["--autopilot", args.autopilot, "--px4", args.px4]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    row = {"scenario": scenario, "run": k, "exit": proc.returncode}
    try:
        res = json.loads(proc.stdout)
        s = res["summary"]
        live = [(r["areas"], r["target"], r["local_share"]) for r in s["slots"]]
        model = [(m["area"], m["target"], m["local_share"]) for m in res["slot_model"]]
        row.update(lost=sorted(s["lost"]), same=live == model and bool(live), speed=round(s["sim_speed"], 1))
        if res["error"]:
            row["error"] = res["error"]
    except (json.JSONDecodeError, KeyError, TypeError):
        row.update(error=proc.stderr.strip().splitlines()[-1:] or ["?"])
    if record.exists():
        row["gap"] = heartbeat_gaps(record)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["default", "large"])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--hogs", type=int, default=4)
    ap.add_argument("--speedup", type=float, default=200.0)
    ap.add_argument("--autopilot", default="builtin")
    ap.add_argument("--px4", default="../shared/px4-sitl")
    args = ap.parse_args()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.hogs)]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for scenario in args.scenario:
                for k in range(args.runs):
                    print(json.dumps(one_run(scenario, args, Path(tmp), k)), flush=True)
    finally:
        for h in hogs:
            h.kill()


if __name__ == "__main__":
    main()
