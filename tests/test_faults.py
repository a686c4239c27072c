"""The live controller when things go wrong: a stalled controller, every UAV lost, a dead SITL,
a run that never hears a frame, ports that clash. Real `rescue-ctl` processes over real UDP.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from ports import free_port_block

from controller.live.liveness import (
    DEAD_AFTER_S,
    LOST_AFTER_S,
    PeerClock,
    StallClock,
    all_silent,
    peer_seconds,
    silent_uavs,
)
from mavlink_bridge.contract import DEFAULT_BASE_PORT, DEFAULT_GCS, port_plan, uav_port
from mavlink_bridge.replay import summarise

CLI = [sys.executable, "-m", "controller.cli"]


# --------------------------------------------------------------------------- the rules, alone
def test_one_silent_link_among_heard_ones_is_lost():
    now = 100.0
    # uav1 silent 2 s while uav0 and the gateway were heard just now; awake for a long time
    assert silent_uavs([99.9, 98.0], [99.95], [True, True], now, awake_since=0.0, lost_after_s=1.5) == [(1, 2.0)]
    # the same silence right after a stall of this process: not (yet) a loss
    assert silent_uavs([99.9, 98.0], [99.95], [True, True], now, awake_since=99.0, lost_after_s=1.5) == []
    # every link silent at once: a stall or a dead peer, never a loss of one UAV
    assert silent_uavs([95.0, 95.1], [95.05], [True, True], now, awake_since=0.0, lost_after_s=1.5) == []
    # never heard (0) and already lost UAVs are not judged
    assert silent_uavs([0.0, 90.0], [99.9], [True, False], now, awake_since=0.0, lost_after_s=1.5) == []


def test_a_silent_uav_is_judged_in_its_peers_own_time():
    now = 100.0
    # uav1 silent 6 s of wall time (past lost_after_s = 5) while uav0 and the gateway were heard
    args = ([99.9, 94.0], [99.95], [True, True], now, 0.0, 5.0)
    assert silent_uavs(*args) == [(1, 6.0)]
    # ...but the starved SITL ran only 3 s of its own time meanwhile: slow, not lost
    assert silent_uavs(*args, peer_s=[0.1, 3.0]) == []
    # the SITL ran on (5.5 s at its usual pace): lost
    assert silent_uavs(*args, peer_s=[0.1, 5.5]) == [(1, 6.0)]


def test_peer_seconds_are_the_clocks_advance_at_its_usual_pace():
    # a SITL at 200x: 1000 simulated seconds are 5 s of its usual time
    assert peer_seconds(1_000_000.0, [0.0, 500_000.0], pace=200.0) == [5.0, 2.5]
    assert peer_seconds(1_000.0, [0.0], pace=float("nan")) is None


def test_peer_clock_notes_where_the_clock_stood_at_each_links_last_frame():
    clock = PeerClock(2)
    assert clock.silences(0.0, None, [0.0, 0.0]) is None  # no slot status yet
    assert clock.silences(10.0, 0.0, [10.0, 10.0]) is None  # the pace is known after some wall time
    # 10 s later the clock stands at 2000 s (pace 200); uav0 was heard just now, uav1 last at t = 10 s
    assert clock.silences(20.0, 2_000_000.0, [20.0, 10.0]) == [0.0, 10.0]
    # then the SITL is starved: 10 s more of wall time bring only 200 s more of its time, so its pace
    # since it was first heard is 2200 s / 20 s = 110, and uav1's 2200 s of silence are 20 s of it
    assert clock.silences(30.0, 2_200_000.0, [30.0, 10.0]) == [0.0, 20.0]


def test_all_silent_waits_for_this_process_to_be_awake():
    assert all_silent([90.0, 91.0], now=100.0, awake_since=0.0, dead_after_s=5.0)
    assert not all_silent([90.0, 91.0], now=100.0, awake_since=97.0, dead_after_s=5.0)
    assert not all_silent([0.0, 0.0], now=100.0, awake_since=0.0, dead_after_s=5.0)


def test_stall_clock_notices_a_gap_between_ticks():
    t = [10.0]
    clock = StallClock(stall_s=0.5, clock=lambda: t[0])
    t[0] = 10.3
    assert clock.note() == 10.0 and clock.stalls == 0
    t[0] = 13.3  # three seconds without a tick: the process was stopped
    assert clock.note() == 13.3 and clock.stalls == 1


def test_the_port_plan_stays_off_the_ground_station_port_for_any_fleet():
    for uavs in (1, 10, 11, 30, 60):
        ports = list(port_plan(DEFAULT_BASE_PORT, uavs).values())
        assert len(set(ports)) == len(ports) and DEFAULT_GCS[1] not in ports
        assert not any(14551 <= p <= 14559 for p in ports)
    assert [uav_port(DEFAULT_BASE_PORT, i) for i in (0, 9, 10)] == [14540, 14549, 14570]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--base-port", "14545"], "uav5's port 14550 is the ground-station port"),
        (["--base-port", "65530"], "must lie in 1024…65535"),
    ],
)
def test_a_port_plan_that_clashes_is_exit_2(args, needle, tmp_path):
    proc = subprocess.run(
        [
            *CLI,
            "run",
            "--sitl",
            "--scenario",
            "large",
            "--policy",
            "greedy",
            "--record",
            str(tmp_path / "r.mcap"),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "r.mcap").exists()


def test_a_port_in_use_is_exit_2_naming_it(tmp_path):
    base = free_port_block(above=4, below=10)
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", base + 1))
    try:
        proc = subprocess.run(
            [
                *CLI,
                "run",
                "--sitl",
                "--scenario",
                "tiny",
                "--policy",
                "greedy",
                "--gcs",
                "none",
                "--base-port",
                str(base),
                "--record",
                str(tmp_path / "r.mcap"),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        taken.close()
    assert proc.returncode == 2, proc.stderr
    assert f"udp 127.0.0.1:{base + 1}, uav1's link, is taken" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


# --------------------------------------------------------------------------- live runs
def _run(tmp: Path, *extra: str, base: int, record: str = "run.mcap") -> list[str]:
    return [
        *CLI,
        "run",
        "--sitl",
        "--scenario",
        "tiny",
        "--policy",
        "greedy",
        "--base-port",
        str(base),
        "--gcs",
        "none",
        "--record",
        str(tmp / record),
        *extra,
    ]


class _Lines(threading.Thread):
    """Collects a stream's lines as they come."""

    def __init__(self, stream):
        super().__init__(daemon=True)
        self.stream, self.lines = stream, []
        self.start()

    def run(self):
        for line in self.stream:
            self.lines.append(line)

    def wait_for(self, text: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(text in ln for ln in self.lines):
                return True
            time.sleep(0.05)
        return False


def _events(record: Path) -> list[bytes]:
    with open(record, "rb") as f:
        return [m.data for _, _, m in make_reader(f).iter_messages(topics=["/events"])]


@pytest.mark.slow
@pytest.mark.interop
def test_a_stalled_controller_declares_no_uav_lost(tmp_path):
    """SIGSTOP of the controller for twice LOST_AFTER_S while its legs fly: every link falls
    silent at once and the sockets queue up; nothing is lost and the decisions stay the slot model's."""
    base = free_port_block(above=4, below=10)
    proc = subprocess.Popen(
        _run(tmp_path, "--speedup", "50", "--slots", "2", "--json", base=base),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    err, stdout = _Lines(proc.stderr), _Lines(proc.stdout)
    try:
        assert err.wait_for("slot 0: legs started", 120), "".join(err.lines)[-3000:]
        os.kill(proc.pid, signal.SIGSTOP)  # the controller only: its SITL child flies on
        time.sleep(2 * LOST_AFTER_S)
        os.kill(proc.pid, signal.SIGCONT)
        proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    err.join(5)
    stdout.join(5)
    out = "".join(stdout.lines)
    assert proc.returncode == 0, "".join(err.lines)[-3000:]
    res = json.loads(out)
    s = res["summary"]
    assert s["lost"] == {}, s["lost"]
    assert [r["areas"] for r in s["slots"]] == [m["area"] for m in res["slot_model"]]
    assert [r["target"] for r in s["slots"]] == [m["target"] for m in res["slot_model"]]
    assert all(st == "completed" for r in s["slots"] for st in r["status"])


@pytest.mark.slow
@pytest.mark.interop
def test_every_uav_lost_is_one_line_exit_1_and_a_complete_recording(tmp_path):
    base = free_port_block(above=4, below=10)
    try:
        proc = subprocess.run(
            _run(tmp_path, "--speedup", "200", "--fail", "uav0@slot1", "--fail", "uav1@slot1", base=base),
            capture_output=True,
            text=True,
            timeout=300,
        )
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"no end after 300 s: {(exc.stderr or b'')[-3000:]!r}")
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("rescue-ctl: run failed: every UAV is lost: ") and "uav0" in last and "uav1" in last
    s = summarise(tmp_path / "run.mcap")
    assert s["complete"], s
    assert any(b"every UAV is lost" in e for e in _events(tmp_path / "run.mcap"))
    assert f"recording (kept): {tmp_path / 'run.mcap'}" in proc.stdout


@pytest.mark.slow
@pytest.mark.interop
def test_a_lost_uavs_task_fails_with_a_reason_and_its_area_returns_to_the_pool(tmp_path):
    base = free_port_block(above=4, below=10)
    proc = subprocess.run(
        _run(tmp_path, "--speedup", "100", "--fail", "uav1@slot1", "--json", base=base),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout)["summary"]
    statuses = [list(zip(r["status"], r["reason"])) for r in s["slots"]]
    assert statuses[0] == [("completed", ""), ("completed", "")]
    assert all(st[1] in (("failed", "uav lost"), ("none", "uav lost")) for st in statuses[1:])
    assert all(st[0] == ("completed", "") for st in statuses)
    assert s["tasks"]["completed"] == len(s["slots"]) + 1
    # mean latency over the finished tasks only (a failed task has none)
    lat = [v for r in s["slots"] for v in r["latency_s"] if v is not None]
    assert s["mean_latency_s"] == pytest.approx(sum(lat) / len(lat))


@pytest.mark.slow
@pytest.mark.interop
def test_a_killed_sitl_ends_connect_promptly_naming_the_silent_systems(tmp_path):
    base = free_port_block(above=4, below=10)
    sitl = subprocess.Popen(
        [*CLI, "sitl", "--scenario", "tiny", "--speedup", "20", "--base-port", str(base), "--gcs", "none"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    run = subprocess.Popen(
        [
            *CLI,
            "run",
            "--connect",
            f"udpin://127.0.0.1:{base}",
            "--scenario",
            "tiny",
            "--policy",
            "greedy",
            "--record",
            str(tmp_path / "c.mcap"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    err = _Lines(run.stderr)
    try:
        assert err.wait_for("slot 0: legs started", 120), "".join(err.lines)[-3000:]
        sitl.kill()
        t0 = time.monotonic()
        run.wait(timeout=120)  # the slot's own wait would be 3 slots + τ of simulated time (minutes)
        took = time.monotonic() - t0
    finally:
        for p in (sitl, run):
            if p.poll() is None:
                p.kill()
    err.join(5)
    text = "".join(err.lines)
    assert run.returncode == 1, text[-3000:]
    last = text.strip().splitlines()[-1]
    assert f"no frame for {DEAD_AFTER_S:g} s of wall time from uav0, uav1, ger-gateway, airship" in last, last
    print(f"the controller exited {took:.1f} s after the SITL was killed")
    assert took < 60, took  # dead_after_s of silence plus the shutdown; a generous bound for a busy machine
    assert summarise(tmp_path / "c.mcap")["complete"]


@pytest.mark.slow
@pytest.mark.interop
def test_a_run_that_hears_nothing_leaves_no_stub(tmp_path):
    base = free_port_block(above=4, below=10)
    proc = subprocess.run(
        [
            *CLI,
            "run",
            "--connect",
            f"udpin://127.0.0.1:{base}",
            "--scenario",
            "tiny",
            "--policy",
            "greedy",
            "--record",
            str(tmp_path / "n.mcap"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert not (tmp_path / "n.mcap").exists()
    assert "recording:" not in proc.stdout and "no recording kept" in proc.stdout


# --------------------------------------------------------------------------- lossy links
class LossyProxy(threading.Thread):
    """An external bad radio between the SITL and `run --connect`, independent of the SITL's own
    injector: for every link of the port plan it listens where the SITL sends (base `inner`) and
    forwards to the controller (base `outer`) from one socket per SITL sender, as a NAT would (a UAV's
    autopilot and payload are two senders), and back; each datagram, each way, is dropped,
    duplicated or held back behind the next one with the given probabilities."""

    def __init__(self, inner: int, outer: int, uavs: int, loss: float, dup: float, reorder: float, seed: int):
        super().__init__(daemon=True)
        import random

        self.rng = random.Random(seed)
        self.loss, self.dup, self.reorder = loss, dup, reorder
        self.inner = {}  # socket where the SITL sends -> (the controller's address, link name)
        self.outer = {}  # (inner socket, SITL sender) -> our socket facing the controller for that sender
        self.back = {}  # that socket -> (inner socket, SITL sender, link name)
        outer_plan = port_plan(outer, uavs)
        for name, port in port_plan(inner, uavs).items():
            a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            a.bind(("127.0.0.1", port))
            self.inner[a] = (("127.0.0.1", outer_plan[name]), name)
        self.blackout: dict[str, float] = {}  # link name -> monotonic time until which it drops everything
        self.held = {}
        self.stop = threading.Event()
        self.counts = {"lost": 0, "dup": 0, "reordered": 0, "passed": 0}
        self.start()

    def _deliver(self, sock, data, dest):
        r = self.rng.random
        if r() < self.loss:
            self.counts["lost"] += 1
            return
        if sock not in self.held and r() < self.reorder:
            self.held[sock] = (data, dest)
            self.counts["reordered"] += 1
            return
        out = [(data, dest)] * (2 if r() < self.dup else 1)
        self.counts["dup"] += len(out) - 1
        if sock in self.held:
            out.append(self.held.pop(sock))
        for d, to in out:
            sock.sendto(d, to)
            self.counts["passed"] += 1

    def run(self):
        import select

        while not self.stop.is_set():
            ready, _, _ = select.select([*self.inner, *self.back], [], [], 0.05)
            for s in ready:
                data, addr = s.recvfrom(65535)
                if s in self.inner:  # from a SITL sender: on to the controller from that sender's socket
                    dest, name = self.inner[s]
                    out = self.outer.get((s, addr))
                    if out is None:
                        out = self.outer[(s, addr)] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                        out.bind(("127.0.0.1", 0))
                        self.back[out] = (s, addr, name)
                else:  # from the controller: back to the sender that socket stands for
                    out, dest, name = self.back[s]
                if time.monotonic() < self.blackout.get(name, 0.0):
                    continue
                self._deliver(out, data, dest)

    def close(self):
        self.stop.set()
        self.join(2)
        for s in [*self.inner, *self.back]:
            s.close()


def _connect_run(tmp: Path, name: str, sitl_args: list[str], proxy: dict | None = None) -> dict:
    base = free_port_block(above=4, below=10)
    outer = free_port_block(above=4, below=10) if proxy else base
    sitl = subprocess.Popen(
        [*CLI, "sitl", "--scenario", "tiny", "--speedup", "100", "--base-port", str(base), "--gcs", "none", *sitl_args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    px = LossyProxy(base, outer, 2, **proxy) if proxy else None
    try:
        run = subprocess.run(
            [
                *CLI,
                "run",
                "--connect",
                f"udpin://127.0.0.1:{outer}",
                "--scenario",
                "tiny",
                "--policy",
                "nearest",
                "--slots",
                "2",
                "--record",
                str(tmp / f"{name}.mcap"),
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=400,
        )
    finally:
        sitl.terminate()
        sitl.wait(20)
        if px is not None:
            px.close()
    assert "Traceback" not in run.stderr, run.stderr[-3000:]
    out = json.loads(run.stdout) if run.stdout.strip() else {}
    out.update(returncode=run.returncode, stderr=run.stderr, proxy=px.counts if px else None)
    return out


def _figures(out: dict) -> list:
    return [(r["areas"], r["target"], r["local_share"], r["status"]) for r in out["summary"]["slots"]]


@pytest.mark.slow
@pytest.mark.interop
def test_twenty_percent_loss_dup_and_reorder_give_the_loss_free_figures(tmp_path):
    """The SITL's own bad radio and an external proxy, each at 20 % loss, 5 % duplication and 5 %
    reordering per datagram and direction: decisions and statuses equal the loss-free run's, and
    per-task latencies and energies equal them to 1e-3 relative: two loss-free runs differ by as
    much (wall-clock physics ticks; measured 3.4e-4 on a 2 Wh transmission energy at speed-up 100)."""
    clean = _connect_run(tmp_path, "clean", [])
    assert clean["returncode"] == 0, clean["stderr"][-3000:]
    bad = {"loss": 0.2, "dup": 0.05, "reorder": 0.05}
    runs = {
        "injector": _connect_run(
            tmp_path,
            "injector",
            ["--link-loss", "0.2", "--link-dup", "0.05", "--link-reorder", "0.05", "--link-seed", "7"],
        ),
        "proxy": _connect_run(tmp_path, "proxy", [], proxy={**bad, "seed": 7}),
    }
    assert runs["proxy"]["proxy"]["lost"] > 100  # the proxy did drop what it should
    for name, out in runs.items():
        assert out["returncode"] == 0, (name, out["stderr"][-3000:])
        assert _figures(out) == _figures(clean), name
        for r, c in zip(out["summary"]["slots"], clean["summary"]["slots"]):
            assert r["latency_s"] == pytest.approx(c["latency_s"], rel=1e-3), name
            assert r["energy_wh"] == pytest.approx(c["energy_wh"], rel=1e-3), name


@pytest.mark.slow
@pytest.mark.interop
def test_a_uav_silent_for_a_while_is_lost_then_readmitted(tmp_path):
    """uav1's link blacked out for LOST_AFTER_S + 3 s during slot 0's legs (an external proxy drops
    everything both ways): uav1 is lost, its task fails and its subarea stays unvisited; heard again, it is
    re-admitted at slot 1 and flies the rest of the episode."""
    base, outer = free_port_block(above=4, below=10), free_port_block(above=4, below=10)
    sitl = subprocess.Popen(
        [*CLI, "sitl", "--scenario", "tiny", "--speedup", "50", "--base-port", str(base), "--gcs", "none"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    px = LossyProxy(base, outer, 2, loss=0.0, dup=0.0, reorder=0.0, seed=0)
    run = subprocess.Popen(
        [
            *CLI,
            "run",
            "--connect",
            f"udpin://127.0.0.1:{outer}",
            "--scenario",
            "tiny",
            "--policy",
            "greedy",
            "--record",
            str(tmp_path / "b.mcap"),
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    err, stdout = _Lines(run.stderr), _Lines(run.stdout)
    try:
        assert err.wait_for("slot 0: legs started", 120), "".join(err.lines)[-3000:]
        px.blackout["uav1"] = time.monotonic() + LOST_AFTER_S + 3.0  # lost after LOST_AFTER_S, back in slot 0
        run.wait(timeout=300)
    finally:
        for p in (sitl, run):
            if p.poll() is None:
                p.kill()
        px.close()
    err.join(5)
    stdout.join(5)
    out = "".join(stdout.lines)
    text = "".join(err.lines)
    assert run.returncode == 0, text[-3000:]
    s = json.loads(out)["summary"]
    assert s["lost"]["uav1"]["slot"] == 0 and s["lost"]["uav1"].get("readmitted_slot") == 1, (
        s["lost"],
        [(r["alive"], r["status"], r["reason"]) for r in s["slots"]],
        text[-2000:],
    )
    first, rest = s["slots"][0], s["slots"][1:]
    assert (first["status"][1], first["reason"][1]) == ("failed", "uav lost")
    assert all(r["alive"] == [True, True] and "failed" not in r["status"] for r in rest), [
        (r["alive"], r["status"], r["reason"]) for r in s["slots"]
    ]
    assert "uav1 heard again: re-admitted at slot 1" in text, text


@pytest.mark.slow
@pytest.mark.interop
def test_two_sitls_on_one_base_port_are_named(tmp_path):
    """Two SITLs sending to the same base port: the relay keeps the first sender of each system and the
    controller names the links where a second one sends (in /events and on stderr)."""
    base = free_port_block(above=4, below=10)
    sitls = [
        subprocess.Popen(
            [*CLI, "sitl", "--scenario", "tiny", "--speedup", "50", "--base-port", str(base), "--gcs", "none"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for _ in range(2)
    ]
    try:
        run = subprocess.run(
            [
                *CLI,
                "run",
                "--connect",
                f"udpin://127.0.0.1:{base}",
                "--scenario",
                "tiny",
                "--policy",
                "greedy",
                "--slots",
                "1",
                "--record",
                str(tmp_path / "two.mcap"),
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        for p in sitls:
            p.terminate()
            p.wait(20)
    assert "Traceback" not in run.stderr
    assert "two senders on one link, only the first is heard: uav0 (system 1 from 127.0.0.1:" in run.stderr, run.stderr[
        -3000:
    ]
    assert any(b"two senders on one link" in e for e in _events(tmp_path / "two.mcap"))
