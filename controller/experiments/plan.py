"""The independent runs of a figure, listed ahead of it so that they can run in parallel.

`tasks(fig, ctx)` walks the same sweeps as the figure modules and lists every
training run (with its evaluation) and every heuristic evaluation they will ask
`Context` for. A cluster runs the list; the driver files the results into the
run cache and the evaluation memo; then the figure module runs unchanged and
finds every run and evaluation done, so its CSV and tables are the ones the
sequential path writes. A run missing from the list is not an error: the figure
trains it itself (`Context.trained` counts such runs).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sitl.model.scenario import Scenario

from .runs import EVALUATED, LEARNED, PANELS, Context


@dataclass(frozen=True)
class RunTask:
    """One independent run: train `method` (a learner) and evaluate it, or evaluate a heuristic."""

    run_id: str
    """The run's folder name under out/runs/ (learners), or method-seed-setting (heuristics)."""
    scenario: Scenario
    method: str
    seed: int
    overrides: dict = field(default_factory=dict)
    checkpoints: int = 1
    evaluate: bool = True
    """Evaluate the trained policy (fig7 evaluates along training instead)."""
    policy: bytes | None = None
    """A cached run's policy.pt: evaluate it without training."""

    @property
    def learned(self) -> bool:
        return self.method in LEARNED


def tasks(fig: str, ctx: Context) -> list[RunTask]:
    """Every run of figure `fig` that the run cache and evaluation memo do not hold yet."""
    wanted: list[tuple[Scenario, str, int, dict, int, bool]] = []

    def methods_on(scn: Scenario, checkpoints: int = 1, evaluate: bool = True) -> None:
        for algo in LEARNED:
            wanted.extend((scn, algo, s, {}, checkpoints, evaluate) for s in ctx.seeds)
        heuristics(scn)

    def heuristics(scn: Scenario) -> None:
        for name in EVALUATED:
            wanted.extend((scn, name, s, {}, 1, True) for s in ctx.seeds)

    quick = ctx.budget.quick
    if fig == "fig5":
        methods_on(ctx.scenario())
    elif fig == "fig6":
        scn = ctx.scenario()
        heuristics(scn)
        for sweep in PANELS["fig6"]:
            for v in sweep.points(quick):
                wanted.extend((scn, "hg-maddpg", s, sweep.learner(v), 1, True) for s in ctx.seeds)
    elif fig in ("fig7", "fig8", "fig9"):
        k = max(2, ctx.budget.checkpoints) if fig == "fig7" else 1
        for sweep in PANELS[fig]:
            for v in sweep.points(quick):
                scn = ctx.sweep_scenario(sweep, v)
                methods_on(scn, k, evaluate=fig != "fig7")
    # fig10 rolls out one policy: nothing to spread
    return pending(ctx, wanted)


def pending(ctx: Context, wanted) -> list[RunTask]:
    """Tasks for (scenario, method, seed, overrides, checkpoints, evaluate) tuples, less those the
    run cache and the evaluation memo hold, each run once."""
    out: dict = {}
    for scn, method, seed, overrides, checkpoints, evaluate in wanted:
        if method in LEARNED:
            _, run_dir = ctx.run_key(scn, method, seed, overrides, checkpoints)
            run_id = dedupe = run_dir.name
            run = ctx.cached(scn, method, seed, overrides, checkpoints)
            if run is not None and (not evaluate or ctx.eval_key(scn, run, seed) in ctx._evals):
                continue
            policy = run.policy.read_bytes() if run is not None else None
        else:
            dedupe = ctx.eval_key(scn, method, seed)  # the base setting recurs under other names
            if dedupe in ctx._evals:
                continue
            run_id = f"{method}-s{seed}-{scn.name}"
            policy = None
        if dedupe not in out:
            out[dedupe] = RunTask(run_id, scn, method, seed, dict(overrides), checkpoints, evaluate, policy)
    return list(out.values())
