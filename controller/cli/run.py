"""`rescue-ctl run`: one episode flown live through MAVLink, recorded, summarised."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from controller.policy.names import check_policy
from sitl.model import scenario as scenario_mod

from . import signals
from .autopilot import check_autopilot
from .checks import PORT, SEED, UsageProblem, finite_positive, signing
from .checks import failures as _failures
from .checks import host_port as _host_port
from .console import err, out


def _status_table(rows: list[dict]) -> Table:
    table = Table(title="rescue-ctl run", expand=False)
    for col in ("uav", "area", "target", "share", "latency", "energy", "queue", "state"):
        table.add_column(col, justify="left" if col in ("uav", "target", "state") else "right")
    for r in rows:
        table.add_row(*(r[c] for c in ("uav", "area", "target", "share", "latency", "energy", "queue", "state")))
    return table


def run(
    sitl: bool = typer.Option(False, "--sitl", help="Start the SITL as a child process and fly against it."),
    connect: Optional[str] = typer.Option(
        None,
        help="Controller only: udpin://HOST:PORT where UAV 0's "
        "API link arrives (UAV i at PORT+i, GER gateway PORT−10, airship PORT−9); HOST: an address of this machine.",
    ),
    scenario: str = typer.Option("default", help="Preset name or TOML file."),
    policy: str = typer.Option("hg-maddpg", help="A policy name `evaluate` accepts, or a checkpoint path."),
    slots: int = typer.Option(0, help="Fly only the first N slots (0: the whole episode)."),
    speedup: float = typer.Option(1.0, help="SITL simulated seconds per wall second.", callback=finite_positive),
    record: Optional[Path] = typer.Option(None, help="MCAP file (default logs/run-YYYYmmdd-HHMMSS.mcap)."),
    gcs: str = typer.Option("127.0.0.1:14550", help="Ground-station address the SITL also streams to, or none."),
    seed: int = typer.Option(0, help="World seed: the live episode is evaluate's episode 0 of this seed.", **SEED),
    base_port: int = typer.Option(14540, help="UAV i's API link port is base+i (PX4 convention)."),
    fail: list[str] = typer.Option([], help="Fault injection: uavN@slotK stops UAV N answering at slot K."),
    live: bool = typer.Option(
        False, "--live", help="Also serve the recording's channels over the Foxglove WebSocket protocol."
    ),
    live_port: int = typer.Option(8765, help="Port of the --live Foxglove WebSocket server.", **PORT),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    signing_key: Optional[str] = typer.Option(
        None,
        help="MAVLink 2 signing on the controller↔vehicle links (passphrase or 64 hex digits); passed to the SITL.",
    ),
    autopilot: str = typer.Option(
        "builtin",
        help="With --sitl: builtin, px4 (a PX4 SITL per UAV, docs/px4.md) or ardupilot (an ArduCopter SITL per "
        "UAV, docs/ardupilot.md).",
    ),
    px4: Optional[Path] = typer.Option(None, help="PX4 SITL build folder for --autopilot px4 ($RESCUE_PX4_DIR)."),
    ardupilot: Optional[Path] = typer.Option(
        None, help="ArduCopter SITL build folder for --autopilot ardupilot ($RESCUE_ARDUPILOT_DIR)."
    ),
) -> None:
    """Fly one rescue episode through real MAVLink, record it to MCAP, print a summary."""
    import time as _time

    from rich.live import Live

    from controller.live.runner import RunOptions, run_episode
    from sitl.ardupilot import ArduPilotError
    from sitl.px4 import Px4Error

    from .checks import base_port_room, connect_address, new_file, ports_free, tcp_port_free

    if sitl == (connect is not None):
        raise UsageProblem("run: give exactly one of --sitl or --connect udpin://HOST:PORT")
    if slots < 0:
        raise UsageProblem(f"--slots = {slots}: must be ≥ 0")
    if policy == "oracle":
        raise UsageProblem(
            "--policy oracle: the oracle reads the world's realised channel, which a live "
            "controller cannot see; use it with evaluate"
        )
    scn = scenario_mod.load(scenario)
    host = "127.0.0.1"
    if connect is not None:
        host, base_port = connect_address(connect)
    gcs_addr = _host_port("--gcs", gcs)
    base_port_room(base_port, scn.uav.count, gcs_addr)
    _failures(fail, scn.uav.count, min(slots or scn.episode.slots, scn.episode.slots))
    if fail and not sitl:
        raise UsageProblem("--fail needs --sitl (faults are injected in the SITL)")
    signing(signing_key)
    build = check_autopilot(
        "builtin" if autopilot == "builtin" or not sitl else autopilot,
        px4,
        scn,
        speedup,
        base_port,
        signing_key,
        ardupilot,
    )
    make = _policy_factory(policy, scn, seed)
    make()  # a bad checkpoint fails here, before anything starts
    default = Path("logs") / _time.strftime("run-%Y%m%d-%H%M%S.mcap")
    record = new_file("--record", record or default, "recordings", make_folder=record is None)
    ports_free(base_port, scn.uav.count, host, px4=build is not None)
    if live:
        tcp_port_free("--live-port", "127.0.0.1", live_port)

    use_live = err.is_terminal and not json_out
    display = Live(console=err, refresh_per_second=4, transient=False) if use_live else None
    last = {"t": 0.0}

    def on_status(rows):
        if display is not None and _time.monotonic() - last["t"] > 0.2:
            last["t"] = _time.monotonic()
            display.update(_status_table(rows))

    def log(msg: str) -> None:
        err.print(f"run: {msg}", markup=False, highlight=False)

    speed = f"speed-up {speedup:g}" if sitl else "speed-up as the SITL runs"
    err.print(
        f"run: scenario {scn.name}, policy {policy}, seed {seed}, {speed}; "
        f"recording to {record}" + (f"; Foxglove live view ws://localhost:{live_port}" if live else ""),
        markup=False,
        highlight=False,
    )
    if display is not None:
        display.start()
    try:
        options = RunOptions(
            scn,
            scenario,
            make,
            policy,
            record,
            seed=seed,
            slots=slots or None,
            speedup=speedup,
            base_port=base_port,
            listen_host=host,
            gcs=gcs_addr,
            failures=tuple(fail),
            start_sitl=sitl,
            live_port=live_port if live else None,
            signing_secret=signing_key,
            px4_build=build,
            autopilot=autopilot,
        )
        res = run_episode(options, on_status=on_status, log=log)
    except (Px4Error, ArduPilotError) as exc:  # a PX4 or ArduPilot build that does not start: the user's to fix
        raise UsageProblem(str(exc)) from None
    finally:
        if display is not None:
            display.stop()
    _print_run(res, json_out, faults=bool(fail), asked=speedup if sitl else None)
    if res.interrupted:
        if signals.received:
            err.print(f"rescue-ctl: run stopped by {signals.name()}", markup=False, highlight=False)
        raise typer.Exit(signals.exit_code())
    if res.record_failure and not res.error:  # the run flew to its end; its recording did not
        err.print(
            f"rescue-ctl: the recording stopped early: {res.record_failure}; the summary above is the whole run's, "
            f"and rescue-ctl recover {res.record} makes the file whole",
            markup=False,
            highlight=False,
        )
        raise typer.Exit(1)
    if res.error:
        err.print(f"rescue-ctl: run failed: {res.error}", markup=False, highlight=False)
        raise typer.Exit(1)


def _policy_factory(policy: str, scn, seed: int):
    from controller.policy.registry import resolve_policy

    check_policy(policy, "--policy")
    return lambda: resolve_policy(policy, scn, seed)


def _target_cell(name: str, alive: bool, idle: bool) -> str:
    if idle:
        return "no task"
    return name if alive else "lost"


def _losses(lost: dict) -> str:
    """ "; lost: uav1 (slot 2); lost and re-admitted: uav0 (slot 1, back at slot 2)", or ""."""
    gone = [f"{n} (slot {v['slot']})" for n, v in lost.items() if "readmitted_slot" not in v]
    back = [
        f"{n} (slot {v['slot']}, back at slot {v['readmitted_slot']})"
        for n, v in lost.items()
        if "readmitted_slot" in v
    ]
    return (f"; lost: {', '.join(gone)}" if gone else "") + (
        f"; lost and re-admitted: {', '.join(back)}" if back else ""
    )


def _slow_autopilots(speeds: list, asked: float | None) -> str:
    """A line naming the autopilots whose clocks ran below 90 % of the speed-up asked, or ""."""
    slow = [f"uav{i} {v:.3g}×" for i, v in enumerate(speeds) if asked and math.isfinite(v) and v < 0.9 * asked]
    return f"autopilot clocks slower than the speed-up asked ({asked:g}×): {', '.join(slow)}" if slow else ""


def _print_run(res, json_out: bool, faults: bool = False, asked: float | None = None) -> None:
    """The summary table and lines; `faults`: the run injected --fail faults (the slot model has none)."""
    s = res.summary
    if json_out:
        print(
            json.dumps(
                {
                    "record": res.record,
                    "error": res.error,
                    "interrupted": res.interrupted,
                    "summary": s.to_dict() if s else None,
                    "slot_model": res.model,
                    "sitl_stats": res.sitl_stats,
                },
                indent=1,
            )
        )
        return
    if s is not None and s.slots:
        table = Table(title=f"{s.scenario} · {s.policy} · seed {s.seed}")
        for col in ("slot", "area", "target", "share", "latency s", "slot model s", "energy Wh", "queue Wh"):
            table.add_column(col, justify="right")
        for rec, m in zip(s.slots, res.model + [None] * len(s.slots)):
            fmt = lambda v: "\n".join("—" if x is None else f"{x:.2f}" for x in v)  # noqa: E731
            idle = [st == "none" for st in rec.status]  # lost before the slot began: no task
            table.add_row(
                str(rec.slot),
                "\n".join("—" if no else str(a) for a, no in zip(rec.areas, idle)),
                "\n".join(_target_cell(n, a, no) for n, a, no in zip(rec.target_name, rec.alive, idle)),
                "\n".join("—" if no else f"{x:.3f}" for x, no in zip(rec.local_share, idle)),
                fmt(rec.latency_s),
                fmt(m["latency_s"]) if m else "",
                fmt(rec.energy_wh),
                fmt(rec.queue_wh),
            )
        out.print(table)
        if faults:
            out.print("slot model s: the same episode in the slot model, without the --fail faults", highlight=False)
        tasks = ", ".join(f"{n} {k}" for k, n in sorted(s.task_counts().items()))
        out.print(
            f"mean latency {s.mean_latency_s:.3f} s over {len(s.slots)} slots; tasks: {tasks}; wall "
            f"{s.wall_s:.1f} s at {s.sim_speed:.3g}×" + _losses(s.lost),
            markup=False,
            highlight=False,
        )
        slow = _slow_autopilots(s.autopilot_speed, asked)
        if slow:
            out.print(slow, markup=False, highlight=False)
    print(
        f"recording{' (kept)' if res.error else ''}: {res.record}"
        if res.record
        else "no recording kept: the run ended before any MAVLink frame"
    )
