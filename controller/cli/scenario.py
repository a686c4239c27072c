"""`rescue-ctl scenario show|validate`: a scenario resolved, or a file checked."""

from __future__ import annotations

from pathlib import Path

import typer

from sitl.model import scenario as scenario_mod

from .console import out

scenario_app = typer.Typer(help="Inspect and check scenario files.", no_args_is_help=True)


@scenario_app.command("show")
def scenario_show(name: str = typer.Argument(..., help="Preset name or TOML file.")) -> None:
    """Print the resolved scenario as TOML, with its derived values."""
    scn = scenario_mod.load(name)
    out.print(scn.to_toml(), markup=False, highlight=False, end="")
    cols, rows = scn.grid
    out.print(
        f"\n# derived: grid {cols}×{rows}, K_max {scn.k_max}, energy budget Ē_u "
        f"{scn.energy_budget_wh:g} Wh, airship at {list(scn.airship_xyz)}, digest {scn.digest()}",
        markup=False,
        highlight=False,
    )


@scenario_app.command("validate")
def scenario_validate(path: Path = typer.Argument(..., help="Scenario TOML file.")) -> None:
    """Check a scenario file; exit 2 with one line naming the problem."""
    scn = scenario_mod.load(str(path))
    out.print(f"{path}: ok ({scn.name}, digest {scn.digest()})", markup=False, highlight=False)
