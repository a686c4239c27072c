"""`rescue-ctl replay`: a recording summarised or re-sent to a ground station."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from .checks import UsageProblem
from .checks import host_port as _host_port
from .console import err, out


def replay(
    file: Path = typer.Argument(..., help="An MCAP recording of rescue-ctl run."),
    to: Optional[str] = typer.Option(None, help="Re-send its raw MAVLink to this HOST:PORT (a ground station)."),
    speed: float = typer.Option(1.0, help="Replay speed for --to (recorded gaps ÷ speed); inf: no waiting."),
    direction: str = typer.Option("rx", help="Which frames --to re-sends: rx (from the vehicles) or tx."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Summarise a recording (duration, vehicles, frames per link, decisions, mean latency) or re-send it."""
    from mavlink_bridge.recorder import RecordingError
    from mavlink_bridge.replay import resend, summarise

    if not file.is_file():
        what = "a folder, not a recording" if file.is_dir() else "no such file"
        raise UsageProblem(f"replay: {file}: {what}")
    if not speed > 0:
        raise UsageProblem(f"--speed = {speed}: must be > 0 (inf for as fast as possible)")
    if direction not in ("rx", "tx"):
        raise UsageProblem(f"--direction = {direction!r}: use rx or tx")
    target = _host_port("--to", to) if to is not None else None
    try:
        s = summarise(file)
    except RecordingError as exc:
        raise UsageProblem(f"replay: {exc}") from None
    if json_out:
        print(json.dumps({k: v for k, v in s.items()}, indent=1))
    else:
        meta = s["metadata"].get("rescue-ctl", {})
        out.print(
            f"{file}: {s['duration_s']:.1f} s, {s['messages']} messages"
            + (
                f"; scenario {meta.get('scenario')}, policy {meta.get('policy')}, seed {meta.get('seed')}"
                if meta
                else ""
            ),
            markup=False,
            highlight=False,
        )
        out.print(
            f"vehicles: {', '.join(s['vehicles']) or '—'}; MAVLink systems {s['sysids']}", markup=False, highlight=False
        )
        table = Table(title="frames per link")
        for col in ("link", "rx (from the system)", "tx (from the controller)"):
            table.add_column(col, justify="left" if col == "link" else "right")
        for link, n in sorted(s["frames"].items()):
            table.add_row(link, str(n.get("rx", 0)), str(n.get("tx", 0)))
        out.print(table)
        lat = s["mean_latency_s"]
        out.print(
            f"decisions: {s['decisions']} slots; mean latency " + ("—" if lat is None else f"{lat:.3f} s"),
            markup=False,
            highlight=False,
        )
    sent = ""
    if target is not None:
        n = resend(file, target[0], target[1], speed=speed, direction=direction)
        sent = f"sent {n} {direction} frames to {target[0]}:{target[1]}"
    if not s["complete"]:  # one line: what was wrong, and what was done up to there
        raise UsageProblem(
            f"replay: {file}: {s['error'] or 'the recording is incomplete'} "
            f"(summarised{' and ' + sent if sent else ''} up to there; rescue-ctl recover {file} "
            "makes it whole)"
        )
    if sent:
        err.print(f"replay: {sent}", markup=False, highlight=False)
