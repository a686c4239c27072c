"""The mission protocol: upload and download of mission, fence and rally lists.

INT and legacy float items, MISSION_CLEAR_ALL, MISSION_SET_CURRENT, a lost final
ACK re-sent, missing items re-requested on a wall-clock timer. The lists live in
the system's plan (for a UAV its flight model), which flies mission 0.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Protocol

from mavlink_bridge.dialect import rescue as mavlink

from .frames import GLOBAL_FRAMES, finite

MAX_MISSION_ITEMS = 1000
UPLOAD_RETRY_S = 0.25  # wall: re-request a missing item after this long
UPLOAD_MAX_RETRIES = 8
BUSY_S = 2.0  # wall: another partner's upload is refused while the current one was active this recently


@dataclass
class Item:
    """One stored mission item, as MISSION_ITEM_INT carries it."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0


@dataclass
class _Upload:
    addr: tuple
    sysid: int
    compid: int
    mission_type: int
    count: int
    items: list = field(default_factory=list)
    last_wall: float = 0.0
    retries: int = 0


class MissionPlan(Protocol):
    """What the mission protocol reads and changes in the system (called with its lock held)."""

    missions: dict[int, list]  # MAV_MISSION_TYPE -> items
    mission_current: int

    def commit_mission(self, mission_type: int, items: list) -> None: ...

    def set_current(self, seq: int) -> None: ...


class MissionServer:
    """The mission protocol of one `MavNode` over `plan`; `current_msg()` builds MISSION_CURRENT."""

    def __init__(self, node, plan: MissionPlan, current_msg: Callable):
        self.node = node
        self.plan = plan
        self.current_msg = current_msg
        self._upload: Optional[_Upload] = None
        self._last_upload: Optional[tuple] = None  # (addr, mission_type, count) for a lost final ACK
        for t, h in (
            ("MISSION_COUNT", self._h_mission_count),
            ("MISSION_ITEM_INT", self._h_mission_item_int),
            ("MISSION_ITEM", self._h_mission_item),
            ("MISSION_REQUEST_LIST", self._h_mission_request_list),
            ("MISSION_REQUEST_INT", self._h_mission_request_int),
            ("MISSION_REQUEST", self._h_mission_request),
            ("MISSION_ACK", self._h_mission_ack),
            ("MISSION_CLEAR_ALL", self._h_mission_clear_all),
            ("MISSION_SET_CURRENT", self._h_mission_set_current),
        ):
            node.on(t, h)
        node.add_service(self)

    @property
    def missions(self) -> dict[int, list]:
        return self.plan.missions

    def _ack(self, addr, sysid, compid, result, mission_type) -> None:
        self.node.send(self.node.mav.mission_ack_encode(sysid, compid, result, mission_type), addr)

    def _commit(self, mission_type: int, items: list) -> None:
        """Store a list (lock held); a new mission 0 is announced with MISSION_CURRENT."""
        self.plan.commit_mission(mission_type, items)
        if mission_type == 0:
            self.node.queue(self.current_msg())

    # -- upload -------------------------------------------------------------------------
    def _h_mission_count(self, msg, addr) -> None:
        mt = msg.mission_type
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mt not in self.missions:
            self._ack(addr, *src, mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        up = self._upload
        if up is not None and (up.addr, up.sysid, up.compid) != (addr, *src):
            if time.monotonic() - up.last_wall < BUSY_S:
                self._ack(addr, *src, mavlink.MAV_MISSION_DENIED, mt)  # busy with another partner
                return
        if msg.count > MAX_MISSION_ITEMS:
            self._upload = None
            self._ack(addr, *src, mavlink.MAV_MISSION_NO_SPACE, mt)
            return
        if msg.count == 0:
            self._upload = None
            with self.node.lock:
                self._commit(mt, [])
            self._ack(addr, *src, mavlink.MAV_MISSION_ACCEPTED, mt)
            return
        self._upload = _Upload(addr, src[0], src[1], mt, msg.count, last_wall=time.monotonic())
        self._last_upload = None
        self._request_item(self._upload)

    def _request_item(self, up: _Upload) -> None:
        self.node.send(
            self.node.mav.mission_request_int_encode(up.sysid, up.compid, len(up.items), up.mission_type), up.addr
        )

    def _h_mission_item_int(self, msg, addr) -> None:
        self._mission_item(msg, addr, msg.x, msg.y)

    def _h_mission_item(self, msg, addr) -> None:  # legacy float item
        if not (finite(msg.x) and finite(msg.y)):  # NaN x/y are "not given" only off the map
            ok = msg.frame not in GLOBAL_FRAMES and not (math.isinf(msg.x) or math.isinf(msg.y))
            self._mission_item(msg, addr, 0 if ok else None, 0 if ok else None)
            return
        if msg.frame in GLOBAL_FRAMES:
            x, y = int(round(msg.x * 1e7)), int(round(msg.y * 1e7))
        else:
            x, y = int(round(msg.x * 1e4)), int(round(msg.y * 1e4))
        self._mission_item(msg, addr, x, y)

    def _mission_item(self, msg, addr, x, y) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        up = self._upload
        if up is None or (up.addr, up.sysid, up.compid) != (addr, *src) or up.mission_type != msg.mission_type:
            last = self._last_upload
            if last is not None and last == (addr, msg.mission_type, msg.seq + 1):
                self._ack(addr, *src, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)  # our ACK was lost
            return
        up.last_wall = time.monotonic()
        up.retries = 0
        if msg.seq != len(up.items):
            self._request_item(up)  # duplicate or out of order: ask again for the one we need
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.z)
        if x is None or any(math.isinf(v) for v in params) or (msg.frame in GLOBAL_FRAMES and not finite(msg.z)):
            self._upload = None  # a position or parameter no vehicle can use: the upload ends
            self._ack(addr, *src, mavlink.MAV_MISSION_INVALID, up.mission_type)
            return
        up.items.append(
            Item(
                msg.seq,
                msg.frame,
                msg.command,
                msg.current,
                msg.autocontinue,
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                x,
                y,
                msg.z,
                msg.mission_type,
            )
        )
        if len(up.items) < up.count:
            self._request_item(up)
            return
        self._upload = None
        with self.node.lock:
            self._commit(up.mission_type, up.items)
        self._last_upload = (addr, up.mission_type, up.count)
        self._ack(addr, *src, mavlink.MAV_MISSION_ACCEPTED, up.mission_type)

    def next_due(self) -> Optional[float]:
        return None

    def poll(self, now: float) -> None:
        """Re-request a missing item, or give the upload up after UPLOAD_MAX_RETRIES."""
        up = self._upload
        if up is None or now - up.last_wall < UPLOAD_RETRY_S:
            return
        if up.retries >= UPLOAD_MAX_RETRIES:
            self._upload = None
            self._ack(up.addr, up.sysid, up.compid, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            return
        up.retries += 1
        up.last_wall = now
        self._request_item(up)

    def _h_mission_ack(self, msg, addr) -> None:
        up = self._upload
        if up is not None and up.addr == addr and msg.type != mavlink.MAV_MISSION_ACCEPTED:
            self._upload = None  # partner cancelled its upload

    # -- download -----------------------------------------------------------------------
    def _h_mission_request_list(self, msg, addr) -> None:
        mt = msg.mission_type
        if mt not in self.missions:
            self._ack(addr, msg.get_srcSystem(), msg.get_srcComponent(), mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        n = len(self.missions[mt])
        self.node.send(self.node.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), n, mt), addr)

    def _item_out(self, msg, addr, use_int: bool):
        mt = msg.mission_type
        items = self.missions.get(mt)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if items is None or not 0 <= msg.seq < len(items):
            self._ack(addr, *src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mt)
            return None
        it = items[msg.seq]
        current = 1 if (mt == 0 and it.seq == min(self.plan.mission_current, len(items) - 1)) else 0
        mav = self.node.mav
        if use_int:
            return mav.mission_item_int_encode(
                src[0],
                src[1],
                it.seq,
                it.frame,
                it.command,
                current,
                it.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
                mt,
            )
        scale = 1e-7 if it.frame in GLOBAL_FRAMES else 1e-4
        return mav.mission_item_encode(
            src[0],
            src[1],
            it.seq,
            it.frame,
            it.command,
            current,
            it.autocontinue,
            it.param1,
            it.param2,
            it.param3,
            it.param4,
            it.x * scale,
            it.y * scale,
            it.z,
            mt,
        )

    def _h_mission_request_int(self, msg, addr) -> None:
        m = self._item_out(msg, addr, True)
        if m is not None:
            self.node.send(m, addr)

    def _h_mission_request(self, msg, addr) -> None:
        m = self._item_out(msg, addr, False)
        if m is not None:
            self.node.send(m, addr)

    # -- editing ------------------------------------------------------------------------
    def _h_mission_clear_all(self, msg, addr) -> None:
        mt = msg.mission_type
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mt == mavlink.MAV_MISSION_TYPE_ALL:
            with self.node.lock:
                for k in self.missions:
                    self._commit(k, [])
        elif mt in self.missions:
            with self.node.lock:
                self._commit(mt, [])
        else:
            self._ack(addr, *src, mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        self._ack(addr, *src, mavlink.MAV_MISSION_ACCEPTED, mt)

    def _h_mission_set_current(self, msg, addr) -> None:
        with self.node.lock:
            if 0 <= msg.seq < len(self.missions[0]):
                self.plan.set_current(msg.seq)
            m = self.current_msg()
        self.node.send(m)
