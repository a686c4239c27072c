"""Reading a recording back: a summary of what it holds, and the raw MAVLink re-sent over UDP.

Both read with the ``mcap`` package's streaming reader (no seeking, CRCs checked), so a file cut
short by a killed run is read up to its last whole chunk: ``summarise`` then says
``complete: False`` with the reason in ``error``, and ``resend`` sends what was readable. A file
that does not start with the MCAP magic raises `RecordingError`. Protobuf messages are decoded
with the schema stored in the file itself (``mcap-protobuf-support``).
"""

from __future__ import annotations

import json
import math
import re
import socket
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import zstandard
from google.protobuf.message import DecodeError
from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from .recorder import DIRECTIONS, MAVLINK_FRAME_SCHEMA, RAW_TOPIC, RecordingError

__all__ = ["RecordingError", "RawFrame", "iter_raw", "summarise", "resend"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
DECISIONS_TOPIC = "/controller/decisions"
LATENCY_TOPIC = "/controller/latency"
_FIX_TOPIC = re.compile(r"^/([^/]+)/fix$")
_DIRECTION_NAMES = {v: k for k, v in DIRECTIONS.items()}

# What the reader, the decompressors and the decoders raise on a cut or corrupt file. The file
# is outside our control, so every one of these ends the read with complete=False, not a crash.
_READ_ERRORS = (
    McapError,
    ValueError,
    struct.error,
    EOFError,
    RuntimeError,
    zstandard.ZstdError,
    DecodeError,
    UnicodeDecodeError,
)


@dataclass(frozen=True)
class RawFrame:
    """One raw MAVLink datagram as recorded."""

    time_ns: int
    link: str
    direction: str  # "rx" | "tx"
    data: bytes


@dataclass
class _Read:
    """What a streaming read got to: set as the read goes, final when the iterator is exhausted."""

    complete: bool = False
    error: str | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


def _open(path: Path) -> BinaryIO:
    """`path` opened for reading, after checking that it starts with the MCAP magic."""
    f = open(path, "rb")
    head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        f.close()
        what = "an empty file" if not head else "no MCAP magic at its start"
        raise RecordingError(f"{path}: not an MCAP recording ({what})")
    f.seek(0)
    return f


def _messages(path: Path, state: _Read) -> Iterator[tuple[Channel, Schema | None, Message]]:
    """Every readable message of `path` in file order; stops at the first bad record (see `state`)."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    saw_data_end = False
    with _open(path) as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        raise RecordingError(f"message on unknown channel {record.channel_id}")
                    yield channel, schemas.get(channel.schema_id), record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Metadata):
                    state.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, DataEnd):
                    saw_data_end = True
                elif isinstance(record, Footer):
                    state.complete = saw_data_end
            # The reader returns after the closing magic following the footer.
            if not state.complete:
                state.error = "no data end record before the footer"
        except _READ_ERRORS as exc:
            state.complete = False
            state.error = _one_line(exc, f)


def _one_line(exc: BaseException, f: BinaryIO) -> str:
    """The reason a read stopped, in one line."""
    at = f.tell()
    if isinstance(exc, (EndOfFile, struct.error)):
        return f"file ends at byte {at} inside or before a record: cut short (no footer)"
    if isinstance(exc, RecordLengthLimitExceeded):
        # The SDK writes a chunk's length when the chunk closes; a killed run leaves it unset.
        return f"unfinished record before byte {at}: a chunk still open when the writer stopped"
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__} before byte {at}: {text}"


def _frame_decoder(schema: Schema | None, channel: Channel) -> Any:
    if schema is None or schema.name != MAVLINK_FRAME_SCHEMA:
        raise RecordingError(
            f"{RAW_TOPIC} carries {schema.name if schema else 'no schema'}, not {MAVLINK_FRAME_SCHEMA}"
        )
    return DecoderFactory().decoder_for(channel.message_encoding, schema)


def _raw_frames(path: Path, state: _Read, direction: str | None = None) -> Iterator[RawFrame]:
    decoders: dict[int, Any] = {}
    for channel, schema, message in _messages(path, state):
        if channel.topic != RAW_TOPIC:
            continue
        decode = decoders.get(channel.id)
        if decode is None:
            decode = decoders[channel.id] = _frame_decoder(schema, channel)
        try:
            frame = decode(message.data)
        except DecodeError as exc:
            state.complete, state.error = False, f"undecodable {RAW_TOPIC} message: {exc}"
            return
        name = _DIRECTION_NAMES.get(frame.direction, "unspecified")
        if direction is None or name == direction:
            yield RawFrame(frame.time_unix_nano or message.log_time, frame.link, name, frame.data)


def iter_raw(path: Path, direction: str | None = None) -> Iterator[RawFrame]:
    """The raw MAVLink frames of `path` in recorded order, of one direction or (None) both.

    Stops quietly at the end of what is readable; `summarise` says whether the file was complete.
    """
    return _raw_frames(Path(path), _Read(), direction)


def _sysids(data: bytes) -> Iterator[int]:
    """Source system ids of the MAVLink v1/v2 frames glued in one datagram (stops at junk)."""
    i = 0
    while i + 6 <= len(data):
        magic, length = data[i], data[i + 1]
        if magic == 0xFD and i + 10 <= len(data):
            yield data[i + 5]
            i += 12 + length + (13 if data[i + 2] & 0x01 else 0)
        elif magic == 0xFE:
            yield data[i + 3]
            i += 8 + length
        else:
            return


def summarise(path: Path) -> dict:
    """What `path` holds; never raises for a cut or corrupt MCAP file (see `complete`, `error`).

    Keys: path; complete (footer reached, CRCs good); error (one line, or None); start_time and
    end_time (Unix seconds of the first and last message, None if there are none); duration_s;
    messages (total); topics ({topic: count}); schemas ({topic: schema name}); vehicles (names
    from the "/<vehicle>/fix" topics); sysids (source system ids of the received raw frames,
    i.e. the vehicles' MAVLink ids); frames ({link: {"rx": n, "tx": n}} from "/mavlink/raw");
    decisions (messages on "/controller/decisions"); mean_latency_s (mean of every answered
    `latency_s` entry on "/controller/latency", None without any); metadata ({name: {k: v}}).
    Raises `RecordingError` if the file is not MCAP at all.
    """
    path = Path(path)
    state = _Read()
    topics: dict[str, int] = {}
    schemas: dict[str, str] = {}
    frames: dict[str, dict[str, int]] = {}
    sysids: set[int] = set()
    latencies: list[float] = []
    first = last = None
    decoders: dict[int, Any] = {}
    for channel, schema, message in _messages(path, state):
        topic = channel.topic
        topics[topic] = topics.get(topic, 0) + 1
        if topic not in schemas:
            schemas[topic] = schema.name if schema is not None else ""
        first = message.log_time if first is None else min(first, message.log_time)
        last = message.log_time if last is None else max(last, message.log_time)
        try:
            if topic == RAW_TOPIC:
                decode = decoders.get(channel.id)
                if decode is None:
                    decode = decoders[channel.id] = _frame_decoder(schema, channel)
                frame = decode(message.data)
                direction = _DIRECTION_NAMES.get(frame.direction, "unspecified")
                per_link = frames.setdefault(frame.link, {"rx": 0, "tx": 0})
                per_link[direction] = per_link.get(direction, 0) + 1
                if direction == "rx":
                    sysids.update(_sysids(frame.data))
            elif topic == LATENCY_TOPIC:
                obj = json.loads(message.data)
                values = obj.get("latency_s") or []
                answered = obj.get("answered") or [True] * len(values)  # older files: null when none
                latencies += [float(v) for v, ok in zip(values, answered) if ok and v is not None and math.isfinite(v)]
        except (DecodeError, ValueError, TypeError, AttributeError) as exc:
            state.complete, state.error = False, f"undecodable message on {topic}: {exc}"
            break
    vehicles = sorted(m.group(1) for t in topics if (m := _FIX_TOPIC.match(t)))
    return {
        "path": str(path),
        "complete": state.complete,
        "error": state.error,
        "start_time": None if first is None else first / 1e9,
        "end_time": None if last is None else last / 1e9,
        "duration_s": 0.0 if first is None else (last - first) / 1e9,
        "messages": sum(topics.values()),
        "topics": topics,
        "schemas": schemas,
        "vehicles": vehicles,
        "sysids": sorted(sysids),
        "frames": frames,
        "decisions": topics.get(DECISIONS_TOPIC, 0),
        "mean_latency_s": sum(latencies) / len(latencies) if latencies else None,
        "metadata": state.metadata,
    }


def resend(path: Path, host: str, port: int, speed: float = 1.0, direction: str = "rx") -> int:
    """Send the raw frames of one direction to host:port over UDP, one datagram per recorded frame.

    Gaps between frames are the recorded ones divided by `speed` (> 0); `speed=math.inf` sends
    as fast as possible. A cut recording sends what was readable. Returns the frames sent.
    """
    if not speed > 0:
        raise RecordingError(f"speed = {speed}: must be > 0 (math.inf for as fast as possible)")
    if direction not in DIRECTIONS:
        raise RecordingError(f"direction = {direction!r}: must be 'rx' or 'tx'")
    sent = 0
    start_wall = start_rec = None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for frame in _raw_frames(Path(path), _Read(), direction):
            if math.isfinite(speed):
                if start_rec is None:
                    start_wall, start_rec = time.monotonic(), frame.time_ns
                due = start_wall + (frame.time_ns - start_rec) / 1e9 / speed
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            sock.sendto(frame.data, (host, port))
            sent += 1
    return sent
