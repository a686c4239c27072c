"""`rescue-ctl recover`: a recording cut by a crash or kill -9, rewritten whole (`mavlink_bridge.recover`)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .checks import UsageProblem


def recover_command(
    file: Path = typer.Argument(..., help="An MCAP recording cut short (no summary or footer)."),
    out: Optional[Path] = typer.Option(
        None, help="Where to write (default FILE.recovered.mcap beside it); never overwritten."
    ),
) -> None:
    """Rewrite a cut recording into a complete, indexed MCAP file, keeping every flushed message."""
    from mavlink_bridge.recorder import RecordingError
    from mavlink_bridge.recover import recover

    if not file.is_file():
        what = "a folder, not a recording" if file.is_dir() else "no such file"
        raise UsageProblem(f"recover: {file}: {what}")
    try:
        res = recover(file, out)
    except RecordingError as exc:
        raise UsageProblem(f"recover: {exc}") from None
    state = "was complete" if res.complete else f"read up to {res.stopped}"
    typer.echo(
        f"recover: {file} {state}; wrote {res.messages} messages on {len(res.topics)} topics to {res.out}", err=True
    )
    typer.echo(str(res.out))
