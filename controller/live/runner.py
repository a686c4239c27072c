"""`rescue-ctl run`: the SITL as a child process, the live controller against it, the recording.

`run_episode` starts the SITL (`rescue-ctl sitl`, unless it runs elsewhere),
flies the episode with a `LiveController`, stops the SITL and always closes
the MCAP recording; `slot_model_run` runs the same episode in the slot model
for comparison (evaluate's world 0 of the seed).
"""

from __future__ import annotations

import asyncio
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from mavlink_bridge.relay import RelayError
from sitl.fleet import PARENT_ENV
from sitl.model.scenario import Scenario

from .controller import LiveController, LiveError, LiveSummary
from .px4 import px4_sitl


def slot_model_run(scenario: Scenario, policy, seed: int, slots: int) -> list[dict]:
    """The same episode in the slot model (`evaluate`'s world 0 of `seed`): per-slot decisions and outcomes."""
    from controller.decision.env import RescueEnv

    env = RescueEnv(scenario, 1, seed)
    out = []
    for slot in range(slots):
        areas = env.areas[0].tolist()
        d = env.decide(policy)
        r = env.step(d)
        o = r.outcome
        out.append(
            {
                "slot": slot,
                "area": areas,
                "target": d.target[0].tolist(),
                "local_share": np.clip(d.local_share[0], 0, 1).tolist(),
                "latency_s": o.latency[0].tolist(),
                "energy_wh": o.energy_wh[0].tolist(),
                "queue_wh": r.queue_wh[0].tolist(),
            }
        )
        if r.done:
            break
    return out


class _SitlExited(Exception):
    """The SITL child ended before the episode did."""


async def _unless_sitl_exits(flight, proc) -> LiveSummary:
    """Await the controller's run; if the SITL child exits first, cancel it at once (rather
    than waiting out the controller's discovery time-out) so that the child's own error is the
    one reported."""
    task = asyncio.ensure_future(flight)
    while proc is not None and not task.done():
        await asyncio.wait({task}, timeout=0.25)
        if not task.done() and proc.poll() is not None:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            raise _SitlExited
    return await task


@dataclass(frozen=True)
class RunOptions:
    """What one live run flies and how: `rescue-ctl run`'s options, resolved by the command line."""

    scenario: Scenario
    scenario_arg: str
    """The scenario as the user named it (a preset or a file): the SITL child loads the same."""
    make_policy: Callable
    """() → a fresh policy: one for the live run, one for the slot model's run of the same episode."""
    policy_name: str
    record: Path
    seed: int = 0
    slots: Optional[int] = None
    """Fly only the first N slots (None: the whole episode)."""
    speedup: float = 1.0
    base_port: int = 14540
    listen_host: str = "127.0.0.1"
    """The address of this machine the controller's links listen on."""
    gcs: Optional[tuple] = None
    failures: tuple = ()
    """`uavN@slotK` faults the SITL child injects."""
    start_sitl: bool = True
    live_port: Optional[int] = None
    signing_secret: Optional[str] = None
    px4_build: Optional[Path] = None
    """The autopilots' SITL build to start: PX4's, or ArduPilot's when `autopilot` is "ardupilot"."""
    autopilot: str = "builtin"
    sitl_args: tuple = ()
    """More options for the SITL child (e.g. its bad radio, `--link-loss …`)."""


@dataclass
class RunResult:
    summary: Optional[LiveSummary]
    record: Optional[str]
    """The recording, or None when the run failed before any MAVLink frame (no file is left)."""
    sitl_stats: dict
    model: list
    error: Optional[str] = None
    interrupted: bool = False
    record_failure: Optional[str] = None
    """Why the recording stopped before the run ended (a failed write: disk full, file-size limit)."""


def run_episode(
    o: RunOptions, *, recorder_class=None, on_status: Optional[Callable] = None, log: Callable[[str], None] = print
) -> RunResult:
    """Start the SITL (a child process) and the controller, fly, record; always close the recording.

    `o.make_policy()` gives a fresh policy: one for the live run, one for the slot-model comparison.
    With `o.px4_build`, PX4 SITL instances (`sitl.px4`), or ArduCopter ones (`sitl.ardupilot`) with
    `o.autopilot` "ardupilot", fly the UAVs: started here, before the controller, and stopped after
    the SITL child (which runs the payloads, gateway and airship beside them: `--autopilot
    px4-external` or `ardupilot-external`).
    """
    import json
    import os
    import signal
    import subprocess
    import sys
    import tempfile

    from mavlink_bridge.recorder import Recorder, summary_message

    family = "ardupilot" if o.autopilot.startswith("ardupilot") else "px4"
    px4 = px4_sitl(o.px4_build, o.scenario, o.speedup, family)
    if px4 is not None:  # before the recording: a build that does not start (Px4Error) is the user's to fix
        px4.start()
    try:
        recorder = (recorder_class or Recorder)(
            o.record,
            live_port=o.live_port,
            metadata={
                "scenario": o.scenario.name,
                "scenario_digest": o.scenario.digest(),
                "policy": o.policy_name,
                "seed": str(o.seed),
                "autopilot": o.autopilot,
                "speedup": f"{o.speedup:g}" if o.start_sitl else "the SITL's own (sim_speed in /controller/summary)",
            },
            vehicles=[f"uav{i}" for i in range(o.scenario.uav.count)],
        )
    except BaseException:
        if px4 is not None:
            px4.stop()
        raise
    stats_path = Path(tempfile.mkdtemp(prefix="rescue-sitl-")) / "stats.json"
    kept = str(o.record)  # None once a run that heard nothing has removed its file
    proc = None
    summary = None
    error = None
    interrupted = False
    controller = None
    if px4 is not None:
        name = "ArduCopter" if family == "ardupilot" else "PX4"
        recorder.log("info", f"{name} SITL: {len(px4.procs)} instances from {o.px4_build}, speed factor {o.speedup:g}")
    try:
        from mavlink_bridge.signing import signing_key

        key = signing_key(o.signing_secret) if o.signing_secret else None
        controller = LiveController(
            o.scenario,
            o.make_policy(),
            o.policy_name,
            seed=o.seed,
            base_port=o.base_port,
            recorder=recorder,
            slots=o.slots,
            on_status=on_status,
            log=log,
            signing_key=key,
            listen_host=o.listen_host,
        )
        if o.start_sitl:
            cmd = [sys.executable, "-m", "controller.cli", "sitl", *sitl_child_args(o, stats_path)]
            proc = subprocess.Popen(
                cmd,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env={**os.environ, "PYTHONUNBUFFERED": "1", PARENT_ENV: str(os.getpid())},
            )
            ready = threading.Event()
            sitl_output = _drain(proc, ready=ready)
            if px4 is not None:  # PX4 answers MAVSDK at once: the controller starts once the payloads are up
                while not ready.wait(0.25) and proc.poll() is None:
                    pass
            recorder.log("info", f"SITL started (pid {proc.pid}): {' '.join(cmd[3:])}")
        summary = asyncio.run(_unless_sitl_exits(controller.run(), proc))
    except _SitlExited:  # the SITL's exit code and last error line become the run's error below
        error = "" if proc.returncode not in (0, -signal.SIGTERM) else "the SITL stopped before the episode ended"
    except KeyboardInterrupt:
        interrupted = True
        recorder.log("warning", "interrupted by the user")
    except (LiveError, RelayError) as exc:
        error = str(exc)
        if controller is not None and controller.crowded():
            error += f"; {controller.crowded()}"
        recorder.log("error", error)
    finally:
        if controller is not None:
            controller.relay.forward_to_vehicles = False
            time.sleep(0.3)  # frames in flight reach the SITL before it stops counting
        sitl_err = ""
        killed = False
        if proc is not None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:  # a loaded machine: our kill, not the SITL's failure
                proc.kill()
                proc.wait()
                killed = True
                recorder.log("warning", "the SITL did not stop within 20 s of SIGTERM: killed")
            sitl_err = sitl_output()
        if px4 is not None:
            px4.stop()
        if controller is not None:
            controller.relay.drain()
            controller.relay.stop()
            frames = {l.name: {"rx": l.rx_frames, "tx": l.tx_frames} for l in controller.relay.links.values()}
            if summary is None:  # failed or interrupted: keep what was flown
                summary = LiveSummary(
                    o.scenario.name,
                    o.policy_name,
                    o.seed,
                    controller.records,
                    controller.lost,
                    0.0,
                    frames,
                    controller.relay.rejected,
                    controller.sim_speed(),
                    controller.tel.autopilot_speeds(),
                )
            summary.frames = frames
        if proc is not None and proc.returncode not in (0, -signal.SIGTERM) and not (interrupted or killed):
            sitl_error = sitl_exit(proc.returncode, sitl_err or "")
            error = f"{sitl_error} ({error})" if error else sitl_error
            recorder.log("error", sitl_error)
        if summary is not None:
            recorder.json("/controller/summary", summary_message(summary.to_dict()))
        recorder.close()
        if (error is not None or interrupted) and not recorder.counts:
            Path(o.record).unlink(missing_ok=True)  # nothing was heard or sent: no stub file
            kept = None
        elif error is not None:  # an interrupted run closed its recording: the file is whole
            log(f"if the recording will not open, make it whole with: rescue-ctl recover {o.record}")
    stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    model = slot_model_run(o.scenario, o.make_policy(), o.seed, len(summary.slots)) if summary and summary.slots else []
    return RunResult(summary, kept, stats, model, error, interrupted, recorder.failure)


def sitl_exit(code: int, stderr: str) -> str:
    """What the SITL child's end says: the signal that killed it, or its exit code and last error
    line (pybullet's start-up banner is not one)."""
    if code < 0:
        return f"the SITL was killed by {signal.Signals(-code).name}"
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
    return f"the SITL exited with code {code}" + (f": {lines[-1][-300:]}" if lines else "")


def sitl_child_args(o: RunOptions, stats_path: Path) -> list[str]:
    """The options of the `rescue-ctl sitl` child that serves the run `o`, its link statistics
    written to `stats_path` on exit."""
    args = [
        "--scenario",
        o.scenario_arg,
        "--seed",
        str(o.seed),
        "--speedup",
        f"{o.speedup:g}",
        "--base-port",
        str(o.base_port),
        "--api-host",
        o.listen_host,
        "--gcs",
        f"{o.gcs[0]}:{o.gcs[1]}" if o.gcs else "none",
        "--stats",
        str(stats_path),
    ]
    for f in o.failures:
        args += ["--fail", f]
    args += list(o.sitl_args)
    if o.signing_secret:
        args += ["--signing-key", o.signing_secret]
    if o.autopilot != "builtin":  # the autopilots run already: the child adds what flies beside them
        args += ["--autopilot", "ardupilot-external" if o.autopilot.startswith("ardupilot") else "px4-external"]
    return args


def _drain(proc, keep: int = 200, ready: Optional[threading.Event] = None) -> Callable[[], str]:
    """Read the child's stdout and stderr as they come (a full pipe would block the SITL's threads
    on their next log line); returns a function that waits for the pipes to close and gives the
    last `keep` lines of stderr. `ready` is set when the SITL says where to connect (it serves)."""
    import collections

    tail: collections.deque = collections.deque(maxlen=keep)

    def read(stream, lines) -> None:
        for line in stream:
            if lines is not None:
                lines.append(line)
            elif ready is not None and "connect MAVSDK" in line:
                ready.set()

    threads = [
        threading.Thread(target=read, args=(proc.stdout, None), daemon=True),
        threading.Thread(target=read, args=(proc.stderr, tail), daemon=True),
    ]
    for t in threads:
        t.start()

    def result() -> str:
        for t in threads:
            t.join(5.0)
        return "".join(tail)

    return result
