"""`--autopilot builtin|px4|px4-external` of `rescue-ctl sitl` and `rescue-ctl run --sitl`.

* `builtin`: the project's own PX4-like autopilot (`sitl.vehicle`), as before;
* `px4`: one PX4 SITL instance (SIH quad) per UAV from the build in `--px4 DIR` (or
  $RESCUE_PX4_DIR), started and stopped by the project (`sitl.px4`);
* `px4-external`: PX4 instances 0 … U − 1 already run on this host (`rescue-ctl run --sitl
  --autopilot px4` starts them itself and its SITL child this way); the SITL adds the payload
  components, the GER gateway and the airship beside them.

Everything a user can get wrong is checked here, before anything starts, and answered with
one line and exit 2 (`UsageProblem`): no build at DIR, a speed factor PX4 cannot hold on this
machine, ports of the instances in use, a scenario faster than a PX4 quad flies, options PX4's
links cannot carry (signing, another base port).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from .checks import UsageProblem

AUTOPILOTS = ("builtin", "px4", "px4-external")
PX4_XY_VEL_MAX = 12.0  # m/s: PX4 v1.16's default MPC_XY_VEL_MAX, the fastest a mission leg may ask


def check_autopilot(
    autopilot: str, px4: Optional[Path], scn, speedup: float, base_port: int, signing_key: Optional[str]
) -> Optional[Path]:
    """The PX4 build to start (None: builtin, or PX4s already running); UsageProblem on bad input."""
    from mavlink_bridge.contract import PX4_MAX_INSTANCES, PX4_OFFBOARD_REMOTE  # with the dialect: not at CLI start
    from sitl.px4 import Px4Error, check_free, check_speed, resolve_build

    if autopilot not in AUTOPILOTS:
        raise UsageProblem(f"--autopilot {autopilot}: use one of {', '.join(AUTOPILOTS)}")
    if autopilot == "builtin":
        if px4 is not None:
            raise UsageProblem("--px4 applies to --autopilot px4")
        return None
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


def px4_instances(autopilot: str, scn) -> Optional[list[int]]:
    """The PX4 instance of each UAV (UAV i is instance i), or None for the builtin autopilot."""
    return None if autopilot == "builtin" else list(range(scn.uav.count))
