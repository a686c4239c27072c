"""The parameter protocol: a small parameter server (PARAM_REQUEST_LIST / _READ, PARAM_SET).

Values of integer type travel byte-wise in PARAM_VALUE.param_value, the float
whose bits are the int32, as PX4 does (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).

A PARAM_SET outside the parameter's range (its metadata: `bounds`), non-finite, or of an unknown
name changes nothing: the node answers PARAM_ERROR (VALUE_OUT_OF_RANGE, DOES_NOT_EXIST) and, for a
known name, PARAM_VALUE with the value it keeps, so a client waiting for the echo sees the truth.
"""

from __future__ import annotations

import math
import struct
from typing import Optional

from mavlink_bridge.dialect import rescue as mavlink

from .frames import finite

INT_TYPES = {
    mavlink.MAV_PARAM_TYPE_UINT8,
    mavlink.MAV_PARAM_TYPE_INT8,
    mavlink.MAV_PARAM_TYPE_UINT16,
    mavlink.MAV_PARAM_TYPE_INT16,
    mavlink.MAV_PARAM_TYPE_UINT32,
    mavlink.MAV_PARAM_TYPE_INT32,
}


class ParamServer:
    """Named parameters of one `MavNode`, in a fixed order (the PARAM_VALUE index)."""

    def __init__(
        self,
        node,
        defaults: dict[str, tuple[float, int]],
        overrides: Optional[dict[str, float]] = None,
        bounds: Optional[dict[str, tuple[float, float]]] = None,
    ):
        """defaults: name -> (value, MAV_PARAM_TYPE); overrides: name -> value, new names REAL32;
        bounds: name -> (min, max) a PARAM_SET must respect (the configuration itself may not)."""
        self.node = node
        self.bounds = dict(bounds or {})
        self.refused = 0
        self.names = list(defaults)
        self.values = {k: v for k, (v, _t) in defaults.items()}
        self.types = {k: t for k, (_v, t) in defaults.items()}
        for k, v in (overrides or {}).items():
            if k not in self.values:
                self.names.append(k)
                self.types[k] = mavlink.MAV_PARAM_TYPE_REAL32
            self.values[k] = v
        node.on("PARAM_REQUEST_LIST", self._h_param_request_list)
        node.on("PARAM_REQUEST_READ", self._h_param_request_read)
        node.on("PARAM_SET", self._h_param_set)

    def value(self, name: str) -> float:
        return float(self.values[name])

    def get(self, name: str, default=None):
        """The stored value as set (an int for integer types)."""
        return self.values.get(name, default)

    def _param_value_msg(self, name: str):
        t = self.types[name]
        v = self.values[name]
        wire = _int_to_float_bits(int(v)) if t in INT_TYPES else float(v)
        return self.node.mav.param_value_encode(name.encode(), wire, t, len(self.names), self.names.index(name))

    def _h_param_request_list(self, msg, addr) -> None:
        with self.node.lock:
            msgs = [self._param_value_msg(n) for n in self.names]
        for m in msgs:
            self.node.send(m, addr)

    def _h_param_request_read(self, msg, addr) -> None:
        with self.node.lock:
            if msg.param_index >= 0:
                if msg.param_index >= len(self.names):
                    return
                name = self.names[msg.param_index]
            else:
                name = _param_name(msg.param_id)
                if name not in self.values:
                    return
            m = self._param_value_msg(name)
        self.node.send(m, addr)

    def _h_param_set(self, msg, addr) -> None:
        name = _param_name(msg.param_id)
        with self.node.lock:
            if name not in self.values:
                err, m = mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST, None
            else:
                v = _set_value(self.types[name], msg.param_type, float(msg.param_value))
                lo, hi = self.bounds.get(name, (-math.inf, math.inf))
                if v is not None and lo <= v <= hi:
                    self.values[name] = v
                    err = None
                else:
                    err = mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
                m = self._param_value_msg(name)
        if err is not None:
            self.refused += 1
            self.node.send(
                self.node.mav.param_error_encode(
                    msg.get_srcSystem(), msg.get_srcComponent(), name.encode()[:16], -1, err
                ),
                addr,
            )
            if m is not None:
                self.node.send(m, addr)  # the value kept
            return
        self.node.send(m, addr)  # the setter first, then everyone else listening
        for a in self.node.destinations():
            if a != addr:
                self.node.send(m, a)


def _set_value(stored: int, sent: int, v: float):
    """The value a PARAM_SET asks for, in the stored type, or None if it is not a number."""
    if stored in INT_TYPES:
        return _float_bits_to_int(v) if sent in INT_TYPES else int(round(v)) if finite(v) else None
    return v if finite(v) else None


def _param_name(pid) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return str(pid).split("\x00", 1)[0]


def _int_to_float_bits(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def _float_bits_to_int(v: float) -> int:
    return struct.unpack("<i", struct.pack("<f", v))[0]
