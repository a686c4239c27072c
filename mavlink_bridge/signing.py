"""MAVLink 2 signing for the links (DESIGN.md: `mavlink_bridge` holds links and signing).

Keys, the configuration of pymavlink's signing state, and the messages a signed system still
accepts unsigned (read-only requests and liveness, so a ground station without the key can
watch).
"""

from __future__ import annotations

import hashlib
import time

from .dialect import rescue as mavlink

# Messages a signed link still accepts unsigned (read-only requests, liveness), so that a
# ground station without the key can watch; everything else unsigned is rejected and counted.
UNSIGNED_READ_ONLY = frozenset({
    mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_PING, mavlink.MAVLINK_MSG_ID_TIMESYNC,
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
    mavlink.MAVLINK_MSG_ID_MISSION_REQUEST, mavlink.MAVLINK_MSG_ID_MISSION_ACK,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
})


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
