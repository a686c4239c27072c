"""`--autopilot builtin|px4|px4-external|ardupilot|ardupilot-external` of `rescue-ctl sitl` and `rescue-ctl run --sitl`.

* `builtin`: the project's own PX4-like autopilot (`sitl.vehicle`), as before;
* `px4`: one PX4 SITL instance (SIH quad) per UAV from the build in `--px4 DIR` (or
  $RESCUE_PX4_DIR), started and stopped by the project (`sitl.px4`);
* `px4-external`: PX4 instances 0 … U − 1 already run on this host (`rescue-ctl run --sitl
  --autopilot px4` starts them itself and its SITL child this way); the SITL adds the payload
  components, the GER gateway and the airship beside them;
* `ardupilot`, `ardupilot-external`: the same with ArduCopter SITL instances (`sitl.ardupilot`)
  from `--ardupilot DIR` (or $RESCUE_ARDUPILOT_DIR), on the same ports.

Everything a user can get wrong is checked here, before anything starts, and answered with
one line and exit 2 (`UsageProblem`): no build at DIR, a speed factor PX4 cannot hold on this
machine, ports of the instances in use, a scenario faster than a PX4 quad flies, options PX4's
links cannot carry (signing, another base port); for ArduPilot the same, with a scenario faster
than the build's WPNAV_SPEED.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from .checks import UsageProblem

AUTOPILOTS = ("builtin", "px4", "px4-external", "ardupilot", "ardupilot-external")
PX4_XY_VEL_MAX = 12.0  # m/s: PX4 v1.16's default MPC_XY_VEL_MAX, the fastest a mission leg may ask


def check_autopilot(
    autopilot: str,
    px4: Optional[Path],
    scn,
    speedup: float,
    base_port: int,
    signing_key: Optional[str],
    ardupilot: Optional[Path] = None,
) -> Optional[Path]:
    """The PX4 or ArduPilot build to start (None: builtin, or autopilots already running); UsageProblem
    on bad input."""
    from mavlink_bridge.contract import PX4_MAX_INSTANCES, PX4_OFFBOARD_REMOTE  # with the dialect: not at CLI start
    from sitl.px4 import Px4Error, check_free, check_speed, resolve_build

    if autopilot not in AUTOPILOTS:
        raise UsageProblem(f"--autopilot {autopilot}: use one of {', '.join(AUTOPILOTS)}")
    if px4 is not None and not autopilot.startswith("px4"):
        raise UsageProblem("--px4 applies to --autopilot px4")
    if ardupilot is not None and not autopilot.startswith("ardupilot"):
        raise UsageProblem("--ardupilot applies to --autopilot ardupilot")
    if autopilot == "builtin":
        return None
    if autopilot.startswith("ardupilot"):
        return _check_ardupilot(autopilot, ardupilot, scn, speedup, base_port, signing_key)
    u = scn.uav.count
    if base_port != PX4_OFFBOARD_REMOTE:
        raise UsageProblem(
            f"--base-port {base_port}: with --autopilot {autopilot} the UAV links are PX4's own "
            f"ports (instance i sends to {PX4_OFFBOARD_REMOTE} + i and is system i + 1)"
        )
    if signing_key is not None:
        raise UsageProblem("--signing-key: PX4 SITL's links are unsigned; signing needs --autopilot builtin")
    if u > PX4_MAX_INSTANCES:
        raise UsageProblem(
            f"scenario {scn.name}: {u} UAVs; PX4 SITL gives instances their own ports only up to {PX4_MAX_INSTANCES}"
        )
    if scn.uav.v_max > PX4_XY_VEL_MAX:
        raise UsageProblem(
            f"scenario {scn.name}: uav.v_max = {scn.uav.v_max:g} m/s is beyond a PX4 quad "
            f"(MPC_XY_VEL_MAX {PX4_XY_VEL_MAX:g} m/s); use --scenario px4-tiny (docs/px4.md)"
        )
    try:
        check_speed(speedup, u)
        if autopilot == "px4-external":
            return None
        build = resolve_build(px4)
        check_free(list(range(u)))
    except Px4Error as exc:
        raise UsageProblem(str(exc)) from None
    return build


def _check_ardupilot(
    autopilot: str, ardupilot: Optional[Path], scn, speedup: float, base_port: int, signing_key: Optional[str]
) -> Optional[Path]:
    from mavlink_bridge.contract import PX4_OFFBOARD_REMOTE
    from sitl.ardupilot import MAX_INSTANCES, ArduPilotError, check_free, check_speed, resolve_build, wpnav_speed

    u = scn.uav.count
    if base_port != PX4_OFFBOARD_REMOTE:
        raise UsageProblem(
            f"--base-port {base_port}: with --autopilot {autopilot} the UAV links are the instances' own "
            f"ports (instance i sends to {PX4_OFFBOARD_REMOTE} + i and is system i + 1)"
        )
    if signing_key is not None:
        raise UsageProblem("--signing-key: the ArduPilot SITL's links are unsigned; signing needs --autopilot builtin")
    if u > MAX_INSTANCES:
        raise UsageProblem(
            f"scenario {scn.name}: {u} UAVs; ArduPilot SITL instances have their own ports only up to {MAX_INSTANCES}"
        )
    try:
        check_speed(speedup, u)
        if autopilot == "ardupilot-external":
            return None
        build = resolve_build(ardupilot)
        limit = wpnav_speed(build)
        if scn.uav.v_max > limit:
            raise UsageProblem(
                f"scenario {scn.name}: uav.v_max = {scn.uav.v_max:g} m/s is beyond the ArduCopter's WPNAV_SPEED "
                f"({limit:g} m/s); use --scenario px4-tiny (docs/ardupilot.md)"
            )
        check_free(list(range(u)))
    except ArduPilotError as exc:
        raise UsageProblem(str(exc)) from None
    return build


def px4_instances(autopilot: str, scn) -> Optional[list[int]]:
    """The PX4 (or ArduPilot) instance of each UAV (UAV i is instance i), or None for the builtin autopilot."""
    return None if autopilot == "builtin" else list(range(scn.uav.count))
