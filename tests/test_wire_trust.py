"""What the links trust, probed as another process on the same host would: malformed datagrams,
replayed signed commands, forged offload results during a signed live run.

Real sockets and processes throughout (the SITL's `Fleet` in process, the controller's `Relay`
with a real recorder, `rescue-ctl run --sitl` as a subprocess).
"""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from peers import MavPeer

from mavlink_bridge.contract import CONTROLLER_SYSID, PAYLOAD_COMPID
from mavlink_bridge.dialect import rescue as mavlink
from mavlink_bridge.recorder import Recorder
from mavlink_bridge.relay import Relay
from mavlink_bridge.replay import iter_raw
from mavlink_bridge.signing import parse_datagram, signing_key, verifying_parser
from sitl.fleet import Fleet

pytestmark = pytest.mark.interop

# a MAVLink 2 header claiming a 255-byte payload, in a 30-byte datagram
TRUNCATED = bytes([0xFD, 0xFF, 0, 0, 0, 0xFF, 0xBE, 0, 0, 0]) + bytes(20)


@pytest.fixture
def fleet_of(port_block):
    made = []

    def make(**kw):
        base = port_block(1)
        f = Fleet(1, base_port=base, speedup=40.0, gcs=None, **kw)
        made.append(f)
        f.start()
        return f, ("127.0.0.1", base)  # the UAV binds its API port; it answers whoever sends

    yield make
    for f in made:
        f.stop()


def _uav_addr(fleet) -> tuple:
    return fleet.vehicles[0].local_address


# --------------------------------------------------------------------------- one datagram, one parse
def test_sitl_answers_a_ping_right_after_a_truncated_datagram(fleet_of):
    fleet, _ = fleet_of()
    uav = _uav_addr(fleet)
    p = MavPeer()
    try:
        answered = 0
        for seq in range(10):
            p.send_raw(TRUNCATED, uav)
            p.send(p.mav.ping_encode(seq, seq, 0, 0), uav)
            if p.recv({"PING"}, 1.0, lambda m, s=seq: m.seq == s and m.target_system == 255) is not None:
                answered += 1
        assert answered == 10
        assert fleet.vehicles[0].rx_bad == 0  # a datagram cut short is no frame at all: nothing else lost
    finally:
        p.close()


def test_relay_decodes_a_frame_right_after_a_truncated_datagram(tmp_path, port_block):
    got = []
    rec = Recorder(tmp_path / "r.mcap")
    relay = Relay(rec, lambda link, m: got.append(m))
    port = port_block(1, host="127.0.0.1")
    relay.add("uav0", port, 1)
    relay.start()
    p = MavPeer(sysid=1, compid=1)
    try:
        for seq in range(10):
            p.send_raw(TRUNCATED, ("127.0.0.1", port))
            p.send(p.mav.ping_encode(seq, seq, 0, 0), ("127.0.0.1", port))
        deadline = time.monotonic() + 5
        while len(got) < 10 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert sorted(m.seq for m in got if m.get_type() == "PING") == list(range(10))
        assert relay.links["uav0"].rejected["malformed"] == 0
    finally:
        p.close()
        relay.stop()
        rec.close()


# --------------------------------------------------------------------------- replay
def test_sitl_refuses_a_captured_signed_arm_resent_from_a_new_port(fleet_of):
    key = signing_key("wire trust")
    fleet, _ = fleet_of(signing_key=key)
    uav = _uav_addr(fleet)
    v = fleet.vehicles[0]
    gcs, attacker = MavPeer(key=key), MavPeer()
    try:
        arm = gcs.pack(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        gcs.send_raw(arm, uav)
        ack = gcs.recv({"COMMAND_ACK"}, 2.0, lambda m: m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        refused = v.rx_rejected_unsigned
        attacker.send_raw(arm, uav)  # the same bytes from a new source port
        assert attacker.recv({"COMMAND_ACK"}, 1.0) is None
        assert v.rx_rejected_unsigned == refused + 1
        assert v.streams.replayed >= 1
        gcs.send_raw(arm, uav)  # and from the original port, too
        assert gcs.recv({"COMMAND_ACK"}, 1.0) is None
        # a fresh signed frame from the new port is a new frame: accepted
        fresh = MavPeer(key=key)
        fresh.send(
            fresh.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0), uav
        )
        assert fresh.recv({"COMMAND_ACK"}, 2.0) is not None
        fresh.close()
    finally:
        gcs.close()
        attacker.close()


def test_a_forged_signature_does_not_move_a_stream_timestamp(fleet_of):
    key = signing_key("wire trust")
    fleet, _ = fleet_of(signing_key=key)
    uav = _uav_addr(fleet)
    gcs, forger = MavPeer(key=key), MavPeer(key=b"\x01" * 32)
    try:
        forger.mav.signing.timestamp += 10**12  # far in the future, wrong key
        forger.send(
            forger.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0), uav
        )
        assert forger.recv({"COMMAND_ACK"}, 0.5) is None
        gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0), uav)
        assert gcs.recv({"COMMAND_ACK"}, 2.0) is not None
    finally:
        gcs.close()
        forger.close()


# --------------------------------------------------------------------------- forged results, signed run
def _flood_results(ports: list[int], stop: threading.Event, sent: list) -> None:
    """Unsigned RESCUE_OFFLOAD_RESULTs claiming to be each UAV's payload: every task a success
    in 0.123 s for 0 Wh."""
    peers = [MavPeer(sysid=u + 1, compid=PAYLOAD_COMPID) for u in range(len(ports))]
    try:
        while not stop.is_set():
            for u, port in enumerate(ports):
                p = peers[u]
                for task in range(1, 6):
                    for slot in range(2):
                        data = p.pack(
                            p.mav.rescue_offload_result_encode(
                                task,
                                slot,
                                mavlink.RESCUE_RESULT_OK,
                                mavlink.RESCUE_TARGET_LOCAL,
                                -1,
                                0,
                                1.0,
                                0.0,
                                0.123,
                                0.0,
                                0.0,
                                0.123,
                                0.0,
                                0.0,
                                0.0,
                                0.0,
                            )
                        )
                        try:
                            p.send_raw(data, ("127.0.0.1", port))
                            sent[0] += 1
                        except OSError:
                            pass
            time.sleep(0.01)
    finally:
        for p in peers:
            p.close()


@pytest.mark.slow
def test_forged_unsigned_results_change_no_figure_of_a_signed_run(tmp_path, port_block):
    base = port_block(above=4, below=10)
    record = tmp_path / "run.mcap"
    stop, sent = threading.Event(), [0]
    flood = threading.Thread(target=_flood_results, args=([base, base + 1], stop, sent), daemon=True)
    flood.start()
    try:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "controller.cli",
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
                str(record),
                "--slots",
                "2",
                "--speedup",
                "100",
                "--signing-key",
                "wire trust",
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=240,
        )
    finally:
        stop.set()
        flood.join(5)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert sent[0] > 1000
    out = json.loads(proc.stdout)
    s = out["summary"]
    for live, model in zip(s["slots"], out["slot_model"], strict=True):
        assert live["areas"] == model["area"] and live["target"] == model["target"]
        np.testing.assert_allclose(live["latency_s"], model["latency_s"], rtol=5e-3)
        np.testing.assert_allclose(live["energy_wh"], model["energy_wh"], rtol=5e-3)
        assert all(v != pytest.approx(0.123) for v in live["latency_s"])
    rejected = s["rejected"]
    print(
        f"forged: {sent[0]} sent, rejected {rejected}, latencies {[r['latency_s'] for r in s['slots']]}, "
        f"model {[m['latency_s'] for m in out['slot_model']]}"
    )
    assert rejected["uav0"]["unsigned or badly signed"] > 100
    assert rejected["uav1"]["unsigned or badly signed"] > 100
    with open(record, "rb") as f:
        reader = make_reader(f)
        events = [m.data.decode(errors="replace") for _, _, m in reader.iter_messages(topics=["/events"])]
    with open(record, "rb") as f:
        summaries = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/controller/summary"])]
    assert any("dropped" in e and "unsigned" in e for e in events)
    assert summaries and summaries[-1]["rejected"]["uav0"]["unsigned or badly signed"] > 100
    # signed the other way too: every frame sent to a UAV (the controller's own, MAVSDK's re-signed) carries
    # a valid, new signature with the key (a parser per link, as each UAV has its own)
    for link in ("uav0", "uav1"):
        check = verifying_parser(signing_key("wire trust"))
        sent = [m for fr in iter_raw(record, "tx") if fr.link == link for m in parse_datagram(check, fr.data)]
        assert sent and [m for m in sent if m.get_type() == "BAD_DATA"] == [], link
        assert {CONTROLLER_SYSID, 245} <= {m.get_srcSystem() for m in sent}, link  # ours and MAVSDK's (245)


# --------------------------------------------------------------------------- anything on the wire, during a run
PX4_STREAM = Path(__file__).parent / "data" / "px4-sih-stream.bin"
"""Six seconds of a PX4 v1.16 SIH instance's API link (instance 8: system 9), as it came: every datagram
as a 2-byte big-endian length and its bytes. Unknown ids (8, 380, 411, 436), uint8 arrays (OPEN_DRONE_ID)."""


def _px4_datagrams() -> list[bytes]:
    data, out, i = PX4_STREAM.read_bytes(), [], 0
    while i < len(data):
        n = int.from_bytes(data[i : i + 2], "big")
        out.append(data[i + 2 : i + 2 + n])
        i += 2 + n
    return out


def _garbage(rng: np.random.Generator, px4: list[bytes]) -> list[bytes]:
    """Datagrams no parser should trust: random bytes, truncated frames, PX4 frames with a flipped CRC or
    payload byte, MAVLink 1 frames of unknown ids, a frame of another dialect's id, empty datagrams."""
    out = [b"", TRUNCATED, b"\xfd", b"\xfe\x05"]
    for _ in range(40):
        out.append(b"GARBAGE!" + rng.bytes(int(rng.integers(1, 300))))
        f = bytearray(px4[int(rng.integers(len(px4)))])
        f[int(rng.integers(10, len(f)))] ^= 0xFF  # a CRC error somewhere in the frame
        out.append(bytes(f))
        out.append(px4[int(rng.integers(len(px4)))][: int(rng.integers(1, 12))])  # cut in its header
        out.append(bytes([0xFE, 4, 0, 7, 1, int(rng.integers(200, 256))]) + rng.bytes(6))  # MAVLink 1, unknown id
        hdr = bytes([0xFD, 3, 0, 0, 0, 9, 1]) + int(rng.integers(50000, 1 << 24)).to_bytes(3, "little")
        out.append(hdr + rng.bytes(5))  # MAVLink 2, an id no dialect here knows
    return out


def _inject(ports: list[int], stop: threading.Event, sent: list, garbage_sent: list) -> None:
    px4 = _px4_datagrams()
    bad = _garbage(np.random.default_rng(12), px4)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        k = 0
        while not stop.is_set():
            for port in ports:
                for data in (px4[k % len(px4)], bad[k % len(bad)]):
                    try:
                        s.sendto(data, ("127.0.0.1", port))
                        sent[0] += 1
                        if data.startswith(b"GARBAGE!"):
                            garbage_sent.append((port, data))
                    except OSError:
                        pass
            k += 1
            if k % 20 == 0:
                time.sleep(0.01)
    finally:
        s.close()


@pytest.mark.slow
def test_a_px4_stream_and_garbage_on_every_controller_port_change_no_decision(tmp_path, port_block):
    """A recorded PX4 stream (a foreign system) and garbage arrive on every socket the controller listens
    on during a whole run: each datagram is recorded raw, foreign frames are counted and not decoded
    into state, no thread dies (the run completes) and the decisions are the slot model's."""
    base = port_block(above=4, below=10)
    record = tmp_path / "run.mcap"
    ports = [base, base + 1, base - 10, base - 9]
    stop, sent, garbage = threading.Event(), [0], []
    flood = threading.Thread(target=_inject, args=(ports, stop, sent, garbage), daemon=True)
    flood.start()
    try:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "controller.cli",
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
                str(record),
                "--slots",
                "2",
                "--speedup",
                "100",
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=240,
        )
    finally:
        stop.set()
        flood.join(5)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    assert sent[0] > 2000
    out = json.loads(proc.stdout)
    s = out["summary"]
    for live, model in zip(s["slots"], out["slot_model"], strict=True):
        assert (live["areas"], live["target"], live["local_share"]) == (
            model["area"],
            model["target"],
            model["local_share"],
        )
        np.testing.assert_allclose(live["latency_s"], model["latency_s"], rtol=5e-3)
    for link in ("uav0", "uav1", "ger-gateway", "airship"):
        assert s["rejected"][link]["not from the link's system"] > 100, s["rejected"]
        assert s["rejected"][link]["malformed"] > 0, s["rejected"]
    recorded = {}
    from mavlink_bridge.replay import iter_raw

    for fr in iter_raw(record, "rx"):
        if fr.data.startswith(b"GARBAGE!"):
            recorded.setdefault(fr.link, set()).add(fr.data)
    assert set(recorded) == {"uav0", "uav1", "ger-gateway", "airship"}
    by_port = {base: "uav0", base + 1: "uav1", base - 10: "ger-gateway", base - 9: "airship"}
    sent_by_link = {}
    for port, data in garbage:
        sent_by_link.setdefault(by_port[port], set()).add(data)
    for link, got in recorded.items():
        assert got <= sent_by_link[link]  # byte for byte as it came


# --------------------------------------------------------------------------- exposure and floods
def _count_datagrams(p: MavPeer, seconds: float) -> int:
    n, deadline = 0, time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            p.sock.recvfrom(65535)
            n += 1
        except socket.timeout:
            pass
    return n


def test_the_sitl_binds_the_loopback_address_by_default(fleet_of):
    fleet, _ = fleet_of()
    assert {n.local_address[0] for n in fleet.nodes} == {"127.0.0.1"}


@pytest.mark.slow
@pytest.mark.parametrize("key", [None, signing_key("wire trust")], ids=["unsigned", "signed"])
def test_one_unsigned_heartbeat_buys_at_most_5_datagrams_in_5_s(fleet_of, key):
    fleet, _ = fleet_of(signing_key=key)
    p = MavPeer()
    try:
        p.send(p.mav.heartbeat_encode(6, 8, 0, 0, 0), _uav_addr(fleet))
        got = _count_datagrams(p, 5.0)
        assert got <= 5 if key is None else got == 0, got
    finally:
        p.close()


CLI = [sys.executable, "-m", "controller.cli"]

FLOOD = r"""
import os, socket, sys, time
from mavlink_bridge.dialect import rescue as mavlink
os.nice(10)  # a flood from the network costs this host the receiving, not the sending: the sender yields the CPU
ports, rate, seconds = [int(x) for x in sys.argv[1].split(",")], float(sys.argv[2]), float(sys.argv[3])
socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(int(sys.argv[4]))]
for s in socks:
    s.bind(("127.0.0.1", 0))
mav = mavlink.MAVLink(None, 250, 190)
reqs = [mav.param_request_list_encode(0, 0).pack(mav),
        mav.command_long_encode(0, 0, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0).pack(mav),
        mav.mission_request_list_encode(0, 0, 0).pack(mav), mav.ping_encode(1, 1, 0, 0).pack(mav)]
n, t0 = 0, time.monotonic()
while time.monotonic() - t0 < seconds:
    for _ in range(100):
        try:
            socks[n % len(socks)].sendto(reqs[n % len(reqs)], ("127.0.0.1", ports[n % len(ports)]))
        except OSError:
            pass
        n += 1
    ahead = n / rate - (time.monotonic() - t0)
    if ahead > 0:
        time.sleep(ahead)
print(n / (time.monotonic() - t0))
"""


SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux: the kernel stamps each datagram on arrival


def _arrival(anc) -> float:
    """The kernel's arrival time (CLOCK_REALTIME seconds) from recvmsg's ancillary data; the
    reading time where the kernel gave none."""
    for level, kind, data in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
            sec, nsec = struct.unpack("qq", data[:16])
            return sec + nsec * 1e-9
    return time.time()


@pytest.mark.slow
@pytest.mark.parametrize("sources", [1, 64])
def test_a_request_flood_over_the_fleet_never_stops_the_heartbeats(sources, tmp_path, port_block):
    """20 000 requests/s (parameter lists, REQUEST_MESSAGE, mission lists, pings) from another
    process (one source port, or 64), spread over every system of a `rescue-ctl sitl` of the
    `default` scenario (UAVs, their payloads, GER gateway, airship) at speed-up 1: every system's
    heartbeat reaches its API link without a gap of 1.5 s (wall, and simulated by the systems'
    time_boot_ms) during the flood and after it, and a ping right after the flood is answered
    within 1 s (no backlog of stale requests).

    The SITL runs in its own process, as users run it, and a heartbeat's time is when the kernel
    put it on the API link's socket (SO_TIMESTAMPNS), not when this process got round to reading
    it: on a loaded machine the reader's own turns at the CPU add gaps of their own (1.4-2.1 s
    read, 1.01-1.03 s arrived, with two CPU hogs beside the test)."""
    import os
    import select

    from mavlink_bridge.contract import AIRSHIP_PORT_OFFSET, GATEWAY_PORT_OFFSET
    from sitl.model.scenario import load

    u = load("default").uav.count
    base = port_block(u, below=10)
    api_ports = [base + i for i in range(u)] + [base + GATEWAY_PORT_OFFSET, base + AIRSHIP_PORT_OFFSET]
    clients = []
    for port in api_ports:
        c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        c.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        c.bind(("127.0.0.1", port))
        c.setblocking(False)
        clients.append(c)
    parsers = [mavlink.MAVLink(None) for _ in clients]
    senders: dict[tuple, tuple] = {}  # a SITL system's socket -> (system, component)
    heard: list[tuple] = []  # (arrival, client, time_boot_ms or None for a HEARTBEAT)

    def listen(seconds: float, until=None) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not (until and until()):
            ready, _, _ = select.select(clients, [], [], 0.05)
            for c in ready:
                while True:
                    try:
                        data, anc, _, addr = c.recvmsg(65535, 256)
                    except BlockingIOError:
                        break
                    t = _arrival(anc)
                    for m in parsers[clients.index(c)].parse_buffer(data) or []:
                        if m.get_type() == "BAD_DATA":
                            continue
                        senders[addr] = (m.get_srcSystem(), m.get_srcComponent())
                        if m.get_type() == "HEARTBEAT":
                            heard.append((t, clients.index(c), None))
                        elif hasattr(m, "time_boot_ms"):
                            heard.append((t, clients.index(c), m.time_boot_ms))

    def everyone() -> bool:
        return len(senders) == 2 * u + 2 and {i for _, i, ms in heard if ms is None} == set(range(len(clients)))

    stats = tmp_path / "stats.json"
    sitl = subprocess.Popen(
        [
            *CLI,
            "sitl",
            "--scenario",
            "default",
            "--speedup",
            "1",
            "--base-port",
            str(base),
            "--gcs",
            "none",
            "--stats",
            str(stats),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        listen(120.0, until=everyone)
        assert everyone(), senders  # every UAV, its payload and both stations heard from
        heard.clear()
        listen(1.5)
        ports = ",".join(str(a[1]) for a in senders)
        flood = subprocess.Popen(
            [sys.executable, "-c", FLOOD, ports, "20000", "8", str(sources)],
            stdout=subprocess.PIPE,
            text=True,
            env={**os.environ},
        )
        listen(8.0)
        rate = float(flood.communicate(timeout=30)[0])
        p = MavPeer()
        try:
            t0 = time.monotonic()
            p.send(p.mav.ping_encode(7, 7, 0, 0), next(a for a, sc in senders.items() if sc == (1, 1)))
            answered = p.recv({"PING"}, 1.0, lambda m: m.seq == 7) is not None
            ping_s = time.monotonic() - t0
        finally:
            p.close()
        listen(4.0)
    finally:
        sitl.terminate()
        err = sitl.communicate(timeout=30)[1]
        for c in clients:
            c.close()
    assert sitl.returncode == 0, err[-2000:]
    served = sum(s["rx_datagrams"] for s in json.loads(stats.read_text()).values())
    beats: dict[int, list] = {i: [] for i in range(len(clients))}  # client -> [(arrival, sim time)]
    sim = 0.0  # the newest time_boot_ms that had arrived: the SITL's one clock
    for t, i, ms in sorted(heard, key=lambda h: h[0]):
        if ms is not None:
            sim = max(sim, ms / 1000)
        else:
            beats[i].append((t, sim))
    worst_wall = worst_sim = 0.0
    for i, b in beats.items():
        assert len(b) >= 8, (i, len(b))
        worst_wall = max(worst_wall, *(y[0] - x[0] for x, y in zip(b, b[1:])))
        worst_sim = max(worst_sim, *(y[1] - x[1] for x, y in zip(b, b[1:])))
    print(
        f"flood {rate:.0f}/s over {len(senders)} systems: served {served}, "
        f"worst heartbeat gap {worst_wall:.2f} s wall, {worst_sim:.2f} s sim; ping after {ping_s:.3f} s"
    )
    # the flood ran well past what the SITL admits from strangers (8 systems x 500/s); a niced sender
    # beside CPU hogs reaches 11 000-16 000 of its 20 000/s
    assert rate > 10_000, rate
    assert worst_wall < 1.5 and worst_sim < 1.5
    assert answered


# --------------------------------------------------------------------------- the relay's peers
def _relay(tmp_path, port: int, key=None):
    got = []
    rec = Recorder(tmp_path / "r.mcap")
    relay = Relay(rec, lambda link, m: got.append(m), key)
    relay.add("uav0", port, 1)
    relay.start()
    return relay, rec, got, ("127.0.0.1", port)


def _wait(pred, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not pred() and time.monotonic() < deadline:
        time.sleep(0.02)
    return pred()


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_a_relay_link_keeps_its_peer_and_moves_only_for_a_signed_frame(tmp_path, signed, port_block):
    key = signing_key("wire trust") if signed else None
    relay, rec, got, addr = _relay(tmp_path, port_block(1, host="127.0.0.1"), key)
    first, other, stranger = (
        MavPeer(sysid=1, compid=1, key=key),
        MavPeer(sysid=1, compid=1, key=key),
        MavPeer(sysid=7, compid=1, key=key),
    )
    link = relay.links["uav0"]
    try:
        first.send(first.mav.ping_encode(1, 1, 0, 0), addr)
        assert _wait(lambda: len(got) == 1) and link.peer == first.address
        stranger.send(stranger.mav.ping_encode(2, 2, 0, 0), addr)  # another system id
        assert _wait(lambda: link.rejected["not from the link's system"] == 1)
        other.send(other.mav.ping_encode(3, 3, 0, 0), addr)  # the same system, a new address
        if signed:  # proven by the key: the peer moves, as an event
            assert _wait(lambda: link.peer == other.address) and link.peer_changes == 1
        else:  # anyone can claim system 1: the first peer stays
            assert _wait(lambda: link.rejected["not from the link's peer"] == 1)
            assert link.peer == first.address
        assert [m.seq for m in got] == ([1, 3] if signed else [1])
        if signed:
            unsigned = MavPeer(sysid=1, compid=1)
            unsigned.send(unsigned.mav.ping_encode(4, 4, 0, 0), addr)
            assert _wait(lambda: link.rejected["unsigned or badly signed"] == 1)
            unsigned.close()
    finally:
        for p in (first, other, stranger):
            p.close()
        relay.stop()
        rec.close()
    with open(tmp_path / "r.mcap", "rb") as f:
        reader = make_reader(f)
        raw = sum(1 for _ in reader.iter_messages(topics=["/mavlink/raw"]))
    assert raw == (4 if signed else 3)  # dropped frames are still recorded


def test_offload_results_count_only_for_the_command_sent(tmp_path, port_block):
    from controller.live.telemetry import Telemetry
    from sitl.model.scenario import load

    rec = Recorder(tmp_path / "t.mcap")
    tel = Telemetry(load("tiny"), rec)
    rejected = []
    tel.on_reject = lambda link, reason: rejected.append(reason)
    relay = Relay(rec, tel.on_message)
    links = [relay.add(f"uav{i}", port_block(1, host="127.0.0.1"), i + 1) for i in range(2)]
    try:
        tel.expect(1, 0, 0)  # task 1 went to uav0 (system 1) in slot 0
        nan = float("nan")

        def result(sysid, task, slot, latency=100.0, e=1.0, compid=PAYLOAD_COMPID):
            mav = mavlink.MAVLink(None, sysid, compid)
            m = mav.rescue_offload_result_encode(
                task, slot, mavlink.RESCUE_RESULT_OK, 0, -1, 0, 1.0, 0.0, latency, 0.0, 0.0, latency, e, e, e, e
            )
            return mavlink.MAVLink(None).parse_buffer(m.pack(mav))[0]

        for sysid, link, kw in (
            (2, links[1], {"task": 1, "slot": 0}),  # another UAV
            (1, links[0], {"task": 1, "slot": 1}),  # another slot
            (1, links[0], {"task": 2, "slot": 0}),  # a task never sent
            (1, links[0], {"task": 1, "slot": 0, "compid": 1}),  # not the payload
            (1, links[0], {"task": 1, "slot": 0, "latency": nan}),
            (1, links[0], {"task": 1, "slot": 0, "latency": -1.0}),
            (1, links[0], {"task": 1, "slot": 0, "e": float("inf")}),
        ):
            tel.on_message(link, result(sysid, **kw))
        assert tel.results == {} and len(rejected) == 7
        tel.on_message(links[0], result(1, 1, 0))
        assert list(tel.results) == [1] and tel.results[1].latency == 100.0
    finally:
        relay.stop()
        rec.close()


@pytest.mark.slow
def test_the_sitl_childs_output_is_read_as_it_comes():
    """`run --sitl` reads its SITL child's pipes while it runs: a child writing far more than a
    pipe holds (64 KiB) to stderr and stdout still finishes, and the end of its stderr is kept
    for the error message."""
    from controller.live.runner import _drain

    child = (
        "import sys\nfor i in range(20000):\n    print('log line', i, file=sys.stderr)\n"
        "    print('out', i)\nprint('the last word', file=sys.stderr)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    output = _drain(proc)
    assert proc.wait(timeout=60) == 0
    assert output().rstrip().endswith("the last word")
