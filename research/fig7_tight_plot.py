"""Plot `docs/figures/fig7-tight-energy.csv` (the V sweep on `tight-energy`, results.md) as its PNG.

Three panels against V on a log axis: latency of successful tasks, time-average energy per UAV
per slot with the budget Ē_u, and the energy queue at the end of the 20 slots; every method with
its 95 % interval. Methods that do not see V (local, nearest, the shipped actors) are dotted.

    .venv/bin/python research/fig7_tight_plot.py [--csv docs/figures/fig7-tight-energy.csv]
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from sitl.model.scenario import load  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
METHODS = (
    ("local", "local"),
    ("nearest", "nearest"),
    ("greedy", "greedy"),
    ("oracle", "oracle"),
    ("hg-maddpg", "hg-maddpg (shipped)"),
    ("maddpg", "maddpg (shipped)"),
)
FLAT = {"local", "nearest", "hg-maddpg", "maddpg"}
PANELS = (
    ("latency_s", "tight-energy: latency vs V", "latency of successful tasks (s)"),
    ("energy_wh", "time-average energy vs V", "energy per UAV per slot (Wh)"),
    ("final_queue_wh", "final queue vs V (20 slots)", "energy queue Q at the end (Wh)"),
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--csv", type=Path, default=ROOT / "docs" / "figures" / "fig7-tight-energy.csv")
    a = ap.parse_args()
    rows = list(csv.DictReader(a.csv.open()))
    budget = load("tight-energy").uav.energy_budget_wh
    fig, axes = plt.subplots(1, 3, figsize=(14.5, 4.4))
    for ax, (key, title, label) in zip(axes, PANELS):
        if key == "energy_wh":
            ax.axhline(budget, color="grey", linestyle="--", linewidth=1, label=f"budget Ē_u = {budget:g} Wh")
        for method, name in METHODS:
            pts = sorted(
                (float(r["V"]), float(r[key]), float(r[key + "_lo"]), float(r[key + "_hi"]))
                for r in rows
                if r["method"] == method
            )
            if not pts:
                continue
            v, m, lo, hi = zip(*pts)
            ax.errorbar(
                v,
                m,
                yerr=[[x - y for x, y in zip(m, lo)], [y - x for x, y in zip(m, hi)]],
                marker="o",
                markersize=3,
                capsize=3,
                label=name,
                linestyle=":" if method in FLAT else "-",
            )
        ax.set_xscale("log")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("latency weight V")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    out = a.csv.with_suffix(".png")
    fig.savefig(out, dpi=100)
    print(out)


if __name__ == "__main__":
    main()
