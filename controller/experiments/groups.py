"""Fig. 9: task latency of every method against GER compute, GER count and data size."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .report import (
    fmt_ci,
    md_header,
    md_table,
    methods_vs_setting,
    new_figure,
    save_png,
    values_over_seeds,
    write_csv,
    write_md,
)
from .runs import BASE, EVAL_SEED_OFFSET, LABELS, METHODS, PANELS, PAPER_CLAIM, Context, scenario_values
from .sweeps import group_eval


def fig9(ctx: Context) -> list[Path]:
    quick = ctx.budget.quick
    ctx.log(f"fig9: latency vs GER compute, GER count, data size on {BASE}; seeds {list(ctx.seeds)}")
    rows, tables = [], []
    # per distinct scenario (the base setting recurs in every panel): per-seed relative differences
    rel: dict[str, dict[str, list]] = {other: {} for other in PAPER_CLAIM}
    fig, axes = new_figure(1, 3, (16, 5))
    for p, sweep in enumerate(PANELS["fig9"]):
        panel = "abc"[p]
        points = sweep.points(quick)
        stats = {m: [] for m in METHODS}
        table = []
        for v in points:
            scn = ctx.sweep_scenario(sweep, v)
            for method, seed, run, mt in ctx.methods_on(scn):
                row = {
                    "panel": panel,
                    "parameter": sweep.name,
                    "setting": sweep.show(v),
                    "method": method,
                    "seed": seed,
                    "eval_seed": EVAL_SEED_OFFSET + seed,
                    "train_episodes": int(run.scalars["episodes"][-1]) if run else None,
                    "n": mt["latency_s"]["n"],
                }
                for key in ("latency_s", "completion_rate", "energy_wh", "p3_cost"):
                    row[key] = mt[key]["mean"]
                    row[f"{key}_lo"], row[f"{key}_hi"] = mt[key]["ci95"]
                rows.append(row)
            per = group_eval(ctx, scn)
            for m in METHODS:
                stats[m].append(per[m]["latency"])
            for other in rel:
                rel[other][json.dumps(scenario_values(scn), sort_keys=True)] = [
                    _relative(o, h) for o, h in zip(per[other]["per_seed"], per["hg-maddpg"]["per_seed"])
                ]
            table.append(
                [sweep.show(v)]
                + [
                    f"{fmt_ci(per[m]['latency'])} ({fmt_ci(per[m]['completion'], 100, 3, (0.0, 1.0))} %)"
                    for m in METHODS
                ]
            )
        methods_vs_setting(
            axes[0, p],
            points,
            stats,
            sweep,
            "latency of successful tasks (s)",
            f"({panel}) latency vs {sweep.label}",
            spread=0.03,
        )
        tables.append((panel, sweep, table))
    axes[0, 0].legend(fontsize=7, ncol=2)
    summary = []
    for other, per_setting in rel.items():
        arr = np.array(list(per_setting.values()), dtype=float)  # (settings, seeds)
        with np.errstate(all="ignore"):
            per_seed = np.nanmean(arr, axis=0) if arr.size else np.array([])
        s = values_over_seeds(list(per_seed))
        summary.append(
            [f"HG-MADDPG vs {LABELS[other]}", fmt_ci(s, 1, 3), f"{PAPER_CLAIM[other]:.2f}", str(arr.shape[0])]
        )
    out = ctx.out
    cols = ["panel", "parameter", "setting", "method", "seed", "eval_seed", "train_episodes"]
    for key in ("latency_s", "completion_rate", "energy_wh", "p3_cost"):
        cols += [key, f"{key}_lo", f"{key}_hi"]
    cols.append("n")
    paths = [save_png(fig, out / "fig9.png"), write_csv(out / "fig9.csv", cols, rows)]
    md = md_header(
        ctx,
        "Fig. 9 — task latency vs GER compute, number of GERs, data size (3 UAVs, V = 0.5)",
        f"Base scenario {BASE}. Each learned method is trained per setting (the GER count changes "
        "the observation size) and evaluated deterministically on held-out episodes. Latency: "
        "evaluate's `latency_s`, the mean latency of tasks that met the deadline; the completion "
        "rate is beside it in brackets (its interval clipped to [0, 100] %), since a method "
        "that fails hard tasks has a lower latency over the rest.",
    )
    for panel, sweep, table in tables:
        md += [
            f"## ({panel}) {sweep.label}",
            "",
            "Latency (s), mean [95 % interval], completion rate in brackets.",
            "",
            md_table([sweep.name] + [LABELS[m] for m in METHODS], table),
            "",
        ]
    md += [
        "## Relative latency difference",
        "",
        "(L_other − L_HG-MADDPG) / L_other in %, per seed averaged over the distinct settings of "
        "the three panels (the base setting, which recurs in every panel, counts once), then "
        "mean and interval over seeds (positive: HG-MADDPG lower).",
        "",
        md_table(["comparison", "measured (%)", "paper claims (%)", "settings"], summary),
    ]
    paths.append(write_md(out / "fig9.md", md))
    return paths


def _relative(other: float | None, ours: float | None) -> float:
    if other is None or ours is None or not np.isfinite(other) or not np.isfinite(ours) or other == 0:
        return float("nan")
    return 100.0 * (other - ours) / other
