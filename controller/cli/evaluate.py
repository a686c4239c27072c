"""`rescue-ctl evaluate`: a policy rolled out on the slot model, with 95 % intervals."""

from __future__ import annotations

import json

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from controller.policy.names import NAMES, check_policy
from sitl.model import scenario as scenario_mod

from .checks import SEED
from .checks import positive as _positive
from .console import err, out


def evaluate(
    policy: str = typer.Option("greedy", help=f"One of {', '.join(NAMES)}, or a checkpoint file."),
    scenario: str = typer.Option("default", help="Preset name or TOML file."),
    episodes: int = typer.Option(100, help="Number of episodes."),
    seed: int = typer.Option(0, help="Seed: episode e uses stream (seed, e).", **SEED),
    batch: int = typer.Option(256, help="Worlds stepped together."),
    json_out: bool = typer.Option(False, "--json", help="Print the report as JSON."),
) -> None:
    """Roll out a policy and report latency, completion, energy, queues and P3 cost with 95 % intervals."""
    from controller.learning.evaluate import METRICS
    from controller.learning.evaluate import evaluate as run

    check_policy(policy)
    _positive("--episodes", episodes)
    _positive("--batch", batch)
    scn = scenario_mod.load(scenario)
    total = episodes * scn.episode.slots
    with Progress(
        TextColumn(f"{policy} on {scn.name}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("episode-slots"),
        TimeElapsedColumn(),
        console=err,
        transient=True,
        disable=not err.is_terminal,
    ) as bar:
        task = bar.add_task("eval", total=total)
        report = run(scn, policy, episodes, seed, batch, progress=lambda n: bar.advance(task, n))
    if json_out:
        print(json.dumps(report, indent=2))
        return
    table = Table(title=f"{policy} on {scn.name}: {episodes} episodes, seed {seed}")
    table.add_column("metric")
    table.add_column("mean", justify="right")
    table.add_column("95 % interval", justify="right")
    for key, label in METRICS.items():
        m = report["metrics"][key]
        if m["mean"] is None:
            table.add_row(label, "—", "—")
            continue
        lo, hi = m["ci95"]
        table.add_row(label, f"{m['mean']:.4g}", f"[{lo:.4g}, {hi:.4g}]")
    out.print(table)
    out.print(f"tasks {report['tasks']}, failed (deadline missed) {report['failures']}")
