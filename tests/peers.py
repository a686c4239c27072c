"""A pymavlink endpoint on a UDP socket of its own, for the tests that talk MAVLink to the SITL, to PX4
or to the controller's relay: a ground station bound where an autopilot sends, or a stranger on an
ephemeral port."""

from __future__ import annotations

import collections
import select
import socket
import time

from mavlink_bridge.dialect import rescue
from mavlink_bridge.signing import enable_signing


class MavPeer:
    """One UDP socket and one pymavlink `MAVLink` (system `sysid`, component `compid`) that packs what
    the peer sends and parses what it receives.

    port: where the socket is bound on `host` (0: an ephemeral port).
    key: MAVLink 2 signing: what the peer sends is signed, and what it receives must be.
    source: (system, component) whose frames alone are read; the peer's address then follows that
        source's latest frame. Without it, every frame is read, and the peer is where the first
        HEARTBEAT came from.
    target: the (system, component) the command, parameter and mission helpers address; `source` or
        (1, 1) unless given.
    timeout: seconds `recv` and the helpers wait unless told.
    dialect: the pymavlink dialect module (the rescue dialect unless given).

    A frame is read once: those that came in a datagram after the one `recv` returns wait for the next read.
    """

    def __init__(
        self,
        port: int = 0,
        *,
        host: str = "127.0.0.1",
        sysid: int = 255,
        compid: int = 190,
        key: bytes | None = None,
        source: tuple[int, int] | None = None,
        target: tuple[int, int] | None = None,
        timeout: float = 2.0,
        dialect=rescue,
    ):
        self.dialect = dialect
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.05)
        self.mav = dialect.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if key is not None:
            enable_signing(self.mav, key, sign_outgoing=True)
        self.source = source
        self.target = target or source or (1, 1)
        self.timeout = timeout
        self.peer = None  # where `send` goes unless told
        self.heard: dict[tuple[int, int], tuple] = {}  # (system, component) -> the address of its latest frame
        self._queue: collections.deque = collections.deque()

    @property
    def address(self) -> tuple:
        return self.sock.getsockname()

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> MavPeer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ the wire
    def pack(self, msg) -> bytes:
        return msg.pack(self.mav)

    def send(self, msg, to=None) -> None:
        """Pack `msg` and send it to `to`, or to the peer."""
        self.send_raw(self.pack(msg), to)

    def send_raw(self, data: bytes, to=None) -> None:
        to = self.peer if to is None else to
        assert to is not None, "no frame from the peer yet"
        self.sock.sendto(data, to)

    def _take(self, data: bytes, addr) -> None:
        for m in self.mav.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                continue
            src = (m.get_srcSystem(), m.get_srcComponent())
            if self.source is not None and src != self.source:
                continue
            self.heard[src] = addr
            if self.source is not None or (self.peer is None and m.get_type() == "HEARTBEAT"):
                self.peer = addr
            self._queue.append(m)

    def _read(self, timeout: float) -> bool:
        """Parse the next datagram that comes within `timeout` s; False when none came."""
        if not select.select([self.sock], [], [], max(timeout, 0.0))[0]:
            return False
        try:
            data, addr = self.sock.recvfrom(65535)
        except (BlockingIOError, TimeoutError):
            return True
        self._take(data, addr)
        return True

    def drain(self) -> list:
        """Every frame received already, without waiting."""
        while self._read(0.0):
            pass
        out = list(self._queue)
        self._queue.clear()
        return out

    def recv(self, types=None, timeout: float | None = None, pred=None):
        """The first frame of `types` (a name or a set of names; None: any) for which pred(frame) holds,
        or None after `timeout` s."""
        types = {types} if isinstance(types, str) else types
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            while self._queue:
                m = self._queue.popleft()
                if (types is None or m.get_type() in types) and (pred is None or pred(m)):
                    return m
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._read(left)

    def collect(self, types, duration: float) -> list:
        """Every frame of `types` (a name or a set of names) that comes within `duration` s."""
        types = {types} if isinstance(types, str) else types
        out = []
        deadline = time.monotonic() + duration
        while True:
            out += [m for m in self._queue if m.get_type() in types]
            self._queue.clear()
            left = deadline - time.monotonic()
            if left <= 0:
                return out
            self._read(left)

    # ------------------------------------------------------------------ commands
    def command(self, command: int, *params: float, target: tuple[int, int] | None = None) -> None:
        """COMMAND_LONG `command` with up to 7 parameters (the rest 0) to `target`, or the peer's."""
        system, component = target or self.target
        self.send(self.mav.command_long_encode(system, component, command, 0, *params, *[0] * (7 - len(params))))

    def command_ack(
        self, command: int, *params: float, target: tuple[int, int] | None = None, timeout: float | None = None
    ):
        """Send `command`; its first COMMAND_ACK, or None."""
        self.command(command, *params, target=target)
        return self.recv("COMMAND_ACK", timeout, lambda m: m.command == command)

    def acks(self, command: int, seconds: float) -> list[int]:
        """The results of every COMMAND_ACK for `command` within `seconds` (PX4 may send two)."""
        return [m.result for m in self.collect("COMMAND_ACK", seconds) if m.command == command]

    def request_message(self, msg_id: int, timeout: float | None = None, tries: int = 1):
        """MAV_CMD_REQUEST_MESSAGE `msg_id`, up to `tries` times, `timeout` s in all; the message, or None."""
        name = self.dialect.mavlink_map[msg_id].msgname
        timeout = self.timeout if timeout is None else timeout
        for _ in range(tries):
            self.command(self.dialect.MAV_CMD_REQUEST_MESSAGE, msg_id)
            m = self.recv(name, timeout / tries)
            if m is not None:
                return m
        return None

    # ------------------------------------------------------------------ parameters
    def param_list(self, timeout: float, gap: float | None = None) -> tuple[dict, int | None]:
        """PARAM_REQUEST_LIST; the PARAM_VALUEs by index and the count they give, once every one came, after
        `timeout` s, or after `gap` s without one."""
        system, component = self.target
        self.send(self.mav.param_request_list_encode(system, component))
        values, count = {}, None
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and (count is None or len(values) < count):
            m = self.recv("PARAM_VALUE", deadline - time.monotonic() if gap is None else gap)
            if m is None:
                if gap is not None:
                    break
                continue
            count = m.param_count
            values[m.param_index] = m
        return values, count

    def param_set(self, name: str | bytes, value: float, kind: int | None = None) -> None:
        """PARAM_SET `name` = value, as `kind` (MAV_PARAM_TYPE_REAL32 unless given)."""
        system, component = self.target
        kind = self.dialect.MAV_PARAM_TYPE_REAL32 if kind is None else kind
        self.send(self.mav.param_set_encode(system, component, _name(name), value, kind))

    def param_read(self, name: str | bytes) -> None:
        system, component = self.target
        self.send(self.mav.param_request_read_encode(system, component, _name(name), -1))

    def param_value(self, name: str | bytes, timeout: float | None = None):
        """The next PARAM_VALUE of `name`, or None."""
        text = name.decode() if isinstance(name, bytes) else name
        return self.recv("PARAM_VALUE", timeout, lambda m: m.param_id == text)

    # ------------------------------------------------------------------ missions
    def upload_mission(self, items: list, timeout: float | None = None) -> int | None:
        """MISSION_COUNT, then items[seq] (MISSION_ITEM_INT messages) for each request until the MISSION_ACK:
        its type, or None when an answer takes longer than `timeout` s."""
        system, component = self.target
        self.send(self.mav.mission_count_encode(system, component, len(items), self.dialect.MAV_MISSION_TYPE_MISSION))
        while True:
            m = self.recv({"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"}, timeout)
            if m is None or m.get_type() == "MISSION_ACK":
                return None if m is None else m.type
            self.send(items[m.seq])

    def clear_mission(self, timeout: float | None = None):
        """MISSION_CLEAR_ALL; the MISSION_ACK, or None."""
        system, component = self.target
        self.send(self.mav.mission_clear_all_encode(system, component, self.dialect.MAV_MISSION_TYPE_MISSION))
        return self.recv("MISSION_ACK", timeout)


def _name(name: str | bytes) -> bytes:
    return name.encode() if isinstance(name, str) else name
