"""The `rescue-ctl` command line (DESIGN.md: command-line contract).

Exit codes: 0 success; 2 bad input, with one line naming the problem; 1 a
runtime failure. Progress goes to stderr so that `--json` output stays clean.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from sitl.model import scenario as scenario_mod
from policies.checkpoint import CheckpointError
from sitl.model.scenario import ScenarioError

from .baselines import POLICIES
from .cli_checks import PORT, SEED, UsageProblem, finite, finite_positive
from .px4_cmd import check_autopilot, px4_autopilots, px4_instances
from .cli_checks import failures as _failures, host_port as _host_port, positive as _positive
from .distributed import ClusterProblem, RayOptionCommand
from .registry import NAMES, PolicyNameError, check_policy
from .recover import recover_command
from .sweep import sweep as sweep_command

app = typer.Typer(
    name="rescue-ctl",
    help="Learned UAV rescue mission control (HG-MADDPG): slot model, baselines, SITL.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
scenario_app = typer.Typer(help="Inspect and check scenario files.", no_args_is_help=True)
app.add_typer(scenario_app, name="scenario")
app.command("sweep", cls=RayOptionCommand)(sweep_command)
app.command("recover")(recover_command)

# soft_wrap: a message is one line whatever the terminal width (or none, in a pipe),
# so long paths never split a line that scripts and tests grep for.
err = Console(stderr=True, soft_wrap=True)
out = Console(soft_wrap=True)


# -- scenario -------------------------------------------------------------------


@scenario_app.command("show")
def scenario_show(name: str = typer.Argument(..., help="Preset name or TOML file.")) -> None:
    """Print the resolved scenario as TOML, with its derived values."""
    scn = scenario_mod.load(name)
    out.print(scn.to_toml(), markup=False, highlight=False, end="")
    cols, rows = scn.grid
    out.print(
        f"\n# derived: grid {cols}×{rows}, K_max {scn.k_max}, energy budget Ē_u "
        f"{scn.energy_budget_wh:g} Wh, airship at {list(scn.airship_xyz)}, digest {scn.digest()}",
        markup=False, highlight=False,
    )


@scenario_app.command("validate")
def scenario_validate(path: Path = typer.Argument(..., help="Scenario TOML file.")) -> None:
    """Check a scenario file; exit 2 with one line naming the problem."""
    scn = scenario_mod.load(str(path))
    out.print(f"{path}: ok ({scn.name}, digest {scn.digest()})", markup=False, highlight=False)


# -- evaluate -------------------------------------------------------------------


@app.command()
def evaluate(
    policy: str = typer.Option("greedy", help=f"One of {', '.join(NAMES)}, or a checkpoint file."),
    scenario: str = typer.Option("default", help="Preset name or TOML file."),
    episodes: int = typer.Option(100, help="Number of episodes."),
    seed: int = typer.Option(0, help="Seed: episode e uses stream (seed, e).", **SEED),
    batch: int = typer.Option(256, help="Worlds stepped together."),
    json_out: bool = typer.Option(False, "--json", help="Print the report as JSON."),
) -> None:
    """Roll out a policy and report latency, completion, energy, queues and P3 cost with 95 % intervals."""
    from .evaluate import METRICS, evaluate as run

    check_policy(policy)
    _positive("--episodes", episodes)
    _positive("--batch", batch)
    scn = scenario_mod.load(scenario)
    total = episodes * scn.episode.slots
    with Progress(TextColumn(f"{policy} on {scn.name}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("episode-slots"), TimeElapsedColumn(), console=err,
                  transient=True, disable=not err.is_terminal) as bar:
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


# -- train ----------------------------------------------------------------------


@app.command()
def train(
    ctx: typer.Context,
    recipe: Optional[str] = typer.Option(None, help="Shipped recipe name or TOML file; given options and --set override it."),
    algo: str = typer.Option("hg-maddpg", help="hg-maddpg, maddpg or mappo."),
    scenario: str = typer.Option("paper-fig9", help="Preset name or TOML file."),
    episodes: int = typer.Option(300, help="Episodes in total (W run in parallel per iteration)."),
    seed: int = typer.Option(0, help="Seeds numpy, torch and the worlds.", **SEED),
    out: Path = typer.Option(Path("runs/train"), help="Directory for checkpoint.pt, policy.pt, scalars.csv."),
    resume: bool = typer.Option(False, "--resume", help="Continue from out/checkpoint.pt."),
    worlds: int = typer.Option(16, help="Worlds stepped together (episodes per iteration)."),
    batch: int = typer.Option(0, help="Mini-batch size (0: the algorithm's default)."),
    lr: float = typer.Option(0.0, help="Learning rate for actor and critic (0: default).", callback=finite),
    diffusion_steps: int = typer.Option(0, help="T of the diffusion actor (0: default 5)."),
    threads: int = typer.Option(1, help="torch CPU threads (1 is fastest on a busy 2-core machine)."),
    bc_weight: float = typer.Option(-1.0, help="hg-maddpg: weight of the S37 denoising loss on "
                                    "high-value replay actions (−1: default).", callback=finite),
    demos: Optional[str] = typer.Option(None, help="hg-maddpg/maddpg: a heuristic (e.g. greedy) whose episodes "
                                        "seed the replay and a behaviour-cloning term (DDPG from demonstrations)."),
    demo_episodes: int = typer.Option(200, help="Episodes of --demos to record."),
    demo_weight: float = typer.Option(1.0, help="Weight of the behaviour-cloning term on --demos.", callback=finite),
    critic_layers: int = typer.Option(0, help="hg-maddpg/maddpg: hidden layers per critic (0: SPEC's one)."),
    set_: list[str] = typer.Option([], "--set", help="KEY=VALUE: any setting of the learner's config "
                                   "(policies/maddpg.py MADDPGConfig, policies/mappo.py MAPPOConfig); repeatable, "
                                   "applied after the flags above."),
) -> None:
    """Train HG-MADDPG, MADDPG or MAPPO on the vectorised environment, with resumable checkpoints."""
    import torch

    from .cli_checks import train_out
    from .recipe import apply as apply_recipe
    from .train import ALGOS, config_class, parse_overrides, train as run

    (algo, scenario, episodes, seed, worlds, demos, demo_episodes, demo_weight), base = apply_recipe(recipe, ctx)
    if algo not in ALGOS:
        raise UsageProblem(f"--algo '{algo}': use one of {', '.join(ALGOS)}")
    _positive("--episodes", episodes)
    _positive("--worlds", worlds)
    _positive("--threads", threads)
    overrides: dict = base
    if batch:
        if algo == "mappo":
            raise UsageProblem("--batch applies to hg-maddpg and maddpg (MAPPO uses whole rollouts)")
        overrides["batch"] = _positive("--batch", batch)
    if lr:
        if lr < 0:
            raise UsageProblem(f"--lr = {lr}: must be > 0")
        overrides.update({"lr_actor": lr, "lr_critic": lr} if algo != "mappo"
                         else {"actor_lr": lr, "critic_lr": lr})
    if diffusion_steps:
        if algo != "hg-maddpg":
            raise UsageProblem("--diffusion-steps applies to hg-maddpg only")
        overrides["diffusion_steps"] = _positive("--diffusion-steps", diffusion_steps)
    if bc_weight >= 0:
        if algo != "hg-maddpg":
            raise UsageProblem("--bc-weight applies to hg-maddpg only")
        overrides["bc_weight"] = bc_weight
    if demos is not None:
        if algo == "mappo":
            raise UsageProblem("--demos applies to hg-maddpg and maddpg (off-policy learners)")
        if demos not in POLICIES or demos == "oracle":
            raise UsageProblem(f"--demos {demos!r}: use a heuristic ({', '.join(p for p in POLICIES if p != 'oracle')})")
        _positive("--demo-episodes", demo_episodes)
        if not demo_weight >= 0:
            raise UsageProblem(f"--demo-weight = {demo_weight}: must be ≥ 0")
        overrides["demo_weight"] = demo_weight
    if critic_layers:
        if algo == "mappo":
            raise UsageProblem("--critic-layers applies to hg-maddpg and maddpg")
        overrides["critic_layers"] = _positive("--critic-layers", critic_layers)
    try:
        overrides.update(parse_overrides(algo, set_))
        config_class(algo)(**({"algo": algo} if algo != "mappo" else {}), **overrides)  # checks the values
    except ValueError as e:
        raise UsageProblem(str(e)) from None
    if overrides.get("demo_pretrain") and demos is None:
        raise UsageProblem("--set demo_pretrain: pre-training clones demonstrations; add --demos (e.g. greedy)")
    train_out(out, resume)
    torch.set_num_threads(threads)
    scn = scenario_mod.load(scenario)
    with Progress(TextColumn(f"{algo} on {scn.name}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("episodes {task.fields[info]}"), TimeElapsedColumn(),
                  console=err, disable=not err.is_terminal) as bar:
        task = bar.add_task("train", total=episodes, info="")

        def progress(n: int, row: dict) -> None:
            if "pretrain" in row:
                bar.update(task, info=f"pre-training {row['pretrain']} updates, demo loss {row['losses/demo']:.3g}")
                return
            info = (f"reward {row['charts/episode_reward']:.3g}  P3 {row['charts/p3_cost']:.4g}  "
                    f"critic {row.get('losses/critic', row.get('losses/value', float('nan'))):.3g}  "
                    f"{row['charts/updates_per_s']:.1f} upd/s")
            bar.update(task, advance=n, info=info)

        row = run(algo, scn, episodes, seed, out, resume=resume, worlds=worlds,
                  overrides=overrides, progress=progress, demos=demos, demo_episodes=demo_episodes)
    out_print = (f"trained {algo} on {scn.name}: {row.get('episodes')} episodes, "
                 f"last P3 cost {row.get('charts/p3_cost', float('nan')):.4g}, "
                 f"{row.get('charts/wall_s', 0):.0f} s; wrote {out}/policy.pt, checkpoint.pt, scalars.csv")
    print(out_print)


# -- sitl -------------------------------------------------------------------------


def _signing(secret: Optional[str]) -> Optional[bytes]:
    from mavlink_bridge.signing import signing_key

    if secret is None:
        return None
    if not secret.strip():
        raise UsageProblem("--signing-key: empty; give a passphrase or 64 hex digits")
    return signing_key(secret)


@app.command("sitl")
def sitl_command(
    scenario: str = typer.Option("default", help="Preset name or TOML file."),
    speedup: float = typer.Option(1.0, help="Simulated seconds per wall-clock second.", callback=finite_positive),
    base_port: int = typer.Option(14540, help="UAV i sends its API link to API-HOST:(base+i)."),
    api_host: str = typer.Option("127.0.0.1", help="Host of the API links (the controller, MAVSDK)."),
    gcs: str = typer.Option("127.0.0.1:14550", help="Ground-station address (HOST:PORT), or none."),
    seed: int = typer.Option(0, help="Seed of the world (map, tasks, channel): episode 0 of evaluate --seed.", **SEED),
    fail: list[str] = typer.Option([], help="Fault injection: uavN@slotK stops UAV N answering at slot K."),
    stats: Optional[Path] = typer.Option(None, help="Write per-system link statistics (JSON) here on exit."),
    signing_key: Optional[str] = typer.Option(None, help="MAVLink 2 signing: a passphrase (SHA-256, as MAVProxy "
                                              "and QGC) or 64 hex digits; unsigned commands are refused."),
    lockstep: bool = typer.Option(False, help="Fixed physics steps (deterministic results for the same commands)."),
    physics_hz: float = typer.Option(20.0, help="Physics and flight-control rate, steps per simulated second."),
    bind: str = typer.Option("127.0.0.1", help="Address the systems bind; 0.0.0.0 exposes them to the network."),
    autopilot: str = typer.Option("builtin", help="builtin, px4 (PX4 SITL per UAV) or px4-external (docs/px4.md)."),
    px4: Optional[Path] = typer.Option(None, help="PX4 SITL build folder for --autopilot px4 ($RESCUE_PX4_DIR)."),
    link_loss: float = typer.Option(0.0, help="Bad radio: drop each datagram, each way, with this probability."),
    link_dup: float = typer.Option(0.0, help="Bad radio: send a datagram twice with this probability."),
    link_reorder: float = typer.Option(0.0, help="Bad radio: swap a datagram with the next with this probability."),
    link_seed: int = typer.Option(0, help="Seed of the bad radio's random streams (per system and direction).", **SEED),
) -> None:
    """Run the SITL (UAVs, GER gateway, airship; MAVLink 2 over UDP, PX4 identities) until SIGINT or SIGTERM."""
    import os
    import signal

    from mavlink_bridge.contract import (AIRSHIP_PORT_OFFSET, AIRSHIP_SYSID, GATEWAY_PORT_OFFSET, GATEWAY_SYSID,
                                         uav_port)
    from sitl.model.world import uav_start_positions
    from sitl.fleet import PARENT_ENV, Fleet, end_with_parent

    from .cli_checks import base_port_room, bind_host, link_faults, new_file

    bind_host(bind)
    if not 1.0 <= physics_hz <= 1000.0:
        raise UsageProblem(f"--physics-hz = {physics_hz}: must be in 1…1000")
    scn = scenario_mod.load(scenario)
    if stats is not None:
        new_file("--stats", stats)
    gcs_addr = _host_port("--gcs", gcs)
    api = _host_port("--api-host", f"{api_host}:{base_port}")[0]
    base_port_room(base_port, scn.uav.count, gcs_addr)
    failures = _failures(fail, scn.uav.count)
    build = check_autopilot(autopilot, px4, scn, speedup, base_port, signing_key)
    faults = link_faults(link_loss, link_dup, link_reorder, link_seed)
    z = scn.zone
    fleet = Fleet(scn.uav.count, speedup=speedup, base_port=base_port, gcs=gcs_addr, api_host=api,
                  origin=(z.origin_lat, z.origin_lon, z.origin_alt_m),
                  homes=[tuple(p) for p in uav_start_positions(scn)], scenario=scn, seed=seed,
                  failures=failures, signing_key=_signing(signing_key), lockstep=lockstep,
                  physics_dt=1.0 / physics_hz, bind_host=bind, px4_instances=px4_instances(autopilot, scn),
                  link_faults=faults)

    def stop(signum, frame):  # SIGTERM ends the run as Ctrl-C does
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    end_with_parent(os.environ.get(PARENT_ENV))
    to_gcs = f", GCS → udp {gcs_addr[0]}:{gcs_addr[1]}" if gcs_addr else ""
    try:
        with px4_autopilots(build, scn, speedup), fleet:
            print(f"sitl: scenario {scn.name}, seed {seed}, {scn.uav.count} UAVs, {scn.ger.count} GERs, "
                  f"speed-up {speedup:g}", flush=True)
            for i in range(scn.uav.count):
                print(f"  uav{i}: sysid {i + 1} ({'PX4 quadrotor' if autopilot == 'builtin' else f'PX4 SITL instance {i}'}),"
                      f" API link → udp {api}:{uav_port(base_port, i)}{to_gcs}", flush=True)
            print(f"  airship: sysid {AIRSHIP_SYSID}, → udp {api}:{base_port + AIRSHIP_PORT_OFFSET}{to_gcs}",
                  flush=True)
            print(f"  ger-gateway: sysid {GATEWAY_SYSID} ({scn.ger.count} GERs), "
                  f"→ udp {api}:{base_port + GATEWAY_PORT_OFFSET}{to_gcs}", flush=True)
            print("  connect MAVSDK with udpin://0.0.0.0:" + str(base_port) + "; Ctrl-C to stop", flush=True)
            fleet.serve_forever()
    finally:
        if stats is not None:  # checked at the start; the folder may still vanish during the run
            try:
                stats.write_text(json.dumps({n.NAME + str(n.sysid): n.link_stats() for n in fleet.nodes}, indent=1))
            except OSError as exc:
                print(f"sitl: --stats {stats}: not written ({exc.strerror})", file=sys.stderr, flush=True)
    print("sitl: stopped", flush=True)


# -- run --------------------------------------------------------------------------


def _status_table(rows: list[dict]) -> Table:
    table = Table(title="rescue-ctl run", expand=False)
    for col in ("uav", "area", "target", "share", "latency", "energy", "queue", "state"):
        table.add_column(col, justify="left" if col in ("uav", "target", "state") else "right")
    for r in rows:
        table.add_row(*(r[c] for c in ("uav", "area", "target", "share", "latency", "energy", "queue", "state")))
    return table


@app.command()
def run(
    sitl: bool = typer.Option(False, "--sitl", help="Start the SITL as a child process and fly against it."),
    connect: Optional[str] = typer.Option(None, help="Controller only: udpin://HOST:PORT where UAV 0's "
                                          "API link arrives (UAV i at PORT+i, GER gateway PORT−10, airship PORT−9); HOST: an address of this machine."),
    scenario: str = typer.Option("default", help="Preset name or TOML file."),
    policy: str = typer.Option("hg-maddpg", help="A policy name `evaluate` accepts, or a checkpoint path."),
    slots: int = typer.Option(0, help="Fly only the first N slots (0: the whole episode)."),
    speedup: float = typer.Option(1.0, help="SITL simulated seconds per wall second.", callback=finite_positive),
    record: Optional[Path] = typer.Option(None, help="MCAP file (default logs/run-YYYYmmdd-HHMMSS.mcap)."),
    gcs: str = typer.Option("127.0.0.1:14550", help="Ground-station address the SITL also streams to, or none."),
    seed: int = typer.Option(0, help="World seed: the live episode is evaluate's episode 0 of this seed.", **SEED),
    base_port: int = typer.Option(14540, help="UAV i's API link port is base+i (PX4 convention)."),
    fail: list[str] = typer.Option([], help="Fault injection: uavN@slotK stops UAV N answering at slot K."),
    live: bool = typer.Option(False, "--live", help="Also serve the recording's channels over the Foxglove "
                              "WebSocket protocol."),
    live_port: int = typer.Option(8765, help="Port of the --live Foxglove WebSocket server.", **PORT),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    signing_key: Optional[str] = typer.Option(None, help="MAVLink 2 signing on the controller↔vehicle links "
                                              "(passphrase or 64 hex digits); passed to the SITL."),
    autopilot: str = typer.Option("builtin", help="With --sitl: builtin, or px4 (a PX4 SITL per UAV, docs/px4.md)."),
    px4: Optional[Path] = typer.Option(None, help="PX4 SITL build folder for --autopilot px4 ($RESCUE_PX4_DIR)."),
) -> None:
    """Fly one rescue episode through real MAVLink, record it to MCAP, print a summary."""
    import time as _time

    from rich.live import Live

    from .cli_checks import base_port_room, connect_address, new_file, ports_free
    from .runner import run_episode

    if sitl == (connect is not None):
        raise UsageProblem("run: give exactly one of --sitl or --connect udpin://HOST:PORT")
    if slots < 0:
        raise UsageProblem(f"--slots = {slots}: must be ≥ 0")
    if policy == "oracle":
        raise UsageProblem("--policy oracle: the oracle reads the world's realised channel, which a live "
                           "controller cannot see; use it with evaluate")
    scn = scenario_mod.load(scenario)
    host = "127.0.0.1"
    if connect is not None:
        host, base_port = connect_address(connect)
    gcs_addr = _host_port("--gcs", gcs)
    base_port_room(base_port, scn.uav.count, gcs_addr)
    _failures(fail, scn.uav.count)
    if fail and not sitl:
        raise UsageProblem("--fail needs --sitl (faults are injected in the SITL)")
    _signing(signing_key)
    build = check_autopilot("builtin" if autopilot == "builtin" or not sitl else autopilot, px4, scn, speedup,
                            base_port, signing_key)
    make = _policy_factory(policy, scn, seed)
    make()  # a bad checkpoint fails here, before anything starts
    record = new_file("--record", record or Path("logs") / _time.strftime("run-%Y%m%d-%H%M%S.mcap"),
                      "recordings")
    ports_free(base_port, scn.uav.count, host)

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
    err.print(f"run: scenario {scn.name}, policy {policy}, seed {seed}, {speed}; "
              f"recording to {record}" + (f"; Foxglove live view ws://localhost:{live_port}" if live else ""),
              markup=False, highlight=False)
    if display is not None:
        display.start()
    try:
        res = run_episode(scn, scenario, make, policy, seed=seed, slots=slots or None, speedup=speedup,
                          base_port=base_port, listen_host=host, gcs=gcs_addr, record=record, failures=fail,
                          start_sitl=sitl, live_port=live_port if live else None, on_status=on_status, log=log,
                          signing_secret=signing_key, px4_build=build, autopilot=autopilot)
    finally:
        if display is not None:
            display.stop()
    _print_run(res, json_out)
    if res.interrupted:
        raise typer.Exit(130)
    if res.error:
        err.print(f"rescue-ctl: run failed: {res.error}", markup=False, highlight=False)
        raise typer.Exit(1)


def _policy_factory(policy: str, scn, seed: int):
    from .registry import resolve_policy

    check_policy(policy, "--policy")
    return lambda: resolve_policy(policy, scn, seed)


def _print_run(res, json_out: bool) -> None:
    s = res.summary
    if json_out:
        print(json.dumps({"record": res.record, "error": res.error, "interrupted": res.interrupted,
                          "summary": s.to_dict() if s else None, "slot_model": res.model,
                          "sitl_stats": res.sitl_stats}, indent=1))
        return
    if s is not None and s.slots:
        table = Table(title=f"{s.scenario} · {s.policy} · seed {s.seed}")
        for col in ("slot", "area", "target", "share", "latency s", "slot model s", "energy Wh", "queue Wh"):
            table.add_column(col, justify="right")
        for rec, m in zip(s.slots, res.model + [None] * len(s.slots)):
            fmt = lambda v: "\n".join("—" if x is None else f"{x:.2f}" for x in v)  # noqa: E731
            table.add_row(str(rec.slot), "\n".join(map(str, rec.areas)),
                          "\n".join(n if a else "lost" for n, a in zip(rec.target_name, rec.alive)),
                          "\n".join(f"{x:.3f}" for x in rec.local_share), fmt(rec.latency_s),
                          fmt(m["latency_s"]) if m else "", fmt(rec.energy_wh), fmt(rec.queue_wh))
        out.print(table)
        tasks = ", ".join(f"{n} {k}" for k, n in sorted(s.task_counts().items()))
        out.print(f"mean latency {s.mean_latency_s:.3f} s over {len(s.slots)} slots; tasks: {tasks}; wall "
                  f"{s.wall_s:.1f} s at {s.sim_speed:.3g}×" + (f"; lost: {', '.join(s.lost)}" if s.lost else ""),
                  markup=False, highlight=False)
    print(f"recording{' (kept)' if res.error else ''}: {res.record}" if res.record else
          "no recording kept: the run ended before any MAVLink frame")


@app.command()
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
        raise UsageProblem(f"replay: {file}: no such file")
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
        out.print(f"{file}: {s['duration_s']:.1f} s, {s['messages']} messages"
                  + (f"; scenario {meta.get('scenario')}, policy {meta.get('policy')}, seed {meta.get('seed')}"
                     if meta else ""), markup=False, highlight=False)
        out.print(f"vehicles: {', '.join(s['vehicles']) or '—'}; MAVLink systems {s['sysids']}",
                  markup=False, highlight=False)
        table = Table(title="frames per link")
        for col in ("link", "rx (from the system)", "tx (from the controller)"):
            table.add_column(col, justify="left" if col == "link" else "right")
        for link, n in sorted(s["frames"].items()):
            table.add_row(link, str(n.get("rx", 0)), str(n.get("tx", 0)))
        out.print(table)
        lat = s["mean_latency_s"]
        out.print(f"decisions: {s['decisions']} slots; mean latency "
                  + ("—" if lat is None else f"{lat:.3f} s"), markup=False, highlight=False)
    sent = ""
    if target is not None:
        n = resend(file, target[0], target[1], speed=speed, direction=direction)
        sent = f"sent {n} {direction} frames to {target[0]}:{target[1]}"
    if not s["complete"]:  # one line: what was wrong, and what was done up to there
        raise UsageProblem(f"replay: {file}: {s['error'] or 'the recording is incomplete'} "
                           f"(summarised{' and ' + sent if sent else ''} up to there; rescue-ctl recover {file} "
                           "makes it whole)")
    if sent:
        err.print(f"replay: {sent}", markup=False, highlight=False)


# -- experiment -------------------------------------------------------------------


@app.command(cls=RayOptionCommand)
def experiment(
    fig: str = typer.Argument(..., help="fig5 … fig10, or all."),
    quick: bool = typer.Option(False, "--quick", help="A small version that finishes in minutes."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace figN.* already in --out (its run cache is reused)."),
    seeds: int = typer.Option(0, help="Seeds per point (0: 3, or 2 with --quick)."),
    out: Path = typer.Option(Path("runs/experiments"), help="Directory for the PNG, CSV and table."),
    ray: Optional[str] = typer.Option(None, "--ray", metavar="[ADDRESS]", help="Runs as Ray tasks: alone a local Ray; auto, HOST:PORT or ray://HOST:PORT a cluster (docs/cluster.md)."),
) -> None:
    """Regenerate a figure of the paper (SPEC §12) with our baselines and oracle beside it."""
    from .cli_checks import experiment_out
    from .experiments import EXPERIMENTS, run_experiment

    figs = EXPERIMENTS if fig == "all" else (fig,)
    if fig != "all" and fig not in EXPERIMENTS:
        raise UsageProblem(f"experiment '{fig}': use one of {', '.join(EXPERIMENTS)} or all")
    if seeds < 0:
        raise UsageProblem(f"--seeds = {seeds}: must be ≥ 1")
    n = seeds or (2 if quick else 3)
    if ray is not None:
        from .distributed import check_address

        check_address(ray)  # before --out is made
    experiment_out(out, figs, overwrite)
    for f in figs:
        paths = run_experiment(f, out, quick=quick, seeds=n, ray=ray,
                               log=lambda m: print(m, file=sys.stderr))
        for p in paths:
            print(p)


# -- bench ----------------------------------------------------------------------


@app.command()
def bench(
    json_out: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
    quick: bool = typer.Option(False, "--quick", help="Short measurements (for smoke tests)."),
) -> None:
    """Performance figures, each a ratio against an anchor measured in the same run."""
    from .bench import run_all

    figures = run_all(quick=quick, log=lambda s: err.print(s, markup=False, highlight=False))
    if json_out:
        print(json.dumps(figures, indent=2))
        return
    table = Table(title="rescue-ctl bench")
    for col in ("figure", "value", "anchor", "ratio", "target"):
        table.add_column(col, justify="left" if col == "figure" else "right")
    for f in figures["figures"]:
        anchor = f"{f['anchor']:.4g} {f['unit']}" + (f" ({f['anchor_note']})" if "anchor_note" in f else "")
        table.add_row(f["name"], f"{f['value']:.4g} {f['unit']}", anchor,
                      f"{f['ratio']:.3g}×", f.get("target", ""))
        if "strict_anchor" in f:
            table.add_row("  vs stricter anchor (W=1, UAVs vectorised)", "",
                          f"{f['strict_anchor']:.4g} {f['unit']}", f"{f['strict_ratio']:.2f}×", "")
    out.print(table)


# -- entry point ----------------------------------------------------------------


def _fail(message: str) -> None:
    """One line on stderr, exit code 2 (bad input)."""
    print("rescue-ctl: " + " ".join(message.split()), file=sys.stderr)
    sys.exit(2)


def main(argv: list[str] | None = None) -> None:
    command = typer.main.get_command(app)
    try:
        code = command.main(args=argv, prog_name="rescue-ctl", standalone_mode=False)
    except (ScenarioError, UsageProblem, CheckpointError, PolicyNameError, ClusterProblem) as exc:
        _fail(str(exc))
    except typer.Abort:
        print("rescue-ctl: interrupted", file=sys.stderr)
        sys.exit(130)
    except typer.TyperException as exc:  # usage errors from the parser
        if type(exc).__name__ == "NoArgsIsHelpError":  # help was shown: not an error
            sys.exit(0)
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        _fail(f"{message} (see rescue-ctl --help)")
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
