"""A fleet of simulated UAVs on one `SimClock`, with the physics loop that steps them and their rescue world."""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Optional

from mavlink_bridge.contract import DEFAULT_BASE_PORT, DEFAULT_GCS, PX4_PAYLOAD_LOCAL, PX4_PAYLOAD_REMOTE, uav_port
from sitl.model.geodesy import DEFAULT_ORIGIN, Geodesy

from .clock import SimClock
from .payload import PayloadNode
from .px4 import Px4Error
from .vehicle import Vehicle

log = logging.getLogger(__name__)


PARENT_ENV = "RESCUE_SITL_PARENT"
"""Set by `rescue-ctl run --sitl` to its pid: the SITL it starts ends when it does (`end_with_parent`)."""


def end_with_parent(parent: Optional[str]) -> None:
    """SIGTERM this process when the process `parent` (a pid) dies, however it dies (kill -9 included),
    so that no SITL is left flying on a dead controller's ports (Linux's PR_SET_PDEATHSIG); a parent
    already gone ends it now. Nothing without `parent` or off Linux."""
    import ctypes
    import os
    import signal

    if not parent:
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if str(os.getppid()) != parent:
        os.kill(os.getpid(), signal.SIGTERM)


class Fleet:
    """U vehicles (sysids 1..U) on one sim clock, physics in one thread.

    UAV i sends to 127.0.0.1:(base_port + i) and, if `gcs` is given, to that
    address too; its own socket is bound to (local_base_port + i), or to an
    ephemeral port when local_base_port is None (PX4 SITL uses 18570 + i). Homes
    are `homes` (ENU metres from the origin) or spaced `spacing` metres apart
    along east. With a scenario, each UAV also has its rescue payload component
    (`sitl.payload.PayloadNode`, same sysid, its own socket). With `px4_instances`
    (the PX4 SITL instance number of each UAV) the autopilots are PX4s started
    elsewhere (`sitl.px4`): no builtin vehicles, and each payload listens where its
    PX4 sends the onboard-payload link (14030 + instance) and takes its position from
    there. With `external="ardupilot"` those autopilots are ArduCopter SITL instances (`sitl.ardupilot`),
    which send the payload's link to the same port from a port of their own and announce their home
    only once: the payload waits for their first position fix instead. Use as a context manager or
    call `start()` / `stop()`.
    """

    def __init__(
        self,
        count: int,
        *,
        speedup: float = 1.0,
        base_port: int = DEFAULT_BASE_PORT,
        api_host: str = "127.0.0.1",
        gcs: Optional[tuple[str, int]] = DEFAULT_GCS,
        origin: tuple[float, float, float] = DEFAULT_ORIGIN,
        spacing: float = 5.0,
        homes: Optional[list[tuple[float, float]]] = None,
        bind_host: str = "127.0.0.1",
        local_base_port: Optional[int] = None,
        physics_dt: float = 0.05,
        params: Optional[dict[str, float]] = None,
        scenario=None,
        seed: int = 0,
        failures: Optional[dict[int, int]] = None,
        signing_key: Optional[bytes] = None,
        lockstep: bool = False,
        px4_instances: Optional[list[int]] = None,
        link_faults=None,
        external: str = "px4",
    ):
        if not 1 <= count <= 254:
            raise ValueError(f"count must be in 1..254, got {count}")
        self.clock = SimClock(speedup)
        self.geodesy = Geodesy(*origin)
        self.physics_dt = float(physics_dt)
        self.lockstep = lockstep
        self.rescue_world = None
        self.px4_instances = px4_instances
        self.external = external
        if scenario is not None:  # the rescue world: GER gateway, airship, offload execution
            from .rescue_world import MissionWorld

            uav = scenario.uav
            params = {
                "MPC_XY_VEL_MAX": max(uav.v_max, 12.0),
                "MPC_XY_CRUISE": uav.v_max,
                "MIS_TAKEOFF_ALT": uav.altitude_m,
                "MPC_Z_VEL_MAX_UP": 5.0,
                "MPC_TKO_SPEED": 5.0,
                "MPC_LAND_SPEED": 3.0,
                **(params or {}),
            }
            self.rescue_world = MissionWorld(
                scenario,
                seed,
                self.geodesy,
                self.clock,
                base_port=base_port,
                api_host=api_host,
                gcs=gcs,
                bind_host=bind_host,
                failures=failures,
                signing_key=signing_key,
            )
        self.vehicles = [
            Vehicle(
                i + 1,
                clock=self.clock,
                geodesy=self.geodesy,
                home_enu=tuple(homes[i]) if homes is not None else (i * spacing, 0.0),
                api_addr=(api_host, uav_port(base_port, i)),
                gcs_addr=gcs,
                bind_host=bind_host,
                local_port=0 if local_base_port is None else local_base_port + i,
                params=params,
                signing_key=signing_key,
            )
            for i in range(count if px4_instances is None else 0)
        ]
        self.nodes = list(self.vehicles)
        self.payloads: list[PayloadNode] = []
        if self.rescue_world is not None:
            for i in range(count):
                home = tuple(homes[i]) if homes is not None else (i * spacing, 0.0)
                kw = dict(
                    clock=self.clock,
                    targets=[(api_host, uav_port(base_port, i)), gcs],
                    bind_host=bind_host,
                    signing_key=signing_key,
                )
                if px4_instances is None:  # the builtin autopilot's state, in process
                    node = PayloadNode(i + 1, position=lambda v=self.vehicles[i]: v.flight.pos, **kw)
                else:
                    n = px4_instances[i]
                    node = PayloadNode(
                        i + 1,
                        geodesy=self.geodesy,
                        home=(*home, 0.0),
                        local_port=PX4_PAYLOAD_REMOTE + n,
                        autopilot_addr=("127.0.0.1", PX4_PAYLOAD_LOCAL + n) if external == "px4" else None,
                        **kw,
                    )
                self.payloads.append(node)
            self.rescue_world.attach(self.vehicles, self.payloads)
            self.nodes += self.payloads + self.rescue_world.nodes
        for node in self.nodes:  # a bad radio on every link (sitl.services.faults), if asked for
            node.set_link_faults(link_faults)
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None

    def __enter__(self) -> "Fleet":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        if self._thread is not None:
            return
        started = []
        try:
            for v in self.nodes:
                v.start()
                started.append(v)
                if self.px4_instances is not None and self.payloads and v is self.payloads[-1]:
                    self._wait_for_autopilots()  # the gateway announces slot 0 only once PX4 can fly it
        except BaseException:
            for v in started:
                v.stop()
            raise
        self._stop.clear()
        self._thread = threading.Thread(target=self._physics_loop, name="sitl-physics", daemon=True)
        self._thread.start()

    def _wait_for_autopilots(self, timeout_s: float = 60.0) -> None:
        """Until every PX4 has set its home (its estimator holds a global position: it can arm), or every
        ArduPilot has sent a position fix (it set its home before: `sitl.ardupilot` waits for that)."""
        deadline = time.monotonic() + timeout_s

        def ready(p) -> bool:
            return p.autopilot_position.home_seen or (self.external == "ardupilot" and p.autopilot_position.fixes > 0)

        while not all(ready(p) for p in self.payloads):
            if time.monotonic() > deadline:
                late = [f"uav{i}" for i, p in enumerate(self.payloads) if not ready(p)]
                what = "home position from the PX4" if self.external == "px4" else "position from the ArduPilot"
                raise Px4Error(f"no {what} of {', '.join(late)} within {timeout_s:g} s on udp {PX4_PAYLOAD_REMOTE}+i")
            time.sleep(0.1)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        for v in self.nodes:  # every I/O thread told first, then joined: the joins overlap
            v.request_stop()
        for v in self.nodes:
            v.stop()
        if self.rescue_world is not None:
            self.rescue_world.scene.close()

    def serve_forever(self) -> None:
        try:
            while not self._stop.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass

    def _physics_loop(self) -> None:
        last = time.monotonic()
        debt = 0.0  # lockstep: sim time owed, paid in whole physics_dt steps
        while not self._stop.wait(0.005):
            now = time.monotonic()
            sim_dt = min(now - last, 0.25) * self.clock.speedup  # a stalled thread does not jump far
            last = now
            if self.lockstep:  # every step exactly physics_dt: results depend on the step count only
                debt += sim_dt
                steps = int(debt / self.physics_dt + 1e-9)
                debt -= steps * self.physics_dt
                h = self.physics_dt
            else:
                steps = max(1, math.ceil(sim_dt / self.physics_dt - 1e-9))
                h = sim_dt / steps
            for _ in range(steps):
                self.clock.advance(h)
                for v in self.vehicles:
                    try:
                        v.step(h)
                    except Exception:
                        log.exception("uav%d: physics step failed", v.sysid)
                if self.rescue_world is not None:
                    try:
                        self.rescue_world.step(h)
                    except Exception:
                        log.exception("mission world: step failed")
