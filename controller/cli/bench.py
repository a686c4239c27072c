"""`rescue-ctl bench`: performance figures, each a ratio against an anchor of the same run."""

from __future__ import annotations

import json

import typer
from rich.table import Table

from .console import err, out


def bench(
    json_out: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
    quick: bool = typer.Option(False, "--quick", help="Short measurements (for smoke tests)."),
) -> None:
    """Performance figures, each a ratio against an anchor measured in the same run."""
    # each figure's "target_met" (JSON) and "met" column: true / met where every bound of its target
    # holds, false / not met where one fails, null / — for a figure that is only reported
    from controller.bench.figures import run_all

    figures = run_all(quick=quick, log=lambda s: err.print(s, markup=False, highlight=False))
    if json_out:
        print(json.dumps(figures, indent=2))
        return
    table = Table(title="rescue-ctl bench")
    for col in ("figure", "value", "anchor", "ratio", "target", "met"):
        table.add_column(col, justify="left" if col == "figure" else "right")
    for f in figures["figures"]:
        anchor = f"{f['anchor']:.4g} {f['unit']}" + (f" ({f['anchor_note']})" if "anchor_note" in f else "")
        met = {True: "met", False: "not met", None: "—"}[f.get("target_met")]
        table.add_row(
            f["name"], f"{f['value']:.4g} {f['unit']}", anchor, f"{f['ratio']:.3g}×", f.get("target", ""), met
        )
        if "strict_anchor" in f:
            table.add_row(
                "  vs stricter anchor (W=1, UAVs vectorised)",
                "",
                f"{f['strict_anchor']:.4g} {f['unit']}",
                f"{f['strict_ratio']:.2f}×",
                "",
                "",
            )
    out.print(table)
