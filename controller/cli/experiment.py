"""`rescue-ctl experiment`: a figure of the paper regenerated (SPEC §12)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from .checks import UsageProblem


def experiment(
    fig: str = typer.Argument(..., help="fig5 … fig10, or all."),
    quick: bool = typer.Option(False, "--quick", help="A small version that finishes in minutes."),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace figN.* already in --out (its run cache is reused)."
    ),
    seeds: int = typer.Option(0, help="Seeds per point (0: 3, or 2 with --quick)."),
    out: Path = typer.Option(Path("runs/experiments"), help="Directory for the PNG, CSV and table."),
    ray: Optional[str] = typer.Option(
        None,
        "--ray",
        metavar="[ADDRESS]",
        help="Runs as Ray tasks: alone a local Ray; auto, HOST:PORT or ray://HOST:PORT a cluster (docs/cluster.md).",
    ),
) -> None:
    """Regenerate a figure of the paper (SPEC §12) with our baselines and oracle beside it."""
    from controller.experiments.figures import EXPERIMENTS, run_experiment

    from .checks import experiment_out

    figs = EXPERIMENTS if fig == "all" else (fig,)
    if fig != "all" and fig not in EXPERIMENTS:
        raise UsageProblem(f"experiment '{fig}': use one of {', '.join(EXPERIMENTS)} or all")
    if seeds < 0:
        raise UsageProblem(f"--seeds = {seeds}: must be ≥ 0 (0: 3 seeds, or 2 with --quick)")
    n = seeds or (2 if quick else 3)
    if ray is not None:
        from controller.experiments.distributed import check_address

        check_address(ray)  # before --out is made
    experiment_out(out, figs, overwrite)
    for f in figs:
        paths = run_experiment(f, out, quick=quick, seeds=n, ray=ray, log=lambda m: print(m, file=sys.stderr))
        for p in paths:
            print(p)
