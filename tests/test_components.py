"""The components of one system, as a client on the wire meets them: which component answers a command,
and which frames keep a link alive or move a slot on the controller's side.

A UAV of the SITL is two components on two sockets (the autopilot, component 1, and the rescue payload,
`PAYLOAD_COMPID`); a pymavlink `udpin` connection sends what it writes to every address it heard from,
so both components hear every command a ground station sends (docs/mavlink.md, "Commands and
components"). Real sockets, the real `rescue-ctl sitl` / `rescue-ctl run --sitl` processes, real
pymavlink and the controller's real `Relay`.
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
from types import SimpleNamespace

import pytest
from mcap.reader import make_reader
from peers import MavPeer

from mavlink_bridge.contract import AUTOPILOT_COMPID, GATEWAY_PORT_OFFSET, GATEWAY_SYSID, PAYLOAD_COMPID
from mavlink_bridge.dialect import rescue as mavlink
from mavlink_bridge.recorder import Recorder
from mavlink_bridge.relay import Relay

pytestmark = pytest.mark.interop

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "controller.cli"]
UNKNOWN = 31999  # a command id no component of the SITL handles
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
REQUEST = mavlink.MAV_CMD_REQUEST_MESSAGE
STRANGER_COMPID = 77


# --------------------------------------------------------------------------- commands and components
@pytest.fixture(scope="module")
def sitl(port_block):
    """`rescue-ctl sitl --scenario tiny` on free ports: (process, base port)."""
    base = port_block(2, 10, host="127.0.0.1")
    proc = subprocess.Popen(
        [*CLI, "sitl", "--scenario", "tiny", "--speedup", "10", "--base-port", str(base), "--gcs", "none"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    yield proc, base
    proc.terminate()
    proc.communicate(timeout=20)


def _ground_station(port: int, components: set):
    """A pymavlink `udpin` connection on `port` that has heard every (system, component) of `components`."""
    from pymavlink import mavutil

    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    heard: set = set()
    deadline = time.monotonic() + 60
    while not components <= heard:
        assert time.monotonic() < deadline, f"heard only {sorted(heard)} on {port}"
        m = c.recv_match(blocking=True, timeout=0.5)
        if m is not None and m.get_type() != "BAD_DATA":
            heard.add((m.get_srcSystem(), m.get_srcComponent()))
    assert len(c.clients) == len(components)  # it writes to each component's socket
    return c


def _acks(c, components: set, target: tuple, command: int, p1: float = 0.0) -> list[tuple]:
    """Send `command` to `target` (system, component) and return every COMMAND_ACK for it as
    (component, result). A PING to all follows it on each socket; once every component has answered
    that, each has read the command before it, so its ack (if any) is in."""
    c.mav.command_long_send(*target, command, 0, p1, 0, 0, 0, 0, 0, 0)
    seq = int(time.monotonic_ns() & 0xFFFFFFFF)
    c.mav.ping_send(0, seq, 0, 0)
    pinged: set = set()
    acks = []
    deadline = time.monotonic() + 30
    while not components <= pinged:
        assert time.monotonic() < deadline, f"no PING answer from {sorted(components - pinged)}"
        m = c.recv_match(type=["COMMAND_ACK", "PING"], blocking=True, timeout=0.5)
        if m is None:
            continue
        src = (m.get_srcSystem(), m.get_srcComponent())
        if m.get_type() == "PING" and m.seq == seq:
            pinged.add(src)
        elif m.get_type() == "COMMAND_ACK" and m.command == command:
            acks.append((src[1], m.result))
    return acks


def test_a_command_is_answered_once_by_the_component_it_is_for(sitl):
    """To the autopilot (component 1) or to every component (0): one ack, the autopilot's, though the
    payload's socket hears the same command; an unknown broadcast is UNSUPPORTED from the autopilot only
    (as PX4's commander answers it); the payload answers what is addressed to it; no component answers
    a command for another system."""
    _, base = sitl
    uav = {(1, AUTOPILOT_COMPID), (1, PAYLOAD_COMPID)}
    c = _ground_station(base, uav)
    try:
        accepted, unsupported = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_UNSUPPORTED
        assert _acks(c, uav, (1, AUTOPILOT_COMPID), ARM, 0) == [(AUTOPILOT_COMPID, accepted)]
        assert _acks(c, uav, (1, 0), ARM, 0) == [(AUTOPILOT_COMPID, accepted)]
        assert _acks(c, uav, (1, 0), UNKNOWN) == [(AUTOPILOT_COMPID, unsupported)]
        assert _acks(c, uav, (0, 0), UNKNOWN) == [(AUTOPILOT_COMPID, unsupported)]
        version = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION  # the autopilot's only
        assert _acks(c, uav, (1, 0), REQUEST, version) == [(AUTOPILOT_COMPID, accepted)]
        assert _acks(c, uav, (1, PAYLOAD_COMPID), UNKNOWN) == [(PAYLOAD_COMPID, unsupported)]
        assert _acks(c, uav, (1, PAYLOAD_COMPID), REQUEST, version) == [(PAYLOAD_COMPID, mavlink.MAV_RESULT_DENIED)]
        assert _acks(c, uav, (2, 0), ARM, 0) == []
        assert _acks(c, uav, (2, AUTOPILOT_COMPID), ARM, 0) == []
    finally:
        c.close()


def test_a_station_answers_a_broadcast_only_for_a_command_it_handles(sitl):
    _, base = sitl
    gateway = {(GATEWAY_SYSID, AUTOPILOT_COMPID)}
    c = _ground_station(base + GATEWAY_PORT_OFFSET, gateway)
    try:
        assert _acks(c, gateway, (GATEWAY_SYSID, 0), UNKNOWN) == []
        assert _acks(c, gateway, (GATEWAY_SYSID, AUTOPILOT_COMPID), UNKNOWN) == [
            (AUTOPILOT_COMPID, mavlink.MAV_RESULT_UNSUPPORTED)
        ]
        heartbeat = mavlink.MAVLINK_MSG_ID_HEARTBEAT
        assert _acks(c, gateway, (GATEWAY_SYSID, 0), REQUEST, heartbeat) == [
            (AUTOPILOT_COMPID, mavlink.MAV_RESULT_ACCEPTED)
        ]
    finally:
        c.close()


# --------------------------------------------------------------------------- the relay: who keeps a link alive
@pytest.fixture
def relay(tmp_path, port_block):
    """The controller's relay with one UAV link (system 1: autopilot and payload), as `LiveController`
    opens it: (relay, link, its address, the frames handed on)."""
    got = []
    rec = Recorder(tmp_path / "r.mcap")
    r = Relay(rec, lambda link, m: got.append(m))
    port = port_block(1, host="127.0.0.1")
    link = r.add("uav0", port, 1, components=(AUTOPILOT_COMPID, PAYLOAD_COMPID))
    r.start()
    yield r, link, ("127.0.0.1", port), got
    r.stop()
    rec.close()


def _wait(pred, what: str):
    deadline = time.monotonic() + 10
    while not pred():
        assert time.monotonic() < deadline, what
        time.sleep(0.01)


def _heartbeat(p: MavPeer):
    return p.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)


def test_only_the_expected_components_from_their_peers_keep_a_link_alive(relay):
    """After the autopilot's frame, a stranger's HEARTBEATs as component 77 of the system and the
    autopilot's id from a second address are dropped and counted; none of them moves `last_rx`."""
    r, link, addr, got = relay
    autopilot, stranger, second = (
        MavPeer(sysid=1, compid=AUTOPILOT_COMPID),
        MavPeer(sysid=1, compid=STRANGER_COMPID),
        MavPeer(sysid=1, compid=AUTOPILOT_COMPID),
    )
    try:
        autopilot.send(_heartbeat(autopilot), addr)
        _wait(lambda: len(got) == 1, "the autopilot's heartbeat")
        heard = link.last_rx
        for _ in range(20):
            stranger.send(_heartbeat(stranger), addr)
            second.send(_heartbeat(second), addr)
        _wait(lambda: sum(link.rejected.values()) == 40, f"40 frames dropped, got {dict(link.rejected)}")
        assert link.rejected["not from a component the controller expects"] == 20
        assert link.rejected["not from the link's peer"] == 20
        assert link.last_rx == heard and len(got) == 1
        assert set(link.peers) == {AUTOPILOT_COMPID}
    finally:
        for p in (autopilot, stranger, second):
            p.close()


def test_a_frame_forwarded_by_the_autopilot_is_no_second_sender(relay):
    """The payload's frame routed through the autopilot's address is a copy: no second sender, no warning
    (PX4 forwards MAVSDK's PING to its payload link and the payload's answer back to the controller's);
    another address sending the autopilot's frames is one."""
    from controller.live.watch import LinkWatch

    r, link, addr, got = relay
    autopilot, payload, other = (
        MavPeer(sysid=1, compid=AUTOPILOT_COMPID),
        MavPeer(sysid=1, compid=PAYLOAD_COMPID),
        MavPeer(sysid=1, compid=AUTOPILOT_COMPID),
    )
    forwarder = MavPeer(sysid=1, compid=PAYLOAD_COMPID)  # packs the payload's frames, sent from the autopilot
    watch = SimpleNamespace(relay=r)
    try:
        autopilot.send(_heartbeat(autopilot), addr)
        payload.send(_heartbeat(payload), addr)
        _wait(lambda: len(got) == 2, "both components' heartbeats")
        for seq in range(3):  # the payload's answers to MAVSDK's (245, 190) PING, from the autopilot's socket
            autopilot.send_raw(forwarder.pack(forwarder.mav.ping_encode(seq, seq, 245, 190)), addr)
        autopilot.send(_heartbeat(autopilot), addr)
        _wait(lambda: len(got) == 3, "the autopilot's second heartbeat")
        assert link.forwarded == 3 and link.others == set() and sum(link.rejected.values()) == 0
        assert LinkWatch.crowded(watch) == ""
        other.send(_heartbeat(other), addr)
        _wait(lambda: link.others, "the second sender")
        assert link.others == {other.address}
        (a_host, a_port), (o_host, o_port) = autopilot.address, other.address
        assert f"from {a_host}:{a_port} and also from {o_host}:{o_port})" in LinkWatch.crowded(watch)
    finally:
        for p in (autopilot, payload, other, forwarder):
            p.close()


# --------------------------------------------------------------------------- a stranger and a killed SITL
def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _sitl_child(pid: int) -> int | None:
    for c in _children(pid):
        try:
            cmd = Path(f"/proc/{c}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"sitl" in cmd:
            return c
    return None


@pytest.mark.slow
def test_a_stranger_claiming_a_uav_component_does_not_keep_a_killed_run_alive(tmp_path, port_block):
    """HEARTBEATs from a new socket as component 77 of each UAV's system, on the controller's UAV ports,
    all through a `run --sitl` without signing: when the SITL is killed (-9) the run still ends at once,
    exit 1 with one line, and the relay never took the stranger for a component of the UAV."""
    base = port_block(2, 10, host="127.0.0.1")
    record = tmp_path / "run.mcap"
    run = subprocess.Popen(
        [*CLI, "run", "--sitl", "--scenario", "tiny", "--policy", "greedy", "--speedup", "100"]
        + ["--gcs", "none", "--base-port", str(base), "--record", str(record)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    stderr: list[str] = []
    flying = threading.Event()

    def read() -> None:
        for line in run.stderr:
            stderr.append(line)
            if "legs started" in line:
                flying.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    stop = threading.Event()
    sent = [0]

    def stranger() -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mavs = [mavlink.MAVLink(None, srcSystem=i + 1, srcComponent=STRANGER_COMPID) for i in range(2)]
        while not stop.wait(0.05):
            for i, mav in enumerate(mavs):
                hb = mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)
                s.sendto(hb.pack(mav), ("127.0.0.1", base + i))
                sent[0] += 1
        s.close()

    spam = threading.Thread(target=stranger, daemon=True)
    try:
        deadline = time.monotonic() + 60
        while (child := _sitl_child(run.pid)) is None:
            assert run.poll() is None and time.monotonic() < deadline, "".join(stderr)
            time.sleep(0.05)
        spam.start()
        assert flying.wait(120), "".join(stderr)
        os.kill(child, signal.SIGKILL)
        killed = time.monotonic()
        run.wait(timeout=60)
        ended_s = time.monotonic() - killed
    finally:
        stop.set()
        if run.poll() is None:
            run.kill()
            run.wait()
    reader.join(5)
    assert sent[0] > 0
    failures = [ln for ln in stderr if ln.startswith("rescue-ctl:")]
    assert run.returncode == 1 and len(failures) == 1, "".join(stderr)
    assert not any("Traceback" in ln for ln in stderr), "".join(stderr)
    assert ended_s < 10.0, f"the run ended {ended_s:.1f} s after the kill"
    with open(record, "rb") as f:
        reader_ = make_reader(f)
        events = [m.data for _, _, m in reader_.iter_messages(topics=["/events"])]
        summary = [json.loads(m.data) for _, _, m in reader_.iter_messages(topics=["/controller/summary"])]
    assert events and not any(f"component {STRANGER_COMPID} at".encode() in e for e in events)
    rejected = summary[-1]["rejected"]
    for name in ("uav0", "uav1"):
        assert rejected[name].get("not from a component the controller expects", 0) > 0, rejected
