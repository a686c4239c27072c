"""A busy machine slows a live run and never changes or ends it.

Users run `rescue-ctl run --sitl` beside training jobs: here with more CPU hogs than cores
(`cpu_hogs`, tests/conftest.py) and with the SITL stopped whole for a while. The run may take
longer; it must still end with exit 0, lose no UAV, and decide every slot as the slot model does
for the same seed (the decisions of a run on an idle machine). Nothing here is timed.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from ports import free_port_block

pytestmark = [pytest.mark.slow, pytest.mark.interop]


def _cmd(tmp_path: Path, scenario: str, *extra: str) -> list[str]:
    base = free_port_block(above=20, below=10)
    return [sys.executable, "-m", "controller.cli", "run", "--sitl", "--scenario", scenario, "--policy", "greedy",
            "--gcs", "none", "--base-port", str(base), "--record", str(tmp_path / f"{scenario}.mcap"), "--json",
            *extra]  # fmt: skip


def _same_decisions_as_the_slot_model(out: dict) -> None:
    live = [(s["areas"], s["target"], s["local_share"]) for s in out["summary"]["slots"]]
    model = [(m["area"], m["target"], m["local_share"]) for m in out["slot_model"]]
    assert live and live == model


@pytest.mark.parametrize("scenario", ["default", "large"])
def test_cpu_hogs_slow_a_run_and_change_no_decision(tmp_path, scenario, cpu_hogs):
    proc = subprocess.run(_cmd(tmp_path, scenario, "--slots", "2", "--speedup", "200"), capture_output=True,
                          text=True, timeout=900)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    assert out["summary"]["lost"] == {} and " lost" not in proc.stderr
    _same_decisions_as_the_slot_model(out)
    assert math.isfinite(out["summary"]["sim_speed"]) and out["summary"]["sim_speed"] > 0


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def test_a_sitl_stopped_for_3_s_during_a_leg_loses_nobody(tmp_path):
    """SIGSTOP of the SITL process while the legs fly: every link falls silent at once and the
    SITL's clock stands still, so nobody is lost; the run goes on when it resumes."""
    proc = subprocess.Popen(_cmd(tmp_path, "tiny", "--speedup", "20"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    lines: list[str] = []
    started = threading.Event()

    def read() -> None:
        for line in proc.stderr:
            lines.append(line)
            if "slot 0: legs started" in line:
                started.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert started.wait(180), "".join(lines)[-3000:]
        (sitl,) = _children(proc.pid)
        os.kill(sitl, signal.SIGSTOP)
        time.sleep(3.0)
        os.kill(sitl, signal.SIGCONT)
        stdout = proc.communicate(timeout=600)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(5)
    assert proc.returncode == 0, "".join(lines)[-3000:]
    out = json.loads(stdout)
    assert out["summary"]["lost"] == {}, "".join(lines)[-3000:]
    _same_decisions_as_the_slot_model(out)
