"""The MAVLink 2 system base of the SITL: one UDP socket, one I/O thread, streams.

Every simulated system (UAV, GER gateway, airship) is a `MavNode`: it binds a
UDP socket, sends its streams to its configured targets (API link, GCS) and to
every peer that sent it a valid frame in the last few seconds, and dispatches
incoming messages by type to `HANDLERS`. Protocol I/O runs on wall-clock time
in the node's own thread, so physics never stalls it (DESIGN.md, MAVLink
contract). Frames are built and parsed with the generated `rescue` dialect,
which includes MAVLink's common set.
"""

from __future__ import annotations

import collections
import logging
import select
import socket
import threading
import time
from typing import Callable, Optional

from mavlink_bridge.dialect import rescue as mavlink
from mavlink_bridge.contract import AUTOPILOT_COMPID
from mavlink_bridge.signing import UNSIGNED_READ_ONLY, enable_signing

log = logging.getLogger(__name__)

COMP_ID = AUTOPILOT_COMPID  # 1
PEER_TIMEOUT_S = 5.0  # wall: stop streaming to a peer silent this long
MAX_PEERS = 32


class MavNode:
    """A MAVLink system on one UDP socket. Subclasses set `NAME`, `HANDLERS`,
    `DEFAULT_STREAMS` (msg id → Hz) and `_make_builders()` (msg id → builder)."""

    NAME = "node"
    HANDLERS: dict[str, Callable] = {}
    DEFAULT_STREAMS: dict[int, float] = {}

    def __init__(self, sysid: int, *, clock, targets: list, bind_host: str = "0.0.0.0",
                 local_port: int = 0, signing_key: Optional[bytes] = None):
        if not 1 <= sysid <= 254:
            raise ValueError(f"sysid must be in 1..254, got {sysid}")
        self.sysid = sysid
        self.clock = clock
        self.targets = [a for a in targets if a is not None]
        self._bind = (bind_host, local_port)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.sock: Optional[socket.socket] = None
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=COMP_ID)
        self.signing_key = signing_key
        if signing_key is not None:  # everything we send is signed; unsigned commands are refused
            enable_signing(self._mav, signing_key, sign_outgoing=True)
        self.rx_rejected_unsigned = 0
        self._parsers: dict[tuple, mavlink.MAVLink] = {}
        # Link statistics: datagrams received, frames decoded, bytes that did not parse,
        # and frames per peer address in each direction (for recording checks).
        self.rx_datagrams = 0
        self.rx_messages = 0
        self.rx_bad = 0
        self.rx_frames: collections.Counter = collections.Counter()
        self.tx_frames: collections.Counter = collections.Counter()
        self.silent = False
        """Fault injection: a silent node neither sends nor answers (a lost vehicle)."""
        self._silence_pending = False
        self._peers: dict[tuple, float] = {}
        self._events: collections.deque = collections.deque()  # (msg, addr or None) from other threads
        self._streams: dict[int, list] = {}  # msg id -> [interval_s, next_due]
        for mid, hz in self.DEFAULT_STREAMS.items():
            self._set_stream(mid, 1.0 / hz)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        if self._thread is not None:
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)  # bursts wait while the I/O thread is busy
        s.bind(self._bind)
        s.setblocking(False)
        self.sock = s
        self._stop.clear()
        self._thread = threading.Thread(target=self._io_loop, name=f"sitl-{self.NAME}{self.sysid}-io",
                                        daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        if self.sock is not None:
            try:
                self.sock.close()
            except OSError:
                pass
            self.sock = None

    @property
    def local_address(self) -> Optional[tuple]:
        return self.sock.getsockname() if self.sock is not None else None

    def _time_boot_ms(self) -> int:
        return int(self.clock.time * 1000) & 0xFFFFFFFF

    def link_stats(self) -> dict:
        return {"rx_datagrams": self.rx_datagrams, "rx_messages": self.rx_messages, "rx_bad": self.rx_bad,
                "rx_rejected_unsigned": self.rx_rejected_unsigned,
                "rx_frames": {f"{a[0]}:{a[1]}": n for a, n in self.rx_frames.items()},
                "tx_frames": {f"{a[0]}:{a[1]}": n for a, n in self.tx_frames.items()}}

    # ------------------------------------------------------------------ I/O thread
    def _queue(self, msg, addr=None) -> None:
        """From any thread: have the I/O thread send msg (to addr, or to all)."""
        self._events.append((msg, addr))

    def _io_loop(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            due = min((s[1] for s in self._streams.values() if s[0] > 0), default=now + 0.05)
            timeout = max(0.0, min(due - now, 0.02))
            sock = self.sock
            if sock is None:
                break
            try:
                r, _, _ = select.select([sock], [], [], timeout)
            except (OSError, ValueError):
                break
            if r:
                for _ in range(512):
                    try:
                        data, addr = sock.recvfrom(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:  # e.g. ICMP port unreachable surfaced on Linux
                        break
                    if not self.silent:
                        self._on_datagram(data, addr)
            try:
                self._drain_events()
                if self._silence_pending:  # what was queued before the fault still went out
                    self.silent, self._silence_pending = True, False
                self._send_streams(time.monotonic())
                self._tick(time.monotonic())
            except Exception:  # never let a bug kill the link
                log.exception("%s%d: I/O step failed", self.NAME, self.sysid)

    def go_silent(self) -> None:
        """Stop answering after the frames already queued have been sent (fault injection)."""
        self._silence_pending = True

    def _tick(self, now: float) -> None:
        """Per-iteration work of the I/O thread (timeouts); override."""

    def _on_datagram(self, data: bytes, addr) -> None:
        self.rx_datagrams += 1
        parser = self._parsers.get(addr)
        if parser is None:
            if len(self._parsers) >= MAX_PEERS * 2:
                self._parsers.pop(next(iter(self._parsers)))
            parser = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=COMP_ID)
            parser.robust_parsing = True
            if self.signing_key is not None:
                enable_signing(parser, self.signing_key, sign_outgoing=False,
                               allow_unsigned=lambda _mav, msg_id: msg_id in UNSIGNED_READ_ONLY)
            self._parsers[addr] = parser
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:
            self._parsers.pop(addr, None)  # start clean on the next datagram
            self.rx_bad += 1
            return
        for msg in msgs:
            try:
                if msg.get_type() == "BAD_DATA":
                    if "signature" in getattr(msg, "reason", ""):
                        self.rx_rejected_unsigned += 1  # unsigned or wrongly signed: refused
                    else:
                        self.rx_bad += 1
                    continue
                self.rx_messages += 1
                self.rx_frames[addr] += 1
                if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == COMP_ID:
                    continue  # our own frame looped back
                self._note_peer(addr)
                self._handle(msg, addr)
            except Exception:
                log.debug("%s%d: dropped %r from %s", self.NAME, self.sysid, msg, addr, exc_info=True)

    def _note_peer(self, addr) -> None:
        if addr not in self._peers and len(self._peers) >= MAX_PEERS:
            oldest = min(self._peers, key=self._peers.get)
            self._peers.pop(oldest)
        self._peers[addr] = time.monotonic()

    def _destinations(self) -> list:
        now = time.monotonic()
        out = list(self.targets)
        for a, t in list(self._peers.items()):
            if now - t > PEER_TIMEOUT_S:
                self._peers.pop(a, None)
            elif a not in out:
                out.append(a)
        return out

    def _send(self, msg, addr=None) -> None:
        """Pack and send one message to addr, or to every destination."""
        sock = self.sock
        if sock is None or self.silent:
            return
        buf = msg.pack(self._mav)
        for a in [addr] if addr is not None else self._destinations():
            try:
                sock.sendto(buf, a)
                self.tx_frames[a] += 1
            except OSError:
                pass

    def _drain_events(self) -> None:
        while self._events:
            msg, addr = self._events.popleft()
            self._send(msg, addr)

    def _set_stream(self, msg_id: int, interval_s: float) -> None:
        self._streams[msg_id] = [interval_s, time.monotonic()]

    def _urgent_streams(self, now: float) -> None:
        """Mark streams due at once after a state change; override."""

    def _send_streams(self, now: float) -> None:
        self._urgent_streams(now)
        for mid, s in self._streams.items():
            interval, due = s
            if interval <= 0 or now < due:
                continue
            s[1] = due + interval if now - due < interval else now + interval
            for msg in self._build_all(mid):
                self._send(msg)

    # ------------------------------------------------------------------ message builders
    def _build(self, mid: int):
        b = self._builders().get(mid)
        if b is None:
            return None
        with self._lock:
            return b()

    def _build_all(self, mid: int) -> list:
        """The messages a stream sends when due: one, or several for a list (a builder may return a list)."""
        m = self._build(mid)
        if m is None:
            return []
        return m if isinstance(m, list) else [m]

    def _builders(self) -> dict[int, Callable]:
        b = self.__dict__.get("_builder_table")
        if b is None:
            b = self._builder_table = self._make_builders()
        return b

    def _make_builders(self) -> dict[int, Callable]:
        return {}

    # ------------------------------------------------------------------ input dispatch
    def _handle(self, msg, addr) -> None:
        t = msg.get_type()
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        if t == "PING":
            if msg.target_system == 0 and msg.target_component == 0:
                self._send(self._mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                 msg.get_srcComponent()), addr)
            return
        if ts is not None and ts not in (0, self.sysid):
            return
        if tc is not None and tc not in (0, COMP_ID):
            return
        h = self.HANDLERS.get(t)
        if h is not None:
            h(self, msg, addr)
