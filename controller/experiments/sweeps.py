"""Fig. 7 (queuing energy under V, GER compute, data size) and Fig. 8 (latency vs training episode)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.learning.evaluate import interval
from sitl.model.scenario import Scenario

from .report import (
    band,
    fmt_ci,
    md_header,
    md_table,
    methods_vs_setting,
    new_figure,
    over_seeds,
    save_png,
    seed_curve,
    setting_colours,
    values_over_seeds,
    write_csv,
    write_md,
)
from .runs import BASE, EVAL_SEED_OFFSET, EVALUATED, LABELS, LEARNED, METHODS, PANELS, TIGHT, Context, final_mean

# -- fig7: queuing energy ---------------------------------------------------------------------


def fig7(ctx: Context) -> list[Path]:
    quick = ctx.budget.quick
    k = max(2, ctx.budget.checkpoints)
    ctx.log(f"fig7: queuing energy vs episode (V, GER compute, data size; V on {TIGHT}); {k} checkpoints per run")
    rows, tables = [], []
    fig, axes = new_figure(2, len(PANELS["fig7"]), (20, 8))
    for p, sweep in enumerate(PANELS["fig7"]):
        panel = "abcd"[p]
        points = sweep.points(quick)
        top, bottom = axes[0, p], axes[1, p]
        colours = setting_colours(len(points))
        qrate = {m: [] for m in METHODS}
        latency, energy_at = {m: [] for m in METHODS}, {m: [] for m in METHODS}
        table = []
        for i, v in enumerate(points):
            scn = ctx.sweep_scenario(sweep, v)
            per_method: dict[str, dict] = {}
            for algo in LEARNED:
                runs = [ctx.train(scn, algo, s, checkpoints=k) for s in ctx.seeds]
                eps = np.array([c["episodes"] for c in runs[0].checkpoints])
                energy = np.array([[c["metrics"]["energy_wh"]["mean"] for c in r.checkpoints] for r in runs])
                if energy.shape[1] < 2:
                    raise ValueError(
                        f"fig7 needs ≥ 2 training iterations per run, got "
                        f"{ctx.budget.train_episodes} episodes / {ctx.budget.worlds} worlds"
                    )
                delta = np.diff(energy, axis=1)  # SPEC §12: change of per-slot energy
                for r, e_row, d_row in zip(runs, energy, np.pad(delta, ((0, 0), (1, 0)), constant_values=np.nan)):
                    for c, e, d in zip(r.checkpoints, e_row, d_row):
                        mt = c["metrics"]
                        rows.append(_fig7_row(panel, sweep, v, algo, r.seed, c["episodes"], mt, d))
                last = [r.checkpoints[-1]["metrics"] for r in runs]
                per_method[algo] = {
                    "latency": over_seeds([m["latency_s"] for m in last]),
                    "queue": over_seeds([m["final_queue_wh"] for m in last]),
                    "rate": over_seeds([m["queue_rate_wh"] for m in last]),
                    "energy": over_seeds([m["energy_wh"] for m in last]),
                    "mean_abs_delta": values_over_seeds(np.nanmean(np.abs(delta), axis=1)),
                    "last_delta": values_over_seeds(delta[:, -1]),
                }
                if algo == "hg-maddpg":
                    mean = delta.mean(axis=0)
                    lo, hi = np.full_like(mean, np.nan), np.full_like(mean, np.nan)
                    if len(runs) >= 2:
                        for j in range(delta.shape[1]):
                            lo[j], hi[j] = interval(delta[:, j])["ci95"]
                    band(
                        top,
                        eps[1:],
                        mean,
                        lo,
                        hi,
                        colours[i],
                        f"{sweep.name} = {sweep.show(v)}",
                        smooth=False,
                        marker="o",
                        markersize=3,
                    )
            for name in EVALUATED:
                per_seed = [ctx.evaluate(scn, name, s) for s in ctx.seeds]
                for s, mt in zip(ctx.seeds, per_seed):
                    rows.append(_fig7_row(panel, sweep, v, name, s, None, mt, None))
                per_method[name] = {
                    "latency": over_seeds([m["latency_s"] for m in per_seed]),
                    "queue": over_seeds([m["final_queue_wh"] for m in per_seed]),
                    "rate": over_seeds([m["queue_rate_wh"] for m in per_seed]),
                    "energy": over_seeds([m["energy_wh"] for m in per_seed]),
                }
            for m in METHODS:
                qrate[m].append(per_method[m]["rate"])
                latency[m].append(per_method[m]["latency"])
                energy_at[m].append(per_method[m]["energy"])
                pm = per_method[m]
                table.append(
                    [
                        sweep.show(v),
                        LABELS[m],
                        fmt_ci(pm["latency"]),
                        fmt_ci(pm["queue"]),
                        fmt_ci(pm["rate"]),
                        fmt_ci(pm["energy"]),
                        fmt_ci(pm["mean_abs_delta"]) if "mean_abs_delta" in pm else "–",
                        fmt_ci(pm["last_delta"]) if "last_delta" in pm else "–",
                    ]
                )
        if sweep.base == TIGHT:  # where the budget binds: the V trade-off itself
            top.cla()
            methods_vs_setting(
                top,
                points,
                latency,
                sweep,
                "latency of successful tasks (s)",
                f"({panel}) latency vs V on {TIGHT}",
                spread=0.04,
            )
            methods_vs_setting(
                bottom,
                points,
                energy_at,
                sweep,
                "energy per UAV per slot (Wh)",
                f"({panel}) time-average energy vs V on {TIGHT}",
                spread=0.04,
            )
            bottom.axhline(
                scn.energy_budget_wh,
                color="gray",
                linestyle="--",
                linewidth=1,
                label=f"budget Ē_u = {scn.energy_budget_wh:g} Wh",
            )
            tables.append((panel, sweep, table))
            continue
        top.axhline(0.0, color="gray", linewidth=0.8)
        top.set_xlabel("training episode")
        top.set_ylabel("queuing energy ΔE (Wh per UAV per slot)")
        top.set_title(f"({panel}) HG-MADDPG queuing energy vs episode, by {sweep.name}", fontsize=9)
        top.legend(fontsize=7)
        top.grid(alpha=0.3)
        methods_vs_setting(
            bottom,
            points,
            qrate,
            sweep,
            "Q/T at the end of an episode (Wh per slot)",
            f"({panel}) final queue rate Q/T after training",
            spread=0.04,
        )
        tables.append((panel, sweep, table))
    axes[1, 0].legend(fontsize=7, ncol=2)
    out = ctx.out
    cols = (
        "panel",
        "parameter",
        "setting",
        "method",
        "seed",
        "eval_seed",
        "episode",
        "energy_wh",
        "energy_wh_lo",
        "energy_wh_hi",
        "queuing_energy_wh",
        "final_queue_wh",
        "final_queue_wh_lo",
        "final_queue_wh_hi",
        "queue_rate_wh",
        "queue_rate_wh_lo",
        "queue_rate_wh_hi",
        "n",
    )
    paths = [save_png(fig, out / "fig7.png"), write_csv(out / "fig7.csv", cols, rows)]
    md = md_header(
        ctx,
        "Fig. 7 — queuing energy under V, GER compute and data size",
        f"Each learned run is trained in {k} chunks (exact resume); after each chunk the "
        "deterministic policy is evaluated on the held-out episodes. *Queuing energy* ΔE "
        "(SPEC §12: the mean change of a UAV's per-slot energy between consecutive episodes) "
        "is measured here between consecutive evaluations: ΔE_k = E_k − E_(k−1), E the mean "
        "energy per UAV per slot (Wh); the training loop logs no per-episode energy, so "
        "evaluations stand in for episodes. The table adds the final mean energy queue Q, "
        "Q/T (mean-rate stability: Q/T → 0) and the energy per slot from the last evaluation; "
        "the shipped checkpoint, the heuristics and the oracle do not learn, so they have latency, "
        f"Q, Q/T and energy only. Panels (a)–(c) are on {BASE} (SPEC's budget Ē_u = 40 Wh, which no "
        f"method reaches); panel (d) sweeps V on {TIGHT} (Ē_u = 7 Wh below `local`'s spending, "
        "20 slots), where the queue binds and its plots are latency and energy against V.",
    )
    for panel, sweep, table in tables:
        md += [
            f"## ({panel}) {sweep.label}",
            "",
            md_table(
                [
                    sweep.name,
                    "method",
                    "latency (s)",
                    "final Q (Wh)",
                    "Q/T (Wh/slot)",
                    "energy (Wh/slot)",
                    "mean abs ΔE",
                    "last ΔE",
                ],
                table,
            ),
            "",
        ]
    paths.append(write_md(out / "fig7.md", md))
    return paths


def _fig7_row(panel, sweep, v, method, seed, episode, mt, delta) -> dict:
    row = {
        "panel": panel,
        "parameter": sweep.name,
        "setting": sweep.show(v),
        "method": method,
        "seed": seed,
        "eval_seed": EVAL_SEED_OFFSET + seed,
        "episode": episode,
        "queuing_energy_wh": delta,
        "n": mt["energy_wh"]["n"],
    }
    for key in ("energy_wh", "final_queue_wh", "queue_rate_wh"):
        row[key] = mt[key]["mean"]
        row[f"{key}_lo"], row[f"{key}_hi"] = mt[key]["ci95"]
    return row


# -- fig8: latency vs episode ------------------------------------------------------------------


def fig8(ctx: Context) -> list[Path]:
    quick = ctx.budget.quick
    ctx.log("fig8: task latency vs episode (GER compute, GER count, data size)")
    rows, tables = [], []
    fig, axes = new_figure(len(LEARNED), 3, (15, 10), sharex=True)
    for p, sweep in enumerate(PANELS["fig8"]):
        panel = "abc"[p]
        points = sweep.points(quick)
        colours = setting_colours(len(points))
        table = []
        for i, v in enumerate(points):
            scn = ctx.sweep_scenario(sweep, v)
            oracle = None
            for method, seed, run, mt in ctx.methods_on(scn):
                base = {
                    "panel": panel,
                    "parameter": sweep.name,
                    "setting": sweep.show(v),
                    "method": method,
                    "seed": seed,
                    "eval_seed": EVAL_SEED_OFFSET + seed,
                }
                if run is not None:
                    sc = run.scalars
                    for ep, lat, ok in zip(sc["episodes"], sc["charts/latency_s"], sc["charts/completion_rate"]):
                        rows.append(
                            {
                                **base,
                                "eval_seed": None,
                                "kind": "train",
                                "episode": int(ep),
                                "latency_s": lat,
                                "completion_rate": ok,
                            }
                        )
                rows.append(
                    {
                        **base,
                        "kind": "eval",
                        "latency_s": mt["latency_s"]["mean"],
                        "latency_s_lo": mt["latency_s"]["ci95"][0],
                        "latency_s_hi": mt["latency_s"]["ci95"][1],
                        "completion_rate": mt["completion_rate"]["mean"],
                        "n": mt["latency_s"]["n"],
                    }
                )
            per = group_eval(ctx, scn)
            oracle = per["oracle"]["latency"]
            for r, algo in enumerate(LEARNED):
                runs = [ctx.train(scn, algo, s) for s in ctx.seeds]
                x, m, lo, hi = seed_curve(runs, "charts/latency_s")
                ax = axes[r, p]
                band(ax, x, m, lo, hi, colours[i], f"{sweep.name} = {sweep.show(v)}")
                if oracle["mean"] is not None:
                    ax.axhline(oracle["mean"], color=colours[i], linestyle=":", linewidth=1)
                lat = np.stack([rr.scalars["charts/latency_s"] for rr in runs])
                half = lat[:, lat.shape[1] // 2 :]
                table.append(
                    [
                        sweep.show(v),
                        LABELS[algo],
                        fmt_ci(values_over_seeds([final_mean(rr.scalars["charts/latency_s"]) for rr in runs])),
                        f"{np.nanmin(half):.4g} – {np.nanmax(half):.4g}",
                        fmt_ci(per[algo]["latency"]),
                        fmt_ci(per[algo]["completion"], 100, 3, (0.0, 1.0)),
                    ]
                )
            for name in EVALUATED:
                table.append(
                    [
                        sweep.show(v),
                        LABELS[name],
                        "–",
                        "–",
                        fmt_ci(per[name]["latency"]),
                        fmt_ci(per[name]["completion"], 100, 3, (0.0, 1.0)),
                    ]
                )
        for r, algo in enumerate(LEARNED):
            ax = axes[r, p]
            ax.set_title(f"({panel}) {LABELS[algo]}: latency vs episode, by {sweep.name}", fontsize=9)
            ax.set_ylabel("latency of successful tasks (s)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
            if r == len(LEARNED) - 1:
                ax.set_xlabel("training episode")
        tables.append((panel, sweep, table))
    out = ctx.out
    cols = (
        "panel",
        "parameter",
        "setting",
        "method",
        "seed",
        "eval_seed",
        "kind",
        "episode",
        "latency_s",
        "latency_s_lo",
        "latency_s_hi",
        "completion_rate",
        "n",
    )
    paths = [save_png(fig, out / "fig8.png"), write_csv(out / "fig8.csv", cols, rows)]
    md = md_header(
        ctx,
        "Fig. 8 — task latency vs training episode under GER compute, GER count, data size",
        "Curves: `charts/latency_s` of `scalars.csv` (mean latency of the iteration's successful "
        "tasks, with exploration), mean over seeds; dotted lines: the oracle's evaluated latency "
        "in the same setting. Table: final training latency (last 10 % of iterations), the band "
        "(min – max over the second half of training, all seeds), and the evaluated latency "
        "(deterministic policy, held-out episodes) with the completion rate, for every method.",
    )
    for panel, sweep, table in tables:
        md += [
            f"## ({panel}) {sweep.label}",
            "",
            md_table(
                [
                    sweep.name,
                    "method",
                    "final training latency (s)",
                    "band, 2nd half (s)",
                    "evaluated latency (s)",
                    "completion (%)",
                ],
                table,
            ),
            "",
        ]
    paths.append(write_md(out / "fig8.md", md))
    return paths


def group_eval(ctx: Context, scn: Scenario) -> dict:
    """Per method: latency and completion over seeds on one scenario (runs and evals cached)."""
    per = {}
    for method in METHODS:
        mts = [ctx.evaluate(scn, ctx.train(scn, method, s) if method in LEARNED else method, s) for s in ctx.seeds]
        per[method] = {
            "latency": over_seeds([m["latency_s"] for m in mts]),
            "completion": over_seeds([m["completion_rate"] for m in mts]),
            "per_seed": [m["latency_s"]["mean"] for m in mts],
        }
    return per
