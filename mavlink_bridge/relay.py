"""The controller's side of every MAVLink link: a recording UDP relay.

    system (SITL) ──udp──▶ relay socket (the port the system sends to) ──▶ MAVSDK (private port)
                             │   ▲                                       (standard services)
                             │   └── dialect frames from the controller (pymavlink)
                             └──▶ every datagram, both ways, to the recorder

The relay owns the sockets the systems send to, so every byte of every link is recorded
raw (DESIGN.md, recording contract); it decodes what it receives with the `rescue` dialect
and hands each message to a callback. With a signing key it signs the controller's frames and
re-signs MAVSDK's on their way out.

What the controller acts on (the callback, MAVSDK and the link's liveness, `last_rx`) is only what
the relay trusts: frames from the link's system, from one of the components the controller expects
on that link (`Link.components`: the autopilot, and on a UAV link its rescue payload), from the peer
of their component, and, with a signing key, signed with it and new (replay protection per link id,
system and component). A system's components may sit on different sockets (the autopilot, PX4 or
builtin, and the rescue payload beside it): each component's peer is the address of its first such
frame; with a key, a signed frame from a new address moves that peer (an event in the recording),
without one the peer stays. A frame of one component from the peer address of another component of
the same system was routed through that one (PX4 forwards what it hears on its other links): it is
a copy, neither a second sender nor a sign of life, and is dropped and counted (`forwarded`).
MAVSDK sees the autopilot component's frames only, and its frames go to the autopilot's peer; the
controller's own frames go to the peer of the component they are addressed to. Everything else is
still recorded raw, then dropped and counted per link and reason (`rejected`), with a rate-limited
warning in the recording's /events.
"""

from __future__ import annotations

import collections
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

from .contract import AUTOPILOT_COMPID, CONTROLLER_COMPID, CONTROLLER_SYSID
from .dialect import rescue as mavlink
from .signing import SignedStreams, enable_signing, parse_datagram, verifying_parser

WARN_EVERY_S = 5.0  # wall: at most one warning per link and reason this often


class RelayError(RuntimeError):
    """A link could not be opened (its port is taken)."""


@dataclass
class Link:
    name: str
    sock: socket.socket
    sysid: int
    peers: dict = field(default_factory=dict)  # component id -> its address, fixed by its first trusted frame
    mavsdk: Optional[socket.socket] = None  # our socket facing MAVSDK, for UAV links
    mavsdk_addr: Optional[tuple] = None
    mavsdk_port: int = 0
    last_rx: float = 0.0
    rx_frames: int = 0
    tx_frames: int = 0
    parser: object = None
    encoder: object = None
    rejected: collections.Counter = field(default_factory=collections.Counter)  # reason -> frames
    peer_changes: int = 0
    others: set = field(default_factory=set)  # other addresses that sent well-formed frames of this system
    components: frozenset = frozenset({AUTOPILOT_COMPID})  # the component ids the controller expects here
    forwarded: int = 0  # frames of one component routed through another one's address (dropped)

    @property
    def peer(self) -> Optional[tuple]:
        """The autopilot's address (or the first component heard from, for a system without one)."""
        return self.peers.get(AUTOPILOT_COMPID) or next(iter(self.peers.values()), None)

    def peer_of(self, compid: int) -> Optional[tuple]:
        """Where a frame addressed to component `compid` goes (0: the autopilot's address)."""
        return self.peers.get(compid) or self.peer


class Relay:
    """The controller's side of every link: owns the sockets, records, decodes, forwards."""

    def __init__(self, recorder, on_message: Callable[[Link, object], None], signing_key: Optional[bytes] = None):
        self.recorder = recorder
        self.signing_key = signing_key
        self._signers: dict[tuple, object] = {}
        self._mavsdk_parser = mavlink.MAVLink(None)  # re-signing reads MAVSDK's frames
        self._mavsdk_parser.robust_parsing = True
        self.on_message = on_message
        self.links: dict[str, Link] = {}
        self._by_sock: dict[socket.socket, tuple[Link, str]] = {}
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.forward_to_vehicles = True
        self._send_lock = threading.Lock()
        self.streams = SignedStreams()  # replay protection over every link
        self._warned: dict[tuple, float] = {}
        self.rejected: dict[str, collections.Counter] = {}
        """Frames dropped per link name and reason; the relay keeps counting until it stops."""

    def add(
        self,
        name: str,
        port: int,
        sysid: int,
        *,
        mavsdk: bool = False,
        host: str = "127.0.0.1",
        components: tuple = (AUTOPILOT_COMPID,),
    ) -> Link:
        """Listen on `host`:`port` for system `sysid`, trusting its `components` only."""
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        try:
            s.bind((host, port))
        except OSError as exc:
            s.close()
            raise RelayError(
                f"cannot listen on udp {host}:{port} for {name} ({exc.strerror}); "
                "is another controller or ground station using it?"
            ) from None
        s.setblocking(False)
        parser = verifying_parser(
            self.signing_key, self.streams, srcSystem=CONTROLLER_SYSID, srcComponent=CONTROLLER_COMPID
        )
        link = Link(
            name,
            s,
            sysid,
            parser=parser,
            encoder=mavlink.MAVLink(None, CONTROLLER_SYSID, CONTROLLER_COMPID),
            components=frozenset(components),
        )
        if self.signing_key is not None:
            enable_signing(link.encoder, self.signing_key, sign_outgoing=True)
        self._by_sock[s] = (link, "system")
        if mavsdk:
            m = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            m.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
            m.bind(("127.0.0.1", 0))
            m.setblocking(False)
            link.mavsdk = m
            self._by_sock[m] = (link, "mavsdk")
        self.links[name] = link
        self.rejected[name] = link.rejected
        return link

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="relay", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        for s in list(self._by_sock):
            try:
                s.close()
            except OSError:
                pass

    def send(self, link: Link, msg) -> bool:
        """Send a dialect message to the link's system (recorded as tx)."""
        peer = link.peer_of(getattr(msg, "target_component", 0) or 0)
        if peer is None:
            return False
        with self._send_lock:
            data = msg.pack(link.encoder)
        return self._to_system(link, data, peer)

    def _to_system(self, link: Link, data: bytes, peer: Optional[tuple] = None) -> bool:
        try:
            link.sock.sendto(data, peer or link.peer)
        except OSError:
            return False
        self.recorder.raw(link.name, "tx", data)
        link.tx_frames += _frame_count(data)
        return True

    def _signed(self, data: bytes) -> list[bytes]:
        """MAVSDK's frames as they go out: unchanged, or re-signed frame by frame when signing is on
        (same source system and component, MAVLink 2 signature with our key)."""
        if self.signing_key is None:
            return [data]
        out = []
        for m in self._mavsdk_parser.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                continue
            key = (m.get_srcSystem(), m.get_srcComponent())
            signer = self._signers.get(key)
            if signer is None:
                signer = self._signers[key] = mavlink.MAVLink(None, *key)
                enable_signing(signer, self.signing_key, sign_outgoing=True)
            out.append(m.pack(signer))
        return out

    def drain(self, quiet_s: float = 0.3, limit_s: float = 3.0) -> None:
        """Wait until no datagram arrived for quiet_s (the systems have stopped sending)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < limit_s:
            last = max((l.last_rx for l in self.links.values()), default=0.0)
            if time.monotonic() - last > quiet_s:
                return
            time.sleep(0.05)

    def _loop(self) -> None:
        while not self._stop.is_set():
            socks = list(self._by_sock)
            try:
                ready, _, _ = select.select(socks, [], [], 0.05)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                continue
            for s in ready:
                link, side = self._by_sock[s]
                for _ in range(256):
                    try:
                        data, addr = s.recvfrom(65535)
                    except (BlockingIOError, InterruptedError, OSError):
                        break
                    if side == "mavsdk":  # MAVSDK → the system
                        if addr != ("127.0.0.1", link.mavsdk_port):
                            continue  # only MAVSDK itself: we would sign anything else's frames
                        link.mavsdk_addr = addr
                        if self.forward_to_vehicles and link.peer is not None:
                            for out in self._signed(data):
                                self._to_system(link, out)
                        continue
                    self._from_system(link, data, addr)

    def reject(self, link: Link, reason: str, n: int = 1) -> None:
        """Count `n` frames of `link` dropped for `reason`; warn in the recording at most every WARN_EVERY_S."""
        link.rejected[reason] += n
        now = time.monotonic()
        key = (link.name, reason)
        if now - self._warned.get(key, -WARN_EVERY_S) >= WARN_EVERY_S:
            self._warned[key] = now
            self.recorder.log(
                "warning", f"{link.name}: dropped {link.rejected[reason]} frame(s) so far: {reason}", name="relay"
            )

    def _from_system(self, link: Link, data: bytes, addr) -> None:
        """One datagram on a system's socket: record it raw, keep the frames we trust (see the module
        docstring), hand those to MAVSDK and to the callback."""
        self.recorder.raw(link.name, "rx", data)
        trusted = []
        for m in parse_datagram(link.parser, data):
            if m.get_type() == "BAD_DATA":
                reason = getattr(m, "reason", "")
                self.reject(link, "unsigned or badly signed" if "signature" in reason else "malformed")
                continue
            if m.get_srcSystem() != link.sysid:
                self.reject(link, "not from the link's system")
                continue
            comp = m.get_srcComponent()
            if comp not in link.components:
                self.reject(link, "not from a component the controller expects")
                continue
            peer = link.peers.get(comp)
            if peer is not None and addr != peer and any(a == addr for c, a in link.peers.items() if c != comp):
                link.forwarded += 1  # routed by another component of this system: a copy
                continue
            if peer is None:
                link.peers[comp] = addr
                self.recorder.log("info", f"{link.name}: component {comp} at {addr[0]}:{addr[1]}", name="relay")
            elif addr != peer:
                if self.signing_key is None:  # anyone can claim a system id: the first peer stays
                    self.reject(link, "not from the link's peer")
                    if len(link.others) < 4:
                        link.others.add(addr)
                    continue
                link.peer_changes += 1
                self.recorder.log(
                    "warning",
                    f"{link.name}: component {comp} moved from {peer[0]}:{peer[1]} to "
                    f"{addr[0]}:{addr[1]} (signed frame)",
                    name="relay",
                )
                link.peers[comp] = addr
            trusted.append(m)
        if not trusted:
            return
        link.last_rx = time.monotonic()  # only the expected components, from their peers, keep it alive
        to_mavsdk = [m for m in trusted if m.get_srcComponent() == AUTOPILOT_COMPID]
        if link.mavsdk is not None and link.mavsdk_port and to_mavsdk:
            try:
                link.mavsdk.sendto(b"".join(bytes(m.get_msgbuf()) for m in to_mavsdk), ("127.0.0.1", link.mavsdk_port))
            except OSError:
                pass
        for m in trusted:
            link.rx_frames += 1
            try:
                self.on_message(link, m)
            except Exception as exc:  # a frame the controller cannot use must not stop the relay
                self.reject(link, f"not decodable into state ({type(exc).__name__})")


def _frame_count(data: bytes) -> int:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    try:
        return sum(1 for m in (p.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")
    except Exception:
        return 0
