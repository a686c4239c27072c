"""The shipped recipes over training seeds, on every preset, beside local, greedy and the oracle.

    python research/fleet_table.py train --seeds 0 1 2 --out runs/fleet      # 2 recipes x 3 seeds
    python research/fleet_table.py evaluate --out runs/fleet --episodes 200   # every preset
    python research/fleet_table.py table --out runs/fleet                     # markdown on stdout

Each step calls the `rescue-ctl` command line (train --recipe, evaluate --json) and keeps its
output under --out, so a step that is run again skips what is there. The table gives, per preset
and policy, the P3 cost per slot, latency and energy: for the learners the mean over training
seeds with a 95 % t-interval over the seeds' means, for the heuristics the interval over episodes.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

from scipy import stats

RECIPES = {"hg-maddpg": "shipped-hg-maddpg", "maddpg": "shipped-maddpg"}
PRESETS = ("tiny", "default", "paper-fig9", "fig10", "large", "tight-energy")
HEURISTICS = ("local", "greedy", "oracle")
CLI = [sys.executable, "-m", "controller.cli"]


def train(out: Path, seeds: list[int], algos: list[str]) -> None:
    for algo in algos:
        recipe = RECIPES[algo]
        for s in seeds:
            run = out / f"{algo}-s{s}"
            if (run / "policy.pt").is_file():
                continue
            t0 = time.monotonic()
            subprocess.run([*CLI, "train", "--recipe", recipe, "--seed", str(s), "--out", str(run)], check=True)
            print(f"{run}: {time.monotonic() - t0:.0f} s of wall time", flush=True)


def evaluate(out: Path, episodes: int, seed: int) -> None:
    policies = list(HEURISTICS) + sorted(str(p) for p in out.glob("*-s*/policy.pt"))
    for preset in PRESETS:
        for policy in policies:
            name = policy if policy in HEURISTICS else Path(policy).parent.name
            dest = out / "eval" / f"{preset}--{name}.json"
            if dest.is_file():
                continue
            dest.parent.mkdir(parents=True, exist_ok=True)
            r = subprocess.run(
                [
                    *CLI,
                    "evaluate",
                    "--policy",
                    policy,
                    "--scenario",
                    preset,
                    "--episodes",
                    str(episodes),
                    "--seed",
                    str(seed),
                    "--json",
                ],
                capture_output=True,
                text=True,
            )
            if r.returncode != 0:
                raise SystemExit(f"{preset} {policy}: exit {r.returncode}: {r.stderr.strip()[-300:]}")
            dest.write_text(r.stdout)
            print(dest, flush=True)


def _mean_ci(values: list[float]) -> tuple[float, float, float]:
    m = sum(values) / len(values)
    if len(values) < 2:
        return m, m, m
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1))
    h = stats.t.ppf(0.975, len(values) - 1) * sd / math.sqrt(len(values))
    return m, m - h, m + h


def table(out: Path) -> None:
    print("| scenario | policy | P3 cost per slot | latency (s) | energy (Wh/UAV/slot) | failed / tasks |")
    print("|---|---|---|---|---|---|")
    for preset in PRESETS:
        rows = {}
        for f in sorted((out / "eval").glob(f"{preset}--*.json")):
            rows.setdefault(f.stem.split("--", 1)[1].rsplit("-s", 1)[0], []).append(json.loads(f.read_text()))
        for name in [*RECIPES, *HEURISTICS]:
            reps = rows.get(name)
            if not reps:
                continue
            if name in HEURISTICS:
                r = reps[0]["metrics"]
                cost = f"{r['p3_cost']['mean']:.2f} [{r['p3_cost']['ci95'][0]:.2f}, {r['p3_cost']['ci95'][1]:.2f}]"
                lat, en = r["latency_s"]["mean"], r["energy_wh"]["mean"]
                failed = f"{reps[0]['failures']} / {reps[0]['tasks']}"
            else:
                m, lo, hi = _mean_ci([r["metrics"]["p3_cost"]["mean"] for r in reps])
                cost = f"{m:.2f} [{lo:.2f}, {hi:.2f}] ({len(reps)} seeds)"
                lat = sum(r["metrics"]["latency_s"]["mean"] for r in reps) / len(reps)
                en = sum(r["metrics"]["energy_wh"]["mean"] for r in reps) / len(reps)
                failed = f"{sum(r['failures'] for r in reps)} / {sum(r['tasks'] for r in reps)}"
            print(f"| `{preset}` | {name} | {cost} | {lat:.2f} | {en:.2f} | {failed} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("step", choices=("train", "evaluate", "table"))
    ap.add_argument("--out", type=Path, default=Path("runs/fleet"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--algos", nargs="+", choices=list(RECIPES), default=list(RECIPES))
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--eval-seed", type=int, default=1000)
    a = ap.parse_args()
    if a.step == "train":
        train(a.out, a.seeds, a.algos)
    elif a.step == "evaluate":
        evaluate(a.out, a.episodes, a.eval_seed)
    else:
        table(a.out)


if __name__ == "__main__":
    main()
