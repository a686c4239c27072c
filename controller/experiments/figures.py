"""`run_experiment`: one figure of SPEC §12 trained, evaluated and written (`figN.png`, `.csv`, `.md`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import torch

from .curves import fig5, fig6
from .groups import fig9
from .report import QUICK_NOTE, reward_of
from .runs import (
    BASE,
    EVAL_SEED_OFFSET,
    EXPERIMENTS,
    FULL,
    HEURISTICS,
    LABELS,
    LEARNED,
    METHODS,
    PANELS,
    PAPER_CLAIM,
    QUICK,
    Budget,
    Context,
    Run,
    Sweep,
)
from .sweeps import fig7, fig8
from .trajectories import fig10

__all__ = [
    "BASE",
    "EVAL_SEED_OFFSET",
    "EXPERIMENTS",
    "FULL",
    "HEURISTICS",
    "LABELS",
    "LEARNED",
    "METHODS",
    "PANELS",
    "PAPER_CLAIM",
    "QUICK",
    "Budget",
    "Run",
    "Sweep",
    "reward_of",
    "run_experiment",
]


def run_experiment(
    fig: str,
    out: Path,
    quick: bool = False,
    seeds: int | None = None,
    log: Callable[[str], None] = print,
    budget: Budget | None = None,
    policy: str = "greedy",
    ray: str | None = None,
) -> list[Path]:
    """Run one experiment of SPEC §12 and write `figN.png`, `figN.csv`, `figN.md` under `out`.

    `seeds` training seeds 0…seeds−1 (default 2 quick, 3 full); `budget`
    replaces the quick/full budget (tests shrink it); `policy` is fig10's
    policy (a heuristic name, a shipped learned name or a checkpoint path);
    `ray` (local, auto, HOST:PORT, ray://HOST:PORT) runs the figure's training
    runs and evaluations as Ray tasks first (controller/experiments/distributed.py). Returns the written paths.
    """
    if fig not in EXPERIMENTS:
        raise ValueError(f"experiment {fig!r}: expected one of {', '.join(EXPERIMENTS)}")
    budget = budget or (QUICK if quick else FULL)
    n_seeds = budget.default_seeds if seeds is None else int(seeds)
    if n_seeds < 1:
        raise ValueError(f"seeds = {seeds}: must be ≥ 1")
    if budget.quick:
        log(f"{fig}: " + QUICK_NOTE.removeprefix("- ").format(episodes=budget.train_episodes))
    if not budget.quick and n_seeds < 3:
        log(f"{fig}: {n_seeds} seed(s); SPEC §12 asks for at least 3")
    out = Path(out)
    ctx = Context(out, budget, tuple(range(n_seeds)), log)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small nets: one thread is fastest, and shares a busy machine
    start = time.perf_counter()
    try:
        if ray is not None and fig != "fig10":  # fig10 rolls out one policy: nothing to spread
            from .distributed import raise_failures, run_tasks
            from .plan import tasks

            raise_failures(run_tasks(tasks(fig, ctx), ctx, ray, log, label=fig), ctx, log)
        out.mkdir(parents=True, exist_ok=True)
        if fig == "fig10":
            paths = fig10(ctx, policy)
        else:
            paths = {"fig5": fig5, "fig6": fig6, "fig7": fig7, "fig8": fig8, "fig9": fig9}[fig](ctx)
    finally:
        torch.set_num_threads(threads)
    log(f"{fig}: done in {time.perf_counter() - start:.1f} s → {', '.join(str(p) for p in paths)}")
    return paths
