"""`rescue-ctl sitl`: the SITL alone (UAVs, GER gateway, airship) until SIGINT or SIGTERM."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from sitl.model import scenario as scenario_mod

from .autopilot import check_autopilot, px4_instances
from .checks import SEED, UsageProblem, finite_positive, signing
from .checks import failures as _failures
from .checks import host_port as _host_port


def sitl_command(
    scenario: str = typer.Option("default", help="Preset name or TOML file."),
    speedup: float = typer.Option(1.0, help="Simulated seconds per wall-clock second.", callback=finite_positive),
    base_port: int = typer.Option(14540, help="UAV i sends its API link to API-HOST:(base+i)."),
    api_host: str = typer.Option("127.0.0.1", help="Host of the API links (the controller, MAVSDK)."),
    gcs: str = typer.Option("127.0.0.1:14550", help="Ground-station address (HOST:PORT), or none."),
    seed: int = typer.Option(0, help="Seed of the world (map, tasks, channel): episode 0 of evaluate --seed.", **SEED),
    fail: list[str] = typer.Option([], help="Fault injection: uavN@slotK stops UAV N answering at slot K."),
    stats: Optional[Path] = typer.Option(None, help="Write per-system link statistics (JSON) here on exit."),
    signing_key: Optional[str] = typer.Option(
        None,
        help="MAVLink 2 signing: a passphrase (SHA-256, as MAVProxy "
        "and QGC) or 64 hex digits; unsigned commands are refused.",
    ),
    lockstep: bool = typer.Option(False, help="Fixed physics steps (deterministic results for the same commands)."),
    physics_hz: float = typer.Option(20.0, help="Physics and flight-control rate, steps per simulated second."),
    bind: str = typer.Option("127.0.0.1", help="Address the systems bind; 0.0.0.0 exposes them to the network."),
    autopilot: str = typer.Option(
        "builtin",
        help="builtin, px4 (PX4 SITL per UAV), px4-external (docs/px4.md), ardupilot (ArduCopter SITL per UAV) "
        "or ardupilot-external (docs/ardupilot.md).",
    ),
    px4: Optional[Path] = typer.Option(None, help="PX4 SITL build folder for --autopilot px4 ($RESCUE_PX4_DIR)."),
    ardupilot: Optional[Path] = typer.Option(
        None, help="ArduCopter SITL build folder for --autopilot ardupilot ($RESCUE_ARDUPILOT_DIR)."
    ),
    link_loss: float = typer.Option(0.0, help="Bad radio: drop each datagram, each way, with this probability."),
    link_dup: float = typer.Option(0.0, help="Bad radio: send a datagram twice with this probability."),
    link_reorder: float = typer.Option(0.0, help="Bad radio: swap a datagram with the next with this probability."),
    link_seed: int = typer.Option(0, help="Seed of the bad radio's random streams (per system and direction).", **SEED),
) -> None:
    """Run the SITL (UAVs, GER gateway, airship; MAVLink 2 over UDP, PX4 identities) until SIGINT or SIGTERM."""
    import os
    import signal

    from controller.live.px4 import px4_autopilots
    from mavlink_bridge.contract import AIRSHIP_PORT_OFFSET, AIRSHIP_SYSID, GATEWAY_PORT_OFFSET, GATEWAY_SYSID, uav_port
    from sitl.ardupilot import ArduPilotError
    from sitl.fleet import PARENT_ENV, Fleet, end_with_parent
    from sitl.model.world import uav_start_positions
    from sitl.px4 import Px4Error

    from .checks import base_port_room, bind_host, link_faults, new_file

    bind_host(bind)
    if not 1.0 <= physics_hz <= 1000.0:
        raise UsageProblem(f"--physics-hz = {physics_hz}: must be in 1…1000")
    scn = scenario_mod.load(scenario)
    if stats is not None:
        new_file("--stats", stats)
    gcs_addr = _host_port("--gcs", gcs)
    api = _host_port("--api-host", f"{api_host}:{base_port}")[0]
    base_port_room(base_port, scn.uav.count, gcs_addr)
    failures = _failures(fail, scn.uav.count, scn.episode.slots)
    build = check_autopilot(autopilot, px4, scn, speedup, base_port, signing_key, ardupilot)
    family = "ardupilot" if autopilot.startswith("ardupilot") else "px4"
    faults = link_faults(link_loss, link_dup, link_reorder, link_seed)
    z = scn.zone
    fleet = Fleet(
        scn.uav.count,
        speedup=speedup,
        base_port=base_port,
        gcs=gcs_addr,
        api_host=api,
        origin=(z.origin_lat, z.origin_lon, z.origin_alt_m),
        homes=[tuple(p) for p in uav_start_positions(scn)],
        scenario=scn,
        seed=seed,
        failures=failures,
        signing_key=signing(signing_key),
        lockstep=lockstep,
        physics_dt=1.0 / physics_hz,
        bind_host=bind,
        px4_instances=px4_instances(autopilot, scn),
        link_faults=faults,
        external=family,
    )

    def stop(signum, frame):  # SIGTERM ends the run as Ctrl-C does
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    end_with_parent(os.environ.get(PARENT_ENV))
    to_gcs = f", GCS → udp {gcs_addr[0]}:{gcs_addr[1]}" if gcs_addr else ""
    try:
        with px4_autopilots(build, scn, speedup, family), fleet:
            print(
                f"sitl: scenario {scn.name}, seed {seed}, {scn.uav.count} UAVs, {scn.ger.count} GERs, "
                f"speed-up {speedup:g}",
                flush=True,
            )
            for i in range(scn.uav.count):
                print(
                    f"  uav{i}: sysid {i + 1} ({_autopilot_name(autopilot, i)}),"
                    f" API link → udp {api}:{uav_port(base_port, i)}{to_gcs}",
                    flush=True,
                )
            print(
                f"  airship: sysid {AIRSHIP_SYSID}, → udp {api}:{base_port + AIRSHIP_PORT_OFFSET}{to_gcs}", flush=True
            )
            print(
                f"  ger-gateway: sysid {GATEWAY_SYSID} ({scn.ger.count} GERs), "
                f"→ udp {api}:{base_port + GATEWAY_PORT_OFFSET}{to_gcs}",
                flush=True,
            )
            print("  connect MAVSDK with udpin://0.0.0.0:" + str(base_port) + "; Ctrl-C to stop", flush=True)
            fleet.serve_forever()
    except (Px4Error, ArduPilotError) as exc:  # an autopilot that does not start, or never holds a position
        raise UsageProblem(str(exc)) from None
    finally:
        if stats is not None:  # checked at the start; the folder may still vanish during the run
            try:
                stats.write_text(json.dumps({n.NAME + str(n.sysid): n.link_stats() for n in fleet.nodes}, indent=1))
            except OSError as exc:
                print(f"sitl: --stats {stats}: not written ({exc.strerror})", file=sys.stderr, flush=True)
    print("sitl: stopped", flush=True)


def _autopilot_name(autopilot: str, i: int) -> str:
    if autopilot == "builtin":
        return "PX4 quadrotor"
    return f"{'ArduCopter' if autopilot.startswith('ardupilot') else 'PX4'} SITL instance {i}"
