"""The link of every simulated MAVLink system: one UDP socket, peers, signing, one I/O thread, dispatch.

Every simulated system (UAV, GER gateway, airship) is a `MavNode`: it binds a
UDP socket (127.0.0.1 unless told otherwise), sends to its configured targets
(API link, GCS) and to every peer that sent it a valid frame in the last few
seconds, and dispatches incoming
messages by type to the handlers its services registered with `on()`. The
services (streams, commands, missions, parameters) add themselves with
`add_service()`; the I/O thread polls them. Protocol I/O runs on wall-clock
time in the node's own thread, so physics never stalls it (DESIGN.md, MAVLink
contract). Frames are built and parsed with the generated `rescue` dialect,
which includes MAVLink's common set.

What a stranger can make a system send is bounded. With a signing key only a signed frame makes
its sender a peer (an unsigned read-only request is still answered, once, to its address).
Without one, a peer earns PEER_CREDIT_PER_FRAME streamed datagrams per frame it sends (up to
PEER_CREDIT_MAX): one forged heartbeat buys at most that many datagrams back, while configured
targets and signed peers get every stream. A stranger (neither a configured target nor a
signed peer) is served at most REQUEST_RATE datagrams/s, and all strangers together at most
STRANGERS_RATE, counting both the datagrams read from a stranger and those its requests make
the system send back (a parameter list costs a token per parameter): the rest is dropped
unread, so the I/O thread stays ahead of a flood. Each pass of the I/O thread handles incoming
datagrams for at most RX_BUDGET_S before the streams are served, so a flood of requests delays
and drops replies (the receive buffer is small enough to shed it), never the heartbeat.
"""

from __future__ import annotations

import collections
import logging
import math
import select
import socket
import struct
import threading
import time
from typing import Callable, Optional

from mavlink_bridge.contract import AUTOPILOT_COMPID
from mavlink_bridge.dialect import rescue as mavlink
from mavlink_bridge.signing import UNSIGNED_READ_ONLY, SignedStreams, enable_signing, parse_datagram, verifying_parser

log = logging.getLogger(__name__)

PEER_TIMEOUT_S = 5.0  # wall: stop streaming to a peer silent this long
MAX_PEERS = 32
PEER_CREDIT_PER_FRAME = 5  # streamed datagrams an unauthenticated peer earns per frame it sends
PEER_CREDIT_MAX = 50
REQUEST_RATE = (200.0, 400.0)  # datagrams/s and burst served to one stranger's address
STRANGERS_RATE = (500.0, 1000.0)  # datagrams/s and burst served to all strangers together
RX_BUDGET_S = 0.005  # wall: receive work per I/O pass before the streams are served
RCVBUF_BYTES = 1 << 20  # a backlog of about a thousand datagrams; a flood beyond it is shed
FAULT_LOG_EVERY_S = 10.0  # wall: at most one log line per kind of fault this often
MAX_COUNTED_ADDRESSES = 256  # per-address frame counters kept (the most recent)

_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}
_FLOAT_MAX = 3.4028234663852886e38


class MavNode:
    """A MAVLink system on one UDP socket. Subclasses set `NAME`; services register handlers
    (`on`) and are polled by the I/O thread (`add_service`)."""

    NAME = "node"

    def __init__(
        self,
        sysid: int,
        *,
        clock,
        targets: list,
        bind_host: str = "127.0.0.1",
        local_port: int = 0,
        signing_key: Optional[bytes] = None,
        compid: int = AUTOPILOT_COMPID,
    ):
        if not 1 <= sysid <= 254:
            raise ValueError(f"sysid must be in 1..254, got {sysid}")
        self.sysid = sysid
        self.compid = compid
        self.clock = clock
        self.targets = [a for a in targets if a is not None]
        self._bind = (bind_host, local_port)
        self.lock = threading.RLock()
        """Guards the system's state between its I/O thread and the physics thread."""
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.sock: Optional[socket.socket] = None
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.signing_key = signing_key
        if signing_key is not None:  # everything we send is signed; unsigned commands are refused
            enable_signing(self.mav, signing_key, sign_outgoing=True)
        self.rx_rejected_unsigned = 0
        # One parser for every source, started clean per datagram, and one replay table per
        # (link id, system, component): a captured signed frame is refused from any new address.
        self.streams = SignedStreams()
        self._parser = verifying_parser(
            signing_key, self.streams, srcSystem=sysid, srcComponent=compid, allow_unsigned=UNSIGNED_READ_ONLY
        )
        # Link statistics: datagrams received, frames decoded, bytes that did not parse,
        # and frames per peer address in each direction (for recording checks).
        self.rx_datagrams = 0
        self.rx_messages = 0
        self.rx_bad = 0
        self.tx_datagrams = 0
        self.rx_frames: collections.Counter = collections.Counter()
        self.tx_frames: collections.Counter = collections.Counter()
        self.faults: collections.Counter = collections.Counter()
        """Failures survived, by kind (a handler or builder that raised, a field clamped to pack)."""
        self._fault_logged: dict[str, float] = {}
        self.silent = False
        """Fault injection: a silent node neither sends nor answers (a lost vehicle)."""
        self._silence_pending = False
        self._peers: dict[tuple, float] = {}
        self._credit: dict[tuple, Optional[int]] = {}  # peer -> datagrams it may still be streamed (None: all)
        self._buckets: dict = {}  # address (or None: all strangers) -> [tokens, last refill]
        self.rx_shed = 0
        """Datagrams from strangers dropped unread, over REQUEST_RATE (see the module docstring)."""
        self._events: collections.deque = collections.deque()  # (msg, addr or None) from other threads
        self.handlers: dict[str, Callable] = {}  # message type -> handler(msg, addr)
        self._services: list = []
        self.rx_faults = self.tx_faults = None
        """`sitl.services.faults.LinkFaults` per direction when a bad radio is injected, else None."""

    def set_link_faults(self, spec) -> None:
        """Inject datagram loss, duplication and reordering (`sitl.services.faults`) in both directions."""
        from .faults import LinkFaults

        if spec is not None and spec.active:
            self.rx_faults = LinkFaults(spec, self.sysid, "rx")
            self.tx_faults = LinkFaults(spec, self.sysid, "tx")

    # ------------------------------------------------------------------ composition
    def on(self, msg_type: str, handler: Callable) -> None:
        """Dispatch incoming `msg_type` messages addressed to this system to handler(msg, addr)."""
        self.handlers[msg_type] = handler

    def add_service(self, service) -> None:
        """Poll `service` from the I/O thread: `next_due()` (monotonic time or None), `poll(now)`."""
        self._services.append(service)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        if self._thread is not None:
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)  # bursts wait while the I/O thread is busy
        s.bind(self._bind)
        s.setblocking(False)
        self.sock = s
        self._stop.clear()
        self._thread = threading.Thread(target=self._io_loop, name=f"sitl-{self.NAME}{self.sysid}-io", daemon=True)
        self._thread.start()

    def request_stop(self) -> None:
        """Tell the I/O thread to end, without waiting for it (`stop` joins it)."""
        self._stop.set()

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

    def time_boot_ms(self) -> int:
        return int(self.clock.time * 1000) & 0xFFFFFFFF

    def link_stats(self) -> dict:
        injected = {d: f.stats() for d, f in (("rx", self.rx_faults), ("tx", self.tx_faults)) if f is not None}
        return {
            "rx_datagrams": self.rx_datagrams,
            "rx_messages": self.rx_messages,
            "rx_bad": self.rx_bad,
            "rx_rejected_unsigned": self.rx_rejected_unsigned,
            "rx_shed": self.rx_shed,
            "faults": dict(self.faults),
            **({"injected": injected} if injected else {}),
            "rx_frames": {f"{a[0]}:{a[1]}": n for a, n in self.rx_frames.items()},
            "tx_frames": {f"{a[0]}:{a[1]}": n for a, n in self.tx_frames.items()},
        }

    # ------------------------------------------------------------------ I/O thread
    def queue(self, msg, addr=None) -> None:
        """From any thread: have the I/O thread send msg (to addr, or to all)."""
        self._events.append((msg, addr))

    def post(self, msg, addr=None) -> None:
        """Send msg now from the I/O thread (or a node without one), through the queue from any other."""
        if self._thread is None or threading.current_thread() is self._thread:
            self.send(msg, addr)
        else:
            self.queue(msg, addr)

    def _next_due(self, now: float) -> float:
        dues = [d for d in (s.next_due() for s in self._services) if d is not None]
        return min(dues, default=now + 0.05)

    def _io_loop(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = max(0.0, min(self._next_due(now) - now, 0.02))
            sock = self.sock
            if sock is None:
                break
            try:
                r, _, _ = select.select([sock], [], [], timeout)
            except (OSError, ValueError):
                break
            if r:
                budget_end = time.monotonic() + RX_BUDGET_S
                while (t := time.monotonic()) < budget_end:
                    try:
                        data, addr = sock.recvfrom(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:  # e.g. ICMP port unreachable surfaced on Linux
                        break
                    if self.silent:
                        continue
                    if self._admit(addr, t):
                        sent = self.tx_datagrams
                        for data, addr in self.rx_faults.apply((data, addr)) if self.rx_faults else [(data, addr)]:
                            self.on_datagram(data, addr)
                        self._charge(addr, self.tx_datagrams - sent - 1)
                    else:
                        self.rx_shed += 1
            try:
                if self.rx_faults is not None:
                    for data, addr in self.rx_faults.due():
                        self.on_datagram(data, addr)
                    for buf, a in self.tx_faults.due():
                        self._sendto(buf, a)
                self._drain_events()
                if self._silence_pending:  # what was queued before the fault still went out
                    self.silent, self._silence_pending = True, False
                for service in self._services:
                    service.poll(time.monotonic())
            except Exception as exc:  # never let a bug kill the link
                self.fault("I/O step", exc)

    def fault(self, kind: str, exc: Optional[BaseException] = None) -> None:
        """Count a survived failure of `kind`; one log line per kind every FAULT_LOG_EVERY_S, no
        traceback (a hostile peer can provoke one per frame)."""
        self.faults[kind] += 1
        now = time.monotonic()
        if now - self._fault_logged.get(kind, -FAULT_LOG_EVERY_S) >= FAULT_LOG_EVERY_S:
            self._fault_logged[kind] = now
            log.warning(
                "%s%d: %s failed %d time(s) so far%s",
                self.NAME,
                self.sysid,
                kind,
                self.faults[kind],
                f" (last: {type(exc).__name__}: {exc})" if exc is not None else "",
            )

    def _trusted(self, addr) -> bool:
        """A configured target or a signed peer: never rate-limited."""
        return addr in self.targets or (addr in self._credit and self._credit[addr] is None)

    def _admit(self, addr, now: float) -> bool:
        """Whether to read a datagram from `addr`: always from a target or a signed peer, from a
        stranger within its own and all strangers' token buckets."""
        if self._trusted(addr):
            return True
        if addr not in self._buckets and len(self._buckets) > MAX_COUNTED_ADDRESSES:
            self._buckets.pop(next(k for k in self._buckets if k is not None))
        return _take(self._buckets, addr, REQUEST_RATE, now) and _take(self._buckets, None, STRANGERS_RATE, now)

    def _charge(self, addr, replies: int) -> None:
        """Charge a stranger's buckets for the datagrams its request made this system send beyond
        the one token it paid to be read (a parameter list is one token per parameter); the
        buckets may go into debt, which refuses its next requests until refilled."""
        if replies <= 0 or self._trusted(addr):
            return
        for key in (addr, None):
            b = self._buckets.get(key)
            if b is not None:
                b[0] -= replies

    def go_silent(self) -> None:
        """Stop answering after the frames already queued have been sent (fault injection)."""
        self._silence_pending = True

    @property
    def answering(self) -> bool:
        """Neither silent nor about to be (fault injection)."""
        return not (self.silent or self._silence_pending)

    def on_datagram(self, data: bytes, addr) -> None:
        """The whole receive path of one datagram: per-peer parser, statistics, dispatch."""
        self.rx_datagrams += 1
        msgs = parse_datagram(self._parser, data)
        for msg in msgs:
            try:
                if msg.get_type() == "BAD_DATA":
                    if "signature" in getattr(msg, "reason", ""):
                        self.rx_rejected_unsigned += 1  # unsigned or wrongly signed: refused
                    else:
                        self.rx_bad += 1
                    continue
                self.rx_messages += 1
                _count(self.rx_frames, addr)
                if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
                    continue  # our own frame looped back
                if self.signing_key is None or msg.get_signed():
                    self._note_peer(addr, authenticated=msg.get_signed())
                self._handle(msg, addr)
            except Exception as exc:
                self.fault(f"handling {msg.get_type()}", exc)

    def _note_peer(self, addr, authenticated: bool) -> None:
        if addr not in self._peers and len(self._peers) >= MAX_PEERS:
            oldest = min(self._peers, key=self._peers.get)
            self._peers.pop(oldest)
            self._credit.pop(oldest, None)
        self._peers[addr] = time.monotonic()
        credit = self._credit.get(addr, 0)
        if authenticated:
            self._credit[addr] = None
        elif credit is not None:
            self._credit[addr] = min(credit + PEER_CREDIT_PER_FRAME, PEER_CREDIT_MAX)

    def destinations(self) -> list:
        """The configured targets and every peer heard from in the last PEER_TIMEOUT_S that may
        still be streamed to (see the module docstring)."""
        now = time.monotonic()
        out = list(self.targets)
        for a, t in list(self._peers.items()):
            if now - t > PEER_TIMEOUT_S:
                self._peers.pop(a, None)
                self._credit.pop(a, None)
            elif a not in out and self._credit.get(a, 0) != 0:
                out.append(a)
        return out

    def send(self, msg, addr=None) -> None:
        """Pack and send one message to addr, or to every destination."""
        sock = self.sock
        if sock is None or self.silent:
            return
        try:
            buf = msg.pack(self.mav)
        except (struct.error, OverflowError, ValueError, TypeError):
            # a field outside its wire type: sent clamped into it, as a C autopilot's casts would
            self.fault(f"packing {msg.get_type()} (clamped)")
            clamp_fields(msg)
            try:
                buf = msg.pack(self.mav)
            except Exception as exc:
                self.fault(f"packing {msg.get_type()}", exc)
                return
        for a in [addr] if addr is not None else self.destinations():
            if addr is None and a not in self.targets:
                credit = self._credit.get(a)
                if credit is not None:
                    self._credit[a] = credit - 1
            if self.tx_faults is None:
                self._sendto(buf, a)
            else:
                for buf_, a_ in self.tx_faults.apply((buf, a)):
                    self._sendto(buf_, a_)

    def _sendto(self, buf: bytes, addr) -> None:
        sock = self.sock
        if sock is None:
            return
        try:
            sock.sendto(buf, addr)
            self.tx_datagrams += 1
            _count(self.tx_frames, addr)
        except OSError:
            pass

    def _drain_events(self) -> None:
        while self._events:
            msg, addr = self._events.popleft()
            self.send(msg, addr)

    # ------------------------------------------------------------------ input dispatch
    def _handle(self, msg, addr) -> None:
        t = msg.get_type()
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        if t == "PING":
            if msg.target_system == 0 and msg.target_component == 0:
                self.send(
                    self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()), addr
                )
            return
        if ts is not None and ts not in (0, self.sysid):
            return
        if tc is not None and tc not in (0, self.compid):
            return
        h = self.handlers.get(t)
        if h is not None:
            h(msg, addr)


def _take(buckets: dict, key, rate: tuple, now: float) -> bool:
    """Take one token from buckets[key] (refilled at rate[0]/s up to rate[1]); False if empty."""
    b = buckets.get(key)
    if b is None:
        b = buckets[key] = [rate[1], now]
    b[0] = min(rate[1], b[0] + (now - b[1]) * rate[0])
    b[1] = now
    if b[0] < 1.0:
        return False
    b[0] -= 1.0
    return True


def _count(counter: collections.Counter, addr) -> None:
    """Count a frame for `addr`, keeping the MAX_COUNTED_ADDRESSES most recently counted addresses."""
    if addr not in counter and len(counter) >= MAX_COUNTED_ADDRESSES:
        counter.pop(next(iter(counter)))
    counter[addr] += 1


def clamp_fields(msg) -> None:
    """Every field of `msg` within its wire type: integers rounded and clamped (NaN as 0), floats
    within float32's range."""

    def clamp(v, t):
        rng = _INT_RANGES.get(t)
        if rng is None:
            if t in ("float", "double") and isinstance(v, (int, float)) and not math.isnan(v):
                return min(max(float(v), -_FLOAT_MAX), _FLOAT_MAX) if t == "float" else float(v)
            return v
        try:
            f = float(v)
        except (TypeError, ValueError):
            return 0
        if math.isnan(f):
            return 0
        return int(min(max(f, rng[0]), rng[1])) if math.isinf(f) else min(max(int(v), rng[0]), rng[1])

    for name, t in zip(msg.fieldnames, msg.fieldtypes):
        v = getattr(msg, name)
        if isinstance(v, (list, tuple)):
            setattr(msg, name, [clamp(x, t) for x in v])
        elif not isinstance(v, (str, bytes)):
            setattr(msg, name, clamp(v, t))


def answer_timesync(node: MavNode):
    """A TIMESYNC handler for `node`: answers a request (tc1 = 0) with its monotonic clock."""

    def handler(msg, addr) -> None:
        if msg.tc1 == 0:
            node.send(node.mav.timesync_encode(time.monotonic_ns(), msg.ts1), addr)

    return handler
