"""MAVLink 2 signing for the links (DESIGN.md: `mavlink_bridge` holds links and signing).

Keys, the configuration of pymavlink's signing state, and the messages a signed system still
accepts unsigned (read-only requests and liveness, so a ground station without the key can
watch).
"""

from __future__ import annotations

import hashlib
import time
from typing import Optional

from .dialect import rescue as mavlink

# Messages a signed link still accepts unsigned (read-only requests, liveness), so that a
# ground station without the key can watch; everything else unsigned is rejected and counted.
UNSIGNED_READ_ONLY = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT,
        mavlink.MAVLINK_MSG_ID_PING,
        mavlink.MAVLINK_MSG_ID_TIMESYNC,
        mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
        mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,
        mavlink.MAVLINK_MSG_ID_MISSION_ACK,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
        mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
    }
)


def signing_key(secret: str) -> bytes:
    """A MAVLink 2 signing key: 64 hex digits as the raw 32 bytes, else SHA-256 of a passphrase
    (as MAVProxy's `signing setup` and QGroundControl derive it)."""
    s = secret.strip()
    if len(s) == 64 and all(c in "0123456789abcdefABCDEF" for c in s):
        return bytes.fromhex(s)
    return hashlib.sha256(s.encode()).digest()


def enable_signing(mav, key: bytes, *, sign_outgoing: bool, allow_unsigned=None) -> None:
    """Configure a pymavlink MAVLink object for MAVLink 2 signing (timestamps from the wall clock)."""
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = sign_outgoing
    mav.signing.allow_unsigned_callback = allow_unsigned
    # 10 µs units since 2015-01-01 (MAVLink signing timestamp)
    mav.signing.timestamp = max(mav.signing.timestamp, int((time.time() - 1420070400) * 1e5))


# MAVLink 2 accepts a new stream whose timestamp is at most one minute behind the receiver's clock.
NEW_STREAM_WINDOW = 6000 * 1000  # 10 µs units


def signing_now() -> int:
    """The MAVLink signing timestamp of the wall clock (10 µs units since 2015-01-01)."""
    return int((time.time() - 1420070400) * 1e5)


class SignedStreams:
    """Replay protection shared by every parser of one receiver: the last accepted timestamp per
    (link id, system, component), whatever UDP address the frames come from (MAVLink 2 signing).

    pymavlink keeps this table inside each parser, so a receiver with one parser per source
    address accepts a captured frame again from a new port; here all parsers share one table.
    """

    def __init__(self):
        self.last: dict[tuple, int] = {}
        self.replayed = 0

    def accept(self, key: bytes, msgbuf, src_system: int, src_component: int) -> bool:
        """Whether the signed frame `msgbuf` is authentic and new. The signature is checked first,
        so a forged frame cannot move a stream's timestamp (pymavlink updates it before checking)."""
        h = hashlib.sha256()
        h.update(key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        link_id = msgbuf[-13]
        ts = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        stream = (link_id, src_system, src_component)
        prev = self.last.get(stream)
        if (prev is not None and ts <= prev) or (prev is None and ts + NEW_STREAM_WINDOW < signing_now()):
            self.replayed += 1
            return False
        self.last[stream] = ts
        return True


def verifying_parser(
    key: Optional[bytes],
    streams: Optional[SignedStreams] = None,
    *,
    srcSystem: int = 0,
    srcComponent: int = 0,
    allow_unsigned=None,
):
    """A robust pymavlink parser; with `key`, it accepts only frames signed with it and new for
    `streams` (plus the message ids `allow_unsigned` names, unsigned). Refused frames come out as
    BAD_DATA whose reason names the signature."""
    p = mavlink.MAVLink(None, srcSystem=srcSystem, srcComponent=srcComponent)
    p.robust_parsing = True
    if key is not None:
        enable_signing(
            p,
            key,
            sign_outgoing=False,
            allow_unsigned=(lambda _mav, msg_id: msg_id in allow_unsigned) if allow_unsigned else None,
        )
        table = streams if streams is not None else SignedStreams()
        p.check_signature = lambda msgbuf, s, c: table.accept(key, msgbuf, s, c)
    return p


def parse_datagram(parser, data: bytes) -> list:
    """The messages of one UDP datagram. A datagram holds whole frames, so the parser starts clean:
    a truncated frame (a header claiming more bytes than came) cannot swallow the next datagram."""
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False
    try:
        return parser.parse_buffer(data) or []
    except Exception:  # pymavlink raises on some malformed input even when parsing robustly
        return [mavlink.MAVLink_bad_data(bytearray(data), "malformed datagram")]
