"""PX4 SITL instances as the UAVs' autopilots: found, started and stopped by the project itself.

A user points the project at a PX4 build (`--px4 DIR` or ``$RESCUE_PX4_DIR``): a folder with
PX4's ``bin/px4`` and its ROMFS ``etc/`` (a ``px4_sitl_default`` build, or the package in
``../shared/px4-sitl``). `Px4Sitl` runs one instance per UAV with PX4's own SIH simulator (no
Gazebo), as PX4's launcher does::

    PX4_SIMULATOR=sihsim PX4_SYS_AUTOSTART=10040 PX4_SIM_SPEED_FACTOR=S \\
        PX4_HOME_LAT=… PX4_HOME_LON=… PX4_HOME_ALT=…  bin/px4 -d -i N -w WORKDIR etc

Instance N is system N + 1 (PX4's rcS sets MAV_SYS_ID so), sends its API/offboard link to
127.0.0.1:14540 + N and listens on 14580 + N, sends its GCS link to 14550, and its
onboard-payload link to 14030 + N (where the UAV's rescue payload listens, `sitl.payload`).
Those ports and the files ``/tmp/px4-sock-N`` and ``/tmp/px4_lock-N`` are fixed by PX4 per
instance number, so UAV i is instance i: one such run per host at a time (docs/px4.md).

Each instance runs in its own process group and working folder; `stop()` ends the groups
(SIGTERM, then SIGKILL) and removes the folders, and the instance's ``/tmp`` files that PX4 made
while it ran (PX4 leaves its command socket behind when it is stopped; `RUNTIME_FILES`).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Optional

from mavlink_bridge.contract import (
    PX4_GCS_LOCAL,
    PX4_MAX_INSTANCES,
    PX4_OFFBOARD_LOCAL,
    PX4_PAYLOAD_LOCAL,
    PX4_PAYLOAD_REMOTE,
)

ENV_DIR = "RESCUE_PX4_DIR"
SIH_QUAD_AIRFRAME = 10040  # PX4's sihsim_quadx
READY_LINE = "Startup script returned successfully"
START_TIMEOUT_S = 60.0  # wall, per instance, for PX4's startup script
# The highest PX4_SIM_SPEED_FACTOR that holds on a 2-core machine (../shared/px4-sitl/README.md,
# measured): one instance flies MAVSDK missions at 10×; three only up to 5× (at 8–10× PX4's
# simulated-time timeouts outrun MAVSDK's wall-clock ones).
MAX_SPEED_ONE = 10.0
MAX_SPEED_SEVERAL = 5.0


# What the controller's link (PX4's API/offboard link, udp 14580 + n) streams, Hz of PX4's simulated time.
# PX4's onboard mode streams attitude at 100 Hz, positions and odometry at 30–50 Hz; at speed factor 5 that
# is thousands of frames a second per UAV, more than a Python relay decodes and records while it flies
# (commands were acknowledged seconds late). The controller and MAVSDK use positions, states, missions
# and commands; the rest is turned down or off with PX4's own `mavlink stream` command.
OFFBOARD_STREAMS = {
    "ATTITUDE": 2,
    "ATTITUDE_QUATERNION": 0,
    "ATTITUDE_TARGET": 0,
    "LOCAL_POSITION_NED": 2,
    "ODOMETRY": 0,
    "GLOBAL_POSITION_INT": 5,
    "ALTITUDE": 1,
    "DISTANCE_SENSOR": 0,
    "HIGHRES_IMU": 0,
    "POSITION_TARGET_LOCAL_NED": 0,
    "POSITION_TARGET_GLOBAL_INT": 1,
    "SERVO_OUTPUT_RAW_0": 0,
    "VFR_HUD": 2,
    "GPS_RAW_INT": 1,
    "TIMESYNC": 1,
    "NAV_CONTROLLER_OUTPUT": 1,
}
SPEED_PARAMS = ("MPC_XY_CRUISE", "MPC_XY_VEL_MAX")
RUNTIME_FILES = ("/tmp/px4-sock-{n}", "/tmp/px4_lock-{n}")
"""What PX4 makes per instance number outside its working folder: its command server's socket and
its lock file."""
DISARM_PREFLIGHT_S = 10.0  # PX4's COM_DISARM_PRFLT at 1×: disarm if no take-off follows an arm this soon


class Px4Error(RuntimeError):
    """The PX4 build cannot be used as asked (bad input: the CLI answers exit 2 with this line)."""


def resolve_build(arg: Optional[str | Path]) -> Path:
    """The PX4 build folder from `--px4` or $RESCUE_PX4_DIR, checked."""
    text = str(arg) if arg is not None else os.environ.get(ENV_DIR, "")
    if not text:
        raise Px4Error(f"--autopilot px4 needs a PX4 build: --px4 DIR or ${ENV_DIR}")
    d = Path(text).expanduser()
    px4 = d / "bin" / "px4"
    if not (px4.is_file() and os.access(px4, os.X_OK) and (d / "etc" / "init.d-posix" / "rcS").is_file()):
        raise Px4Error(f"--px4 {text}: no PX4 SITL build there (bin/px4 and etc/init.d-posix/rcS)")
    return d.resolve()


def max_speed(count: int) -> float:
    return MAX_SPEED_ONE if count == 1 else MAX_SPEED_SEVERAL


def check_speed(speed: float, count: int) -> None:
    limit = max_speed(count)
    if not 0.0 < speed <= limit:
        raise Px4Error(
            f"--speedup {speed:g}: PX4 SITL holds at most {limit:g}× with {count} instance"
            f"{'s' if count > 1 else ''} on this machine's class (docs/px4.md)"
        )


def instance_ports(n: int) -> dict[str, int]:
    """The UDP ports PX4 instance `n` binds (the ones two runs must not share)."""
    return {
        "offboard": PX4_OFFBOARD_LOCAL + n,
        "gcs": PX4_GCS_LOCAL + n,
        "payload": PX4_PAYLOAD_LOCAL + n,
        "gimbal": 13030 + n,
        "sih": 19450 + n,
    }


def check_free(instances: list[int]) -> None:
    """Every port PX4 and our side of its links need is free; else Px4Error naming the first taken one."""
    for n in instances:
        if not 0 <= n < PX4_MAX_INSTANCES:
            raise Px4Error(f"PX4 instance {n}: only instances 0…{PX4_MAX_INSTANCES - 1} have their own ports")
        ours = {"rescue payload": PX4_PAYLOAD_REMOTE + n}  # the controller's 14540 + n: its relay checks
        for what, port in {**instance_ports(n), **ours}.items():
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind(("0.0.0.0" if what not in ours else "127.0.0.1", port))
            except OSError:
                raise Px4Error(
                    f"PX4 instance {n}: udp port {port} ({what}) is in use; is another PX4 SITL or "
                    "rescue-ctl run on this host?"
                ) from None
            finally:
                s.close()


def _command_links_work(bin_dir: Path) -> bool:
    """Whether bin/px4-<module> are the command links PX4's rcS calls (symlinks to px4). A copy that
    lost its symlinks holds small text files instead, which the shell cannot run."""
    links = [p for p in bin_dir.glob("px4-*") if p.name != "px4-alias.sh"]
    return all(p.is_symlink() or (os.access(p, os.X_OK) and p.stat().st_size > 64) for p in links)


class Px4Sitl:
    """One PX4 SIH instance per home (geodetic), numbered from `first_instance` (UAV i of a run is instance i;
    a test of one autopilot may take another number); see the module docstring."""

    def __init__(
        self,
        build: Path,
        homes: list[tuple[float, float, float]],
        *,
        speed: float,
        airframe: int = SIH_QUAD_AIRFRAME,
        keep_workdir: bool = False,
        v_max: Optional[float] = None,
        first_instance: int = 0,
    ):
        self.build = Path(build).resolve()
        self.homes = homes
        self.instances = list(range(first_instance, first_instance + len(homes)))
        self.speed = float(speed)
        self.airframe = airframe
        self.keep_workdir = keep_workdir
        self.v_max = v_max
        """The fastest leg the mission plans (m/s): refused when beyond a PX4's MPC_XY_VEL_MAX."""
        self.root: Optional[Path] = None
        self.procs: list[subprocess.Popen] = []
        self.logs: list[Path] = []
        self.limits: list[dict[str, float]] = []
        """Each instance's speed parameters as PX4 reports them (SPEED_PARAMS, m/s)."""
        self._bin: Optional[Path] = None
        self._runtime: dict[Path, Optional[tuple]] = {}  # RUNTIME_FILES of the instances launched -> identity before

    def __enter__(self) -> "Px4Sitl":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _bin_dir(self) -> Path:
        """PX4's bin folder, or a private one of symlinks when the build's command links were flattened."""
        real = self.build / "bin"
        if _command_links_work(real):
            return real
        own = self.root / "bin"
        own.mkdir()
        (own / "px4").symlink_to(real / "px4")
        for p in real.glob("px4-*"):
            if p.name == "px4-alias.sh":
                shutil.copy(p, own / p.name)
            else:
                (own / p.name).symlink_to("px4")
        return own

    def _env(self, n: int) -> dict:
        lat, lon, alt = self.homes[self.instances.index(n)]
        env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_")}
        env.update(
            PX4_SIMULATOR="sihsim",
            PX4_SYS_AUTOSTART=str(self.airframe),
            PX4_SIM_SPEED_FACTOR=f"{self.speed:g}",
            PX4_HOME_LAT=f"{lat:.8f}",
            PX4_HOME_LON=f"{lon:.8f}",
            PX4_HOME_ALT=f"{alt:.2f}",
        )
        if shutil.which("bc") is None:  # rcS scales its loss timeouts by the speed factor with bc
            shim = self.root / "shim"
            shim.mkdir(exist_ok=True)
            (shim / "bc").write_text('#!/bin/sh\nread e; awk "BEGIN{print $e}"\n')
            (shim / "bc").chmod(0o755)
            env["PATH"] = f"{shim}:{env.get('PATH', '/usr/bin:/bin')}"
        return env

    def start(self) -> None:
        check_free(self.instances)
        self.root = Path(tempfile.mkdtemp(prefix="rescue-px4-"))
        try:
            self._bin = self._bin_dir()
            px4 = self._bin / "px4"
            for n in self.instances:
                wd = self.root / f"px4-{n}"
                wd.mkdir()
                log = wd / "px4.log"
                for f in RUNTIME_FILES:
                    path = Path(f.format(n=n))
                    self._runtime[path] = _identity(path)
                with open(log, "wb") as out:
                    self.procs.append(
                        subprocess.Popen(
                            [str(px4), "-d", "-i", str(n), "-w", str(wd), str(self.build / "etc")],
                            cwd=wd,
                            env=self._env(n),
                            stdin=subprocess.DEVNULL,
                            stdout=out,
                            stderr=subprocess.STDOUT,
                            process_group=0,
                        )
                    )  # its own group: stop() ends PX4 and its children together
                self.logs.append(log)
            for n in self.instances:
                self._wait_ready(n)
                self._configure(n)
                vel_max = self.limits[-1]["MPC_XY_VEL_MAX"]
                if self.v_max is not None and self.v_max > vel_max:
                    raise Px4Error(
                        f"uav.v_max = {self.v_max:g} m/s: PX4 instance {n} flies at most MPC_XY_VEL_MAX "
                        f"= {vel_max:g} m/s; use a scenario within it (px4-tiny, docs/px4.md)"
                    )
        except BaseException:
            self.stop()
            raise

    def _wait_ready(self, n: int) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        k = self.instances.index(n)
        proc, log = self.procs[k], self.logs[k]
        while True:
            text = log.read_text(errors="replace") if log.exists() else ""
            if READY_LINE in text:
                return
            if proc.poll() is not None or "already running for instance" in text or "returned with return" in text:
                raise Px4Error(f"PX4 instance {n} did not start ({self.build}): {_last_line(text)}")
            if time.monotonic() > deadline:
                raise Px4Error(
                    f"PX4 instance {n} did not finish its startup script in {START_TIMEOUT_S:g} s: {_last_line(text)}"
                )
            time.sleep(0.1)

    def _client(self, n: int, module: str, *args: str) -> str:
        """Run PX4's command client `px4-<module>` against instance n (over /tmp/px4-sock-n)."""
        try:
            r = subprocess.run(
                [str(self._bin / f"px4-{module}"), "--instance", str(n), *args],
                capture_output=True,
                text=True,
                timeout=10.0,
                stdin=subprocess.DEVNULL,
            )
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise Px4Error(f"PX4 instance {n}: px4-{module} {' '.join(args)} failed: {exc}") from None
        if r.returncode != 0:
            raise Px4Error(f"PX4 instance {n}: px4-{module} {' '.join(args)}: {_last_line(r.stdout + r.stderr)}")
        return r.stdout

    def _configure(self, n: int) -> None:
        """The controller link's streams (OFFBOARD_STREAMS); the pre-flight disarm time on the same wall-clock
        scale as at 1× (rcS scales the link-loss times so); the speed parameters read back."""
        port = str(PX4_OFFBOARD_LOCAL + n)
        for name, hz in OFFBOARD_STREAMS.items():
            self._client(n, "mavlink", "stream", "-u", port, "-s", name, "-r", f"{hz:g}")
        self._client(n, "param", "set", "COM_DISARM_PRFLT", f"{DISARM_PREFLIGHT_S * self.speed:g}")
        limits = {}
        for name in SPEED_PARAMS:
            out = self._client(n, "param", "show", name)
            m = re.search(rf"{name} \[[^\]]*\] : ([-+0-9.eE]+)", out)
            if m is None:
                raise Px4Error(f"PX4 instance {n}: no {name} in its parameters")
            limits[name] = float(m.group(1))
        self.limits.append(limits)

    def alive(self) -> list[bool]:
        return [p.poll() is None for p in self.procs]

    def log_tail(self, n: int, lines: int = 5) -> str:
        try:
            return "\n".join(self.logs[self.instances.index(n)].read_text(errors="replace").splitlines()[-lines:])
        except (OSError, IndexError):
            return ""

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
        for p in self.procs:  # PX4's worker threads may outlive the main process in its group
            _signal_group(p, signal.SIGKILL)
        self.procs = []
        for path, before in self._runtime.items():  # what PX4 made while it ran; a file it found stays
            now = _identity(path)
            if now is not None and now != before:
                try:
                    path.unlink()
                except OSError:
                    pass
        self._runtime = {}
        if self.root is not None and not self.keep_workdir:
            shutil.rmtree(self.root, ignore_errors=True)
            self.root = None


def _identity(path: Path) -> Optional[tuple]:
    """(device, inode, modification time) of `path`, or None when there is none."""
    try:
        st = path.lstat()
    except OSError:
        return None
    return (st.st_dev, st.st_ino, st.st_mtime_ns)


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _last_line(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    errors = [ln for ln in lines if "ERROR" in ln and "not found" not in ln]
    return (errors or lines or ["no output"])[-1][-300:]
