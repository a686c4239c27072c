"""ArduCopter SITL instances as the UAVs' autopilots: found, started and stopped by the project itself.

A user points the project at an ArduCopter SITL build (`--ardupilot DIR` or ``$RESCUE_ARDUPILOT_DIR``):
a folder with ArduPilot's ``bin/arducopter`` (board ``sitl``) and the defaults file
``params/copter.parm`` that sim_vehicle.py loads (the package in ``../shared/ardupilot-sitl``, or a
build tree's ``build/sitl`` beside a copy of ``Tools/autotest/default_params``). `ArduPilotSitl` runs
one instance per UAV with ArduPilot's built-in multicopter model, as that package's launcher does::

    bin/arducopter -w --model + --speedup S -I N --home LAT,LON,ALT,0 --sysid N+1 \\
        --defaults params/copter.parm[,params/streamrates.parm],WORKDIR/rescue.parm \\
        --serial0 udpclient:127.0.0.1:14540+N --serial1 udpclient:127.0.0.1:14550 --serial2 tcp:0 \\
        --serial5 udpclient:127.0.0.1:14030+N

Instance N is system N + 1 and sends its API link (SERIAL0) to 127.0.0.1:14540 + N, as PX4 SITL
instance N does, so the controller's port plan is the same. Its GCS link (SERIAL1) goes to 14550,
its TCP link (SERIAL2) listens on 5760 + 10·N (the project configures and checks the instance over
it), and SERIAL5, a MAVLink link of its own (MAVLink channel 3), goes to 14030 + N, where the UAV's
rescue payload listens (`sitl.payload`), as PX4's onboard-payload link does. SERIAL3 and SERIAL4
stay the simulated GPS units. ``rescue.parm`` (written into the instance's working folder, loaded
last) sets the streams of the controller's link and of the payload's (`API_STREAMS`,
`PAYLOAD_STREAMS`, Hz of simulated time) and the disarm delay on the same wall-clock scale as at 1×.

`start()` waits until every instance has set its home (its EKF holds a global position) and reads
WPNAV_SPEED back over the TCP link; a scenario faster than that is refused. Each instance runs in
its own process group and temporary working folder (SITL writes ``eeprom.bin``, ``logs/`` and
``terrain/`` into its cwd); `stop()` ends the groups (SIGTERM, then SIGKILL) and removes the folders.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Optional

from mavlink_bridge.contract import PX4_OFFBOARD_REMOTE, PX4_PAYLOAD_REMOTE

ENV_DIR = "RESCUE_ARDUPILOT_DIR"
MAX_INSTANCES = 10  # instance 10's API port would be the GCS port 14550
TCP_BASE = 5760  # SITL's TCP link of instance N listens on TCP_BASE + 10·N
RC_IN_BASE = 5501  # and its simulated RC input on UDP RC_IN_BASE + 10·N
START_TIMEOUT_S = 90.0  # wall, per instance, until its home is set
WPNAV_SPEED_DEFAULT_CMS = 1000.0  # ArduCopter's default WPNAV_SPEED (cm/s) when copter.parm sets none
# The highest --speedup that holds on a 2-core machine (../shared/ardupilot-sitl/README.md, measured):
# one instance flies its sortie at 20×, two and three at 5× (at 10–20× the real-time factor of each
# fell to about half next to other work); the controller's relay decodes every frame beside them.
MAX_SPEED_ONE = 10.0
MAX_SPEED_SEVERAL = 5.0
# What the controller's link (MAVLink channel 0, SERIAL0) streams, Hz of simulated time. The package's
# streamrates.parm sends attitude, SIMSTATE and AHRS2 at 10 Hz each: at 5× with two vehicles that is
# more than the recording relay decodes while it flies. The controller and MAVSDK use positions,
# states, missions and commands. EXTRA3 (AHRS, EKF_STATUS_REPORT, VIBRATION, ESC telemetry, …) is off:
# mostly ardupilotmega-dialect messages, which the rescue dialect does not decode (the relay records
# them raw and counts them as rejected).
API_STREAMS = {
    "SR0_RAW_SENS": 0,
    "SR0_EXT_STAT": 2,
    "SR0_RC_CHAN": 0,
    "SR0_POSITION": 5,
    "SR0_EXTRA1": 1,
    "SR0_EXTRA2": 2,
    "SR0_EXTRA3": 0,
}
# The payload's link (SERIAL5, MAVLink channel 3): positions only.
PAYLOAD_STREAMS = {
    "SERIAL5_PROTOCOL": 2,
    "SR3_RAW_SENS": 0,
    "SR3_EXT_STAT": 0,
    "SR3_RC_CHAN": 0,
    "SR3_POSITION": 5,
    "SR3_EXTRA1": 0,
    "SR3_EXTRA2": 0,
    "SR3_EXTRA3": 0,
}
DISARM_DELAY_S = 10.0  # ArduCopter's DISARM_DELAY at 1×: disarm if no take-off follows an arm this soon


class ArduPilotError(RuntimeError):
    """The ArduPilot build cannot be used as asked (bad input: the CLI answers exit 2 with this line)."""


def resolve_build(arg: Optional[str | Path]) -> Path:
    """The ArduCopter SITL folder from `--ardupilot` or $RESCUE_ARDUPILOT_DIR, checked."""
    text = str(arg) if arg is not None else os.environ.get(ENV_DIR, "")
    if not text:
        raise ArduPilotError(f"--autopilot ardupilot needs an ArduCopter SITL build: --ardupilot DIR or ${ENV_DIR}")
    d = Path(text).expanduser()
    binary = d / "bin" / "arducopter"
    if not (binary.is_file() and os.access(binary, os.X_OK) and (d / "params" / "copter.parm").is_file()):
        raise ArduPilotError(
            f"--ardupilot {text}: no ArduCopter SITL build there (bin/arducopter and params/copter.parm)"
        )
    return d.resolve()


def wpnav_speed(build: Path) -> float:
    """WPNAV_SPEED (m/s) as the build's defaults set it: params/copter.parm, else ArduCopter's default."""
    for line in (Path(build) / "params" / "copter.parm").read_text(errors="replace").splitlines():
        parts = line.split("#")[0].replace(",", " ").split()
        if len(parts) >= 2 and parts[0] == "WPNAV_SPEED":
            try:
                return float(parts[1]) / 100.0
            except ValueError:
                break
    return WPNAV_SPEED_DEFAULT_CMS / 100.0


def max_speed(count: int) -> float:
    return MAX_SPEED_ONE if count == 1 else MAX_SPEED_SEVERAL


def check_speed(speed: float, count: int) -> None:
    limit = max_speed(count)
    if not 0.0 < speed <= limit:
        raise ArduPilotError(
            f"--speedup {speed:g}: ArduCopter SITL holds at most {limit:g}× with {count} instance"
            f"{'s' if count > 1 else ''} on this machine's class (docs/ardupilot.md)"
        )


def check_free(instances: list[int]) -> None:
    """Every port an instance and our side of its links need is free; else ArduPilotError naming it."""
    for n in instances:
        if not 0 <= n < MAX_INSTANCES:
            raise ArduPilotError(f"ArduPilot instance {n}: only instances 0…{MAX_INSTANCES - 1} have their own ports")
        ports = [
            ("tcp", TCP_BASE + 10 * n, "TCP link", "0.0.0.0"),
            ("udp", RC_IN_BASE + 10 * n, "RC input", "0.0.0.0"),
            ("udp", PX4_PAYLOAD_REMOTE + n, "rescue payload", "127.0.0.1"),
        ]
        for kind, port, what, host in ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM)
            try:
                s.bind((host, port))
            except OSError:
                raise ArduPilotError(
                    f"ArduPilot instance {n}: {kind} port {port} ({what}) is in use; is another ArduPilot "
                    "SITL or rescue-ctl run on this host?"
                ) from None
            finally:
                s.close()


class ArduPilotSitl:
    """One ArduCopter SITL instance per home (geodetic), numbered from `first_instance` (UAV i of a run
    is instance i); see the module docstring."""

    def __init__(
        self,
        build: Path,
        homes: list[tuple[float, float, float]],
        *,
        speed: float,
        keep_workdir: bool = False,
        v_max: Optional[float] = None,
        first_instance: int = 0,
        gcs_port: int = 14550,
    ):
        self.build = Path(build).resolve()
        self.homes = homes
        self.instances = list(range(first_instance, first_instance + len(homes)))
        self.speed = float(speed)
        self.keep_workdir = keep_workdir
        self.v_max = v_max
        """The fastest leg the mission plans (m/s): refused when beyond an instance's WPNAV_SPEED."""
        self.gcs_port = gcs_port
        self.root: Optional[Path] = None
        self.procs: list[subprocess.Popen] = []
        self.logs: list[Path] = []
        self.limits: list[dict[str, float]] = []
        """Each instance's WPNAV_SPEED as it reports it (m/s)."""

    def __enter__(self) -> "ArduPilotSitl":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _defaults(self, wd: Path) -> str:
        params = self.build / "params"
        files = [params / "copter.parm"]
        if (params / "streamrates.parm").is_file():
            files.append(params / "streamrates.parm")
        own = {**API_STREAMS, **PAYLOAD_STREAMS, "DISARM_DELAY": min(127, round(DISARM_DELAY_S * self.speed))}
        (wd / "rescue.parm").write_text("".join(f"{k} {v}\n" for k, v in own.items()))
        files.append(wd / "rescue.parm")
        return ",".join(str(f) for f in files)

    def command(self, n: int, wd: Path) -> list[str]:
        lat, lon, alt = self.homes[self.instances.index(n)]
        return [
            str(self.build / "bin" / "arducopter"),
            "-w",
            "--model",
            "+",
            "--speedup",
            f"{self.speed:g}",
            "-I",
            str(n),
            "--home",
            f"{lat:.8f},{lon:.8f},{alt:.2f},0",
            "--base-port",
            str(TCP_BASE + 10 * n),
            "--defaults",
            self._defaults(wd),
            "--sysid",
            str(n + 1),
            "--serial0",
            f"udpclient:127.0.0.1:{PX4_OFFBOARD_REMOTE + n}",
            "--serial1",
            f"udpclient:127.0.0.1:{self.gcs_port}",
            "--serial2",
            "tcp:0",
            "--serial5",
            f"udpclient:127.0.0.1:{PX4_PAYLOAD_REMOTE + n}",
        ]

    def start(self) -> None:
        check_free(self.instances)
        self.root = Path(tempfile.mkdtemp(prefix="rescue-ardupilot-"))
        try:
            for n in self.instances:
                wd = self.root / f"ardupilot-{n}"
                wd.mkdir()
                log = wd / "arducopter.log"
                with open(log, "wb") as out:
                    self.procs.append(
                        subprocess.Popen(
                            self.command(n, wd),
                            cwd=wd,
                            stdin=subprocess.DEVNULL,
                            stdout=out,
                            stderr=subprocess.STDOUT,
                            process_group=0,
                        )
                    )  # its own group: stop() ends the instance whatever it started
                self.logs.append(log)
            for n in self.instances:
                self.limits.append(self._wait_ready(n))
                speed = self.limits[-1]["WPNAV_SPEED"]
                if self.v_max is not None and self.v_max > speed + 1e-9:
                    raise ArduPilotError(
                        f"uav.v_max = {self.v_max:g} m/s: ArduPilot instance {n} flies its missions at most at "
                        f"WPNAV_SPEED = {speed:g} m/s; use a scenario within it (px4-tiny, docs/ardupilot.md)"
                    )
        except BaseException:
            self.stop()
            raise

    def _wait_ready(self, n: int) -> dict[str, float]:
        """Over the instance's TCP link: until its home is set, then its WPNAV_SPEED (m/s)."""
        from pymavlink import mavutil

        k = self.instances.index(n)
        proc = self.procs[k]
        deadline = time.monotonic() + START_TIMEOUT_S
        conn = None
        while conn is None:
            self._check_alive(n, proc, deadline, "did not open its TCP link")
            try:
                conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{TCP_BASE + 10 * n}", source_system=250, retries=0)
            except OSError:
                time.sleep(0.2)
        try:
            home, speed, asked = False, None, 0.0
            while not home or speed is None:
                self._check_alive(n, proc, deadline, "set no home (its EKF holds no global position)")
                if time.monotonic() - asked > 1.0:
                    asked = time.monotonic()
                    conn.mav.command_long_send(n + 1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)  # REQUEST_MESSAGE HOME
                    if speed is None:
                        conn.mav.param_request_read_send(n + 1, 1, b"WPNAV_SPEED", -1)
                m = conn.recv_match(type=["HOME_POSITION", "PARAM_VALUE"], blocking=True, timeout=0.2)
                if m is None or m.get_srcSystem() != n + 1:
                    continue
                if m.get_type() == "HOME_POSITION":
                    home = True
                elif m.param_id == "WPNAV_SPEED":
                    speed = m.param_value / 100.0
            return {"WPNAV_SPEED": speed}
        finally:
            conn.close()

    def _check_alive(self, n: int, proc, deadline: float, what: str) -> None:
        if proc.poll() is not None:
            raise ArduPilotError(f"ArduPilot instance {n} did not start ({self.build}): {self.log_tail(n, 1)}")
        if time.monotonic() > deadline:
            raise ArduPilotError(f"ArduPilot instance {n} {what} within {START_TIMEOUT_S:g} s")

    def alive(self) -> list[bool]:
        return [p.poll() is None for p in self.procs]

    def log_tail(self, n: int, lines: int = 5) -> str:
        try:
            text = self.logs[self.instances.index(n)].read_text(errors="replace")
        except (OSError, IndexError):
            return "no output"
        tail = [ln.strip() for ln in text.splitlines() if ln.strip()][-lines:]
        return "\n".join(tail)[-300:] or "no output"

    def stop(self) -> None:
        for p in self.procs:
            _signal_group(p, signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        for p in self.procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(p, signal.SIGKILL)
                p.wait()
        for p in self.procs:  # anything the instance left in its group
            _signal_group(p, signal.SIGKILL)
        self.procs = []
        if self.root is not None and not self.keep_workdir:
            shutil.rmtree(self.root, ignore_errors=True)
            self.root = None


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass
