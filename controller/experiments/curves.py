"""Fig. 5 (episode reward vs training episode) and Fig. 6 (HG-MADDPG vs its hyper-parameters)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .report import (
    band,
    errorbars,
    fmt_ci,
    md_header,
    md_table,
    new_figure,
    over_seeds,
    reward_of,
    save_png,
    seed_curve,
    values_over_seeds,
    write_csv,
    write_md,
)
from .runs import BASE, COLOURS, EVAL_SEED_OFFSET, EVALUATED, LABELS, LEARNED, PANELS, Context, final_mean

# -- fig5: convergence -------------------------------------------------------------------


def fig5(ctx: Context) -> list[Path]:
    scn = ctx.scenario()
    ctx.log(f"fig5: episode reward vs episode on {BASE}, seeds {list(ctx.seeds)}")
    rows, finals = [], {}
    fig, axes = new_figure(1, 1, (8, 5))
    ax = axes[0, 0]
    for algo in LEARNED:
        runs = [ctx.train(scn, algo, s) for s in ctx.seeds]
        per_seed_eval, per_seed_final = [], []
        for run in runs:
            sc = run.scalars
            for ep, r in zip(sc["episodes"], sc["charts/episode_reward"]):
                rows.append({"method": algo, "seed": run.seed, "kind": "train", "episode": int(ep), "reward": r})
            rep = reward_of(ctx.evaluate(scn, run, run.seed), scn)
            per_seed_eval.append(rep)
            per_seed_final.append(final_mean(sc["charts/episode_reward"]))
            rows.append(
                {
                    "method": algo,
                    "seed": run.seed,
                    "eval_seed": EVAL_SEED_OFFSET + run.seed,
                    "kind": "eval",
                    "episode": int(sc["episodes"][-1]),
                    "reward": rep["mean"],
                    "ci95_lo": rep["ci95"][0],
                    "ci95_hi": rep["ci95"][1],
                    "n": rep["n"],
                }
            )
        x, m, lo, hi = seed_curve(runs, "charts/episode_reward")
        band(ax, x, m, lo, hi, COLOURS[algo], f"{LABELS[algo]} (training)")
        finals[algo] = (values_over_seeds(per_seed_final), over_seeds(per_seed_eval))
        ev = finals[algo][1]
        errorbars(ax, [x[-1]], [ev], COLOURS[algo], None, offset=0.01 * x[-1], linestyle="none")
    for name in EVALUATED:
        per_seed = []
        for s in ctx.seeds:
            rep = reward_of(ctx.evaluate(scn, name, s), scn)
            per_seed.append(rep)
            rows.append(
                {
                    "method": name,
                    "seed": s,
                    "eval_seed": EVAL_SEED_OFFSET + s,
                    "kind": "eval",
                    "reward": rep["mean"],
                    "ci95_lo": rep["ci95"][0],
                    "ci95_hi": rep["ci95"][1],
                    "n": rep["n"],
                }
            )
        finals[name] = (None, over_seeds(per_seed))
        ax.axhline(
            finals[name][1]["mean"],
            color=COLOURS[name],
            linestyle="--",
            linewidth=1,
            label=f"{LABELS[name]} (evaluated)",
        )
    ax.set_yscale("symlog", linthresh=10)
    ax.set_xlabel("training episode")
    ax.set_ylabel("episode reward  −Σ_i mean_u (V·T_u + Q_u y_u)")
    ax.set_title(f"Fig. 5: convergence on {BASE} (markers at the end: evaluated policy)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    out = ctx.out
    paths = [
        save_png(fig, out / "fig5.png"),
        write_csv(
            out / "fig5.csv",
            ("method", "seed", "eval_seed", "kind", "episode", "reward", "ci95_lo", "ci95_hi", "n"),
            rows,
        ),
    ]
    table = [[LABELS[m], fmt_ci(tr) if tr else "–", fmt_ci(ev)] for m, (tr, ev) in finals.items()]
    md = md_header(
        ctx,
        "Fig. 5 — episode reward vs training episode",
        "Training curve: `charts/episode_reward` of `scalars.csv` (mean over the "
        "iteration's worlds of Σ over slots of the mean-over-UAVs reward S23, with "
        "exploration); the plot smooths it over n/20 iterations. *Final training "
        "reward*: mean over the last 10 % of iterations. *Evaluated reward*: the "
        "deterministic policy on the held-out episodes, −p3_cost·I/U (the same sum). "
        "Heuristics and the oracle: evaluated reward, drawn as dashed lines.",
    )
    md += [md_table(["method", "final training reward", "evaluated reward"], table)]
    paths.append(write_md(out / "fig5.md", md))
    return paths


# -- fig6: hyper-parameters ------------------------------------------------------------------


def fig6(ctx: Context) -> list[Path]:
    quick = ctx.budget.quick
    scn = ctx.scenario()
    ctx.log(f"fig6: HG-MADDPG reward vs denoising steps, batch, learning rate; seeds {list(ctx.seeds)}")
    rows, tables = [], []
    sweeps = PANELS["fig6"]
    fig, axes = new_figure(1, 3, (15, 4.5))
    refs = {}
    for name in EVALUATED:
        per_seed = []
        for s in ctx.seeds:
            rep = reward_of(ctx.evaluate(scn, name, s), scn)
            per_seed.append(rep)
            rows.append(
                {
                    "panel": "reference",
                    "parameter": "",
                    "setting": "",
                    "method": name,
                    "seed": s,
                    "eval_seed": EVAL_SEED_OFFSET + s,
                    "eval_reward": rep["mean"],
                    "eval_reward_lo": rep["ci95"][0],
                    "eval_reward_hi": rep["ci95"][1],
                    "n": rep["n"],
                }
            )
        refs[name] = over_seeds(per_seed)
    for p, (sweep, ax) in enumerate(zip(sweeps, axes[0])):
        panel = "abc"[p]
        points = sweep.points(quick)
        evals, trains, table = [], [], []
        for v in points:
            per_eval, per_final = [], []
            for s in ctx.seeds:
                run = ctx.train(scn, "hg-maddpg", s, sweep.learner(v))
                rep = reward_of(ctx.evaluate(scn, run, s), scn)
                fin = final_mean(run.scalars["charts/episode_reward"])
                per_eval.append(rep)
                per_final.append(fin)
                rows.append(
                    {
                        "panel": panel,
                        "parameter": sweep.name,
                        "setting": sweep.show(v),
                        "method": "hg-maddpg",
                        "seed": s,
                        "eval_seed": EVAL_SEED_OFFSET + s,
                        "train_episodes": int(run.scalars["episodes"][-1]),
                        "final_train_reward": fin,
                        "eval_reward": rep["mean"],
                        "eval_reward_lo": rep["ci95"][0],
                        "eval_reward_hi": rep["ci95"][1],
                        "n": rep["n"],
                    }
                )
            evals.append(over_seeds(per_eval))
            trains.append(values_over_seeds(per_final))
            table.append([sweep.show(v), fmt_ci(trains[-1]), fmt_ci(evals[-1])])
        xs = np.arange(len(points))
        errorbars(ax, xs, evals, COLOURS["hg-maddpg"], "HG-MADDPG evaluated")
        errorbars(
            ax, xs, trains, "tab:orange", "HG-MADDPG final training", offset=0.08, linestyle=":", markerfacecolor="none"
        )
        for name in EVALUATED:
            ax.axhline(refs[name]["mean"], color=COLOURS[name], linestyle="--", linewidth=1, label=LABELS[name])
        ax.set_xticks(xs, [sweep.show(v) for v in points])
        ax.set_xlabel(sweep.label)
        ax.set_ylabel("episode reward")
        ax.set_yscale("symlog", linthresh=10)
        ax.set_title(f"({panel}) reward vs {sweep.label}")
        ax.grid(alpha=0.3)
        tables.append((panel, sweep, table))
    axes[0, 0].legend(fontsize=7)
    out = ctx.out
    paths = [
        save_png(fig, out / "fig6.png"),
        write_csv(
            out / "fig6.csv",
            (
                "panel",
                "parameter",
                "setting",
                "method",
                "seed",
                "eval_seed",
                "train_episodes",
                "final_train_reward",
                "eval_reward",
                "eval_reward_lo",
                "eval_reward_hi",
                "n",
            ),
            rows,
        ),
    ]
    md = md_header(
        ctx,
        "Fig. 6 — HG-MADDPG reward vs denoising steps, batch size, learning rate",
        f"Each panel varies one setting of HG-MADDPG on {BASE}, the others at their "
        "defaults (T = 5, batch 512, learning rates 10⁻⁴); the learning-rate sweep sets "
        "actor and critic rates together. Rewards as in Fig. 5: final training reward "
        "(last 10 % of iterations) and evaluated reward (−p3_cost·I/U, deterministic "
        "policy, held-out episodes).",
    )
    for panel, sweep, table in tables:
        md += [
            f"## ({panel}) {sweep.label}",
            "",
            md_table([sweep.name, "final training reward", "evaluated reward"], table),
            "",
        ]
    md += [
        "## References (evaluated on the same episodes)",
        "",
        md_table(["method", "evaluated reward"], [[LABELS[n], fmt_ci(refs[n])] for n in EVALUATED]),
    ]
    paths.append(write_md(out / "fig6.md", md))
    return paths
