"""Telemetry streams of a simulated system: the stream table, SET_MESSAGE_INTERVAL and REQUEST_MESSAGE.

A system provides one builder per message id (a builder returns a message, a list
of them, or None for "nothing now") and a default rate for those it streams; rates
are Hz of wall-clock time, so MAVLink clients see the same cadence at any speed-up.
SET_MESSAGE_INTERVAL grants intervals between the system's shortest (`min_interval_s`) and
MAX_INTERVAL_S; a builder that raises costs its message that once (counted in the node's
faults), never the other streams.
"""

from __future__ import annotations

import time
from typing import Callable, Optional

from mavlink_bridge.dialect import rescue as mavlink

from .frames import finite

MAX_INTERVAL_S = 60.0  # wall: the longest interval SET_MESSAGE_INTERVAL grants (besides off)
DEFAULT_MIN_INTERVAL_S = 0.01  # wall: 100 Hz, the fastest any stream goes

_UNSEEN = object()  # a watched key's value before the first poll: any real value differs


class StreamServer:
    """The stream table of one `MavNode`, polled by its I/O thread."""

    def __init__(self, node, streams: dict[int, float], *, min_interval_s: float = DEFAULT_MIN_INTERVAL_S):
        self.node = node
        self.default_hz: dict[int, float] = {}
        self.builders: dict[int, Callable] = {}
        self.min_interval_s = min_interval_s
        """The shortest interval SET_MESSAGE_INTERVAL grants."""
        self._streams: dict[int, list] = {}  # msg id -> [interval_s, next_due]; the send order
        self._watches: list[list] = []  # [key(), last value, msg ids]
        for mid, hz in streams.items():
            self.add_stream(mid, hz)
        node.add_service(self)

    # -- the table --------------------------------------------------------------------
    def add_stream(self, mid: int, hz: float, builder: Optional[Callable] = None) -> None:
        """Stream `mid` at `hz` by default (its builder now or later with `provide`)."""
        self.default_hz[mid] = hz
        if builder is not None:
            self.builders[mid] = builder
        self.set_interval(mid, 1.0 / hz)

    def provide(self, mid: int, builder: Callable) -> None:
        """How to build message `mid` (for its stream and for REQUEST_MESSAGE)."""
        self.builders[mid] = builder

    def set_interval(self, mid: int, interval_s: float) -> None:
        """Send `mid` every interval_s wall seconds from now (0: not at all)."""
        self._streams[mid] = [interval_s, time.monotonic()]

    def interval(self, mid: int) -> float:
        """Stream `mid`'s interval in wall seconds (0: not streamed)."""
        s = self._streams.get(mid)
        return s[0] if s is not None else 0.0

    def send_now(self, mid: int, now: float) -> None:
        """Make stream `mid` due at once."""
        self._streams[mid][1] = now

    def watch(self, key: Callable, mids) -> None:
        """Send streams `mids` at once whenever key() changes (state changes a slow stream would miss)."""
        self._watches.append([key, _UNSEEN, tuple(mids)])

    # -- building -----------------------------------------------------------------------
    def build(self, mid: int):
        b = self.builders.get(mid)
        if b is None:
            return None
        try:
            with self.node.lock:
                return b()
        except Exception as exc:  # e.g. a state no message can carry: that message is skipped
            self.node.fault(f"building message {mid}", exc)
            return None

    def build_all(self, mid: int) -> list:
        """The messages `mid` stands for now: one, several for a list, or none."""
        m = self.build(mid)
        if m is None:
            return []
        return m if isinstance(m, list) else [m]

    # -- the I/O thread -----------------------------------------------------------------
    def next_due(self) -> Optional[float]:
        return min((s[1] for s in self._streams.values() if s[0] > 0), default=None)

    def poll(self, now: float) -> None:
        for w in self._watches:
            value = w[0]()
            if value != w[1]:
                w[1] = value
                for mid in w[2]:
                    self.send_now(mid, now)
        for mid, s in self._streams.items():
            interval, due = s
            if interval <= 0 or now < due:
                continue
            s[1] = due + interval if now - due < interval else now + interval
            for msg in self.build_all(mid):
                self.node.send(msg)

    # -- commands -----------------------------------------------------------------------
    def serve_commands(self, commands) -> None:
        """Answer MAV_CMD_SET_MESSAGE_INTERVAL and MAV_CMD_REQUEST_MESSAGE through `commands`; a
        broadcast of either is this system's only for a message it provides."""
        commands.register(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, self.cmd_set_message_interval, needs=(0, 1), mine=self._provides
        )
        commands.register(
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            lambda p, frame, reply: self.reply_with(int(p[0]) if finite(p[0]) else -1, reply),
            needs=(0,),
            mine=self._provides,
        )

    def _provides(self, p) -> bool:
        """Whether param1 of a command names a message this system builds."""
        return finite(p[0]) and int(p[0]) in self.builders

    def cmd_set_message_interval(self, p, frame, reply) -> int:
        """param1 message id; param2 interval in µs, −1 off, 0 the default rate."""
        mid = int(p[0]) if finite(p[0]) else -1
        if mid not in self.builders:
            return mavlink.MAV_RESULT_DENIED
        us = p[1]
        if us == -1:
            self.set_interval(mid, 0.0)
        elif us == 0:
            hz = self.default_hz.get(mid)
            self.set_interval(mid, 1.0 / hz if hz else 0.0)
        elif us > 0:
            self.set_interval(mid, min(max(float(us) * 1e-6, self.min_interval_s), MAX_INTERVAL_S))
        else:
            return mavlink.MAV_RESULT_DENIED
        return mavlink.MAV_RESULT_ACCEPTED

    def reply_with(self, mid: int, reply: list) -> int:
        """Send message `mid` once to the command's sender, after its ack; DENIED when there is none."""
        msgs = self.build_all(mid)
        if not msgs:
            return mavlink.MAV_RESULT_DENIED
        reply.extend((m, True) for m in msgs)
        return mavlink.MAV_RESULT_ACCEPTED


def heartbeat_msg(mav, mav_type: int, base_mode: int, custom_mode: int, state: int):
    """HEARTBEAT of a system that identifies as a PX4 autopilot."""
    return mav.heartbeat_encode(mav_type, mavlink.MAV_AUTOPILOT_PX4, base_mode, custom_mode, state)
