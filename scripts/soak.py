"""Soak: many live episodes back to back in one controller process, at high speed-up, with the SITL's
bad radio on; counts runs completed, tasks by status, the process's memory and threads.

    .venv/bin/python scripts/soak.py --episodes 10 --speedup 200 --loss 0.2 --dup 0.05 --reorder 0.05

Each episode is `rescue-ctl run --sitl` on `tiny` (one SITL child per episode, the controller,
its relay, its recorder and MAVSDK in this process), seed k for episode k. Prints one line per
episode and a JSON summary at the end (docs/bench.md, "Soak").
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.live.runner import RunOptions, run_episode  # noqa: E402
from controller.policy.registry import resolve_policy  # noqa: E402
from sitl.model import scenario as scenario_mod  # noqa: E402


def rss_mb() -> float:
    """Resident memory now (VmRSS), in MiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--speedup", type=float, default=200.0)
    ap.add_argument("--policy", default="nearest")
    ap.add_argument("--loss", type=float, default=0.2)
    ap.add_argument("--dup", type=float, default=0.05)
    ap.add_argument("--reorder", type=float, default=0.05)
    ap.add_argument("--base-port", type=int, default=15740)
    a = ap.parse_args()
    scn = scenario_mod.load("tiny")
    out = Path(tempfile.mkdtemp(prefix="rescue-soak-"))
    runs = {"completed": 0, "failed": 0}
    tasks: dict[str, int] = {}
    rss0, threads0 = None, threading.active_count()
    t0 = time.monotonic()
    for k in range(a.episodes):
        options = RunOptions(
            scn,
            "tiny",
            lambda: resolve_policy(a.policy, scn, k),
            a.policy,
            out / f"soak-{k}.mcap",
            seed=k,
            speedup=a.speedup,
            base_port=a.base_port,
            sitl_args=(
                "--link-loss",
                str(a.loss),
                "--link-dup",
                str(a.dup),
                "--link-reorder",
                str(a.reorder),
                "--link-seed",
                str(k),
            ),
        )
        res = run_episode(options, log=lambda m: None)
        runs["failed" if res.error else "completed"] += 1
        if res.summary is not None:
            for st, n in res.summary.task_counts().items():
                tasks[st] = tasks.get(st, 0) + n
        gc.collect()
        if rss0 is None:
            rss0 = rss_mb()  # after the first episode: MAVSDK's server, torch and the imports are in
        print(
            f"episode {k}: {'failed: ' + res.error if res.error else 'completed'}; tasks "
            f"{res.summary.task_counts() if res.summary else {}}; rss {rss_mb():.0f} MiB; "
            f"threads {threading.active_count()}",
            flush=True,
        )
    summary = {
        "episodes": a.episodes,
        "speedup": a.speedup,
        "loss": a.loss,
        "dup": a.dup,
        "reorder": a.reorder,
        "runs": runs,
        "tasks": tasks,
        "rss_after_first_mib": round(rss0 or 0, 1),
        "rss_end_mib": round(rss_mb(), 1),
        "threads_start": threads0,
        "threads_end": threading.active_count(),
        "wall_s": round(time.monotonic() - t0, 1),
    }
    print(json.dumps(summary))
    return 0 if runs["failed"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
