"""The command and mission protocols spoken by the controller itself, through pymavlink on a UAV's relay
link (where MAVSDK falls short of an autopilot: its mission and action plugins on ArduPilot).

The relay thread hands every reply of a UAV's autopilot (COMMAND_ACK, MISSION_REQUEST(_INT),
MISSION_ACK) to `Replies`; a call waits for the replies it asked for and retransmits what got none,
with the same budget as `mavsdk_calls.retry` (up to 5 tries, 10 s each for an upload).
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time

from mavlink_bridge.contract import AUTOPILOT_COMPID, CONTROLLER_SYSID
from mavlink_bridge.dialect import rescue as mavlink

from .mavsdk_calls import LiveError

REPLIES = ("COMMAND_ACK", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
ACK_WAIT_S = 1.5  # wall: a command without an answer this long is sent again
RESULTS = {v: k for k, v in vars(mavlink).items() if k.startswith("MAV_RESULT_") and isinstance(v, int)}


class _Watch:
    def __init__(self, uav: int, pred):
        self.uav, self.pred, self.got = uav, pred, []

    async def next(self, wait_s: float):
        """The next matching reply, or None after `wait_s` wall seconds."""
        t0 = time.monotonic()
        while not self.got:
            if time.monotonic() - t0 > wait_s:
                return None
            await asyncio.sleep(0.01)
        return self.got.pop(0)


class Replies:
    """The autopilots' replies addressed to the controller, handed to whoever waits for them."""

    def __init__(self):
        self._lock = threading.Lock()
        self._watches: list[_Watch] = []

    def __call__(self, uav: int, m) -> None:
        """From the relay thread: a reply of UAV index `uav`'s autopilot."""
        if getattr(m, "target_system", CONTROLLER_SYSID) not in (0, CONTROLLER_SYSID):
            return  # MAVSDK's
        with self._lock:
            for w in self._watches:
                if w.uav == uav and w.pred(m):
                    w.got.append(m)

    @contextlib.contextmanager
    def watch(self, uav: int, pred):
        w = _Watch(uav, pred)
        with self._lock:
            self._watches.append(w)
        try:
            yield w
        finally:
            with self._lock:
                self._watches.remove(w)


async def command(c, i: int, cmd: int, *params: float, what: str, tries: int = 5) -> int:
    """COMMAND_LONG `cmd` to UAV i's autopilot, repeated (confirmation 0, 1, …) until acknowledged; its
    MAV_RESULT. `c` is the `LiveController` (its relay, links and `replies`)."""
    link = c.uav_links[i]
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    with c.replies.watch(i, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd) as w:
        for k in range(tries):
            c.relay.send(link, link.encoder.command_long_encode(i + 1, AUTOPILOT_COMPID, cmd, k, *p))
            t0 = time.monotonic()
            while time.monotonic() - t0 < ACK_WAIT_S:
                m = await w.next(ACK_WAIT_S)
                if m is not None and m.result != mavlink.MAV_RESULT_IN_PROGRESS:
                    return m.result
    raise LiveError(f"could not {what}: no COMMAND_ACK in {tries} tries")


def result_name(result: int) -> str:
    return RESULTS.get(result, str(result))


async def upload_mission(c, i: int, items: list[tuple], what: str, tries: int = 5) -> None:
    """The mission protocol's upload (MISSION_COUNT, MISSION_REQUEST_INT → MISSION_ITEM_INT, MISSION_ACK)
    of `items` (the fields of MISSION_ITEM_INT after seq: frame, command, current, autocontinue,
    param1–4, x, y, z) to UAV i's autopilot; a request or ack that does not come repeats the last frame."""
    link = c.uav_links[i]
    kinds = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
    last = None
    for _ in range(tries):
        with c.replies.watch(i, lambda m: m.get_type() in kinds and getattr(m, "mission_type", 0) == 0) as w:
            count = link.encoder.mission_count_encode(i + 1, AUTOPILOT_COMPID, len(items), 0)
            out = count
            c.relay.send(link, out)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 10.0:
                m = await w.next(1.0)
                if m is None:
                    c.relay.send(link, out)
                    continue
                if m.get_type() == "MISSION_ACK":
                    if m.type == mavlink.MAV_MISSION_ACCEPTED and out is not count:
                        return
                    last = f"MISSION_ACK {m.type}"
                    if out is not count:
                        break
                    continue  # an answer to an earlier upload
                if not 0 <= m.seq < len(items):
                    continue
                out = link.encoder.mission_item_int_encode(i + 1, AUTOPILOT_COMPID, m.seq, *items[m.seq], 0)
                c.relay.send(link, out)
            else:
                last = "no MISSION_ACK within 10 s"
        await asyncio.sleep(0.2)
    raise LiveError(f"could not {what}: {last}")
