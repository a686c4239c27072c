"""`rescue-ctl sweep`: train and evaluate one learner over a user's grid of settings and seeds.

Every point (a combination of the `--set` values, and a seed) is one run in
out/runs/ (the experiments' run cache: a point already trained is skipped),
trained then evaluated on the held-out worlds of seed 1000 + s. With `--ray`
the points are Ray tasks (controller/experiments/distributed.py); without it they run here
one after another. Writes out/sweep.csv (one row per point) and out/sweep.md
(per setting: mean and 95 % interval over seeds).
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path
from typing import Optional

import typer

from controller.experiments.distributed import ClusterProblem
from controller.policy.algorithms import NAMES, check_config, parse_overrides

from .checks import output_folder

METRICS = ("latency_s", "completion_rate", "energy_wh", "p3_cost")
SUMMARY_FILES = ("sweep.csv", "sweep.md")


def parse_seeds(text: str) -> tuple[int, ...]:
    """ "0-4", "0,2,5" or "3" → seeds; ClusterProblem (exit 2) otherwise."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            seeds += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
        except ValueError:
            raise ClusterProblem(f"--seeds {text!r}: expected A-B, A,B,C or A with integers ≥ 0") from None
    if not seeds or min(seeds) < 0 or (len(seeds) != len(set(seeds))):
        raise ClusterProblem(f"--seeds {text!r}: expected distinct integers ≥ 0, e.g. 0-4")
    return tuple(seeds)


def parse_grid(algo: str, specs: list[str]) -> list[dict]:
    """`--set KEY=V1,V2` (repeatable) → every combination, each checked by the learner's config."""
    axes: list[list[dict]] = []
    for spec in specs:
        key, sep, text = spec.partition("=")
        values = text.split(",")
        if not sep or not key.strip() or any(not v.strip() for v in values):
            raise ClusterProblem(f"--set {spec!r}: expected KEY=V1,V2,… with no empty value")
        try:
            axes.append([parse_overrides(algo, [f"{key}={v.strip()}"]) for v in values])
        except ValueError as exc:
            raise ClusterProblem(str(exc)) from None
    grid = [dict(kv for part in combo for kv in part.items()) for combo in itertools.product(*axes)]
    for overrides in grid:
        try:
            check_config(algo, overrides)
        except (TypeError, ValueError) as exc:
            raise ClusterProblem(f"--set {overrides}: {exc}") from None
    return grid


def sweep(
    algo: str = typer.Option("hg-maddpg", help="hg-maddpg, maddpg or mappo."),
    scenario: str = typer.Option("paper-fig9", help="Preset name or TOML file."),
    seeds: str = typer.Option("0", help="Training seeds: A-B, A,B,C or A (evaluation on 1000 + s)."),
    set_: list[str] = typer.Option(
        [],
        "--set",
        help="KEY=V1,V2,…: values of a learner setting "
        "(MADDPGConfig, MAPPOConfig); repeatable, the grid is every combination.",
    ),
    episodes: int = typer.Option(64, help="Training episodes per run."),
    worlds: int = typer.Option(16, help="Worlds stepped together in training."),
    eval_episodes: int = typer.Option(16, help="Evaluation episodes per run."),
    out: Path = typer.Option(Path("runs/sweep"), help="Directory for runs/, sweep.csv, sweep.md."),
    overwrite: bool = typer.Option(
        False,
        "--overwrite",
        help="Replace sweep.csv and sweep.md already in --out (its run cache is reused either way).",
    ),
    ray: Optional[str] = typer.Option(
        None,
        "--ray",
        metavar="[ADDRESS]",
        help="Run the points as Ray tasks: alone a local Ray; auto, HOST:PORT or ray://HOST:PORT joins a cluster.",
    ),
) -> None:
    """Train and evaluate one learner over a grid of settings × seeds, one run folder per point."""
    from controller.experiments.distributed import raise_failures, run_tasks
    from sitl.model import scenario as scenario_mod

    if algo not in NAMES:
        raise ClusterProblem(f"--algo '{algo}': use one of {', '.join(NAMES)}")
    for name, value in (("--episodes", episodes), ("--worlds", worlds), ("--eval-episodes", eval_episodes)):
        if value < 1:
            raise ClusterProblem(f"{name} = {value}: must be ≥ 1")
    seed_list = parse_seeds(seeds)
    grid = parse_grid(algo, set_)
    scn = scenario_mod.load(scenario)
    if ray is not None:
        from controller.experiments.distributed import check_address

        check_address(ray)  # before any run, and before torch loads
    output_folder(out, SUMMARY_FILES, overwrite, create=False)  # made when the first run is filed
    from controller.experiments.plan import pending
    from controller.experiments.runs import Budget, Context

    def log(message: str) -> None:
        print(message, file=sys.stderr)

    budget = Budget(train_episodes=episodes, eval_episodes=eval_episodes, worlds=worlds, checkpoints=1)
    ctx = Context(out, budget, seed_list, log)
    points = [(overrides, s) for overrides in grid for s in seed_list]
    tasks = pending(ctx, [(scn, algo, s, overrides, 1, True) for overrides, s in points])
    log(
        f"sweep: {algo} on {scn.name}, {len(grid)} setting(s) × {len(seed_list)} seed(s); "
        f"{len(points) - len(tasks)} point(s) in the run cache"
    )
    failed = run_tasks(tasks, ctx, ray, log, label="sweep")
    out.mkdir(parents=True, exist_ok=True)
    for path in write_summary(ctx, scn, algo, grid, points):
        print(path)
    raise_failures(failed, ctx, log)


def write_summary(ctx, scn, algo: str, grid: list[dict], points) -> list[Path]:
    """sweep.csv (a row per point, failed points with status 'failed') and sweep.md."""
    from controller.experiments.report import fmt_ci, md_table, over_seeds, write_csv, write_md
    from controller.experiments.runs import EVAL_SEED_OFFSET

    keys = sorted({k for overrides in grid for k in overrides})
    rows, per_setting = [], {}
    for overrides, s in points:
        run = ctx.cached(scn, algo, s, overrides)
        row = {
            **{k: str(overrides.get(k, "")) for k in keys},
            "seed": s,
            "eval_seed": EVAL_SEED_OFFSET + s,
            "run": ctx.run_key(scn, algo, s, overrides)[1].name,
            "status": "done" if run else "failed",
        }
        if run is not None:
            mt = ctx.evaluate(scn, run, s)  # memoised by run_tasks; evaluated here if not
            per_setting.setdefault(tuple(overrides.items()), []).append(mt)
            row["n"] = mt["latency_s"]["n"]
            for m in METRICS:
                row[m] = mt[m]["mean"]
                row[f"{m}_lo"], row[f"{m}_hi"] = mt[m]["ci95"]
        rows.append(row)
    cols = keys + ["seed", "eval_seed", "run", "status"]
    for m in METRICS:
        cols += [m, f"{m}_lo", f"{m}_hi"]
    cols.append("n")
    table = []
    for overrides in grid:
        mts = per_setting.get(tuple(overrides.items()), [])
        cells = [fmt_ci(over_seeds([mt[m] for mt in mts])) if mts else "–" for m in METRICS]
        table.append(
            [
                ", ".join(f"{k}={v}" for k, v in overrides.items()) or "(defaults)",
                *cells,
                f"{len(mts)}/{len(ctx.seeds)}",
            ]
        )
    b = ctx.budget
    md = [
        f"# Sweep: {algo} on {scn.name}",
        "",
        f"- training seeds {', '.join(map(str, ctx.seeds))}; evaluation seeds "
        f"{', '.join(str(EVAL_SEED_OFFSET + s) for s in ctx.seeds)} (held-out worlds)",
        f"- {b.train_episodes} training episodes per run ({b.worlds} worlds per iteration); "
        f"{b.eval_episodes} evaluation episodes per run",
        "- mean [95 % interval] over seeds (one seed: over its evaluation episodes)",
        "",
        md_table(["setting", *METRICS, "seeds done"], table),
    ]
    return [write_csv(ctx.out / "sweep.csv", cols, rows), write_md(ctx.out / "sweep.md", md)]
