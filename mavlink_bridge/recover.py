"""Rewriting a recording cut short (a crash, kill -9) into a complete, indexed MCAP file.

The recorder flushes a whole chunk every couple of seconds, so a killed run leaves a file that
holds its header, metadata and every flushed chunk, then an unfinished chunk (its length field
still unset) and no summary or footer. A seeking reader (Lichtblick, Foxglove, `mcap info`)
refuses it: it reads the footer first. `recover` reads the file from the start with the `mcap`
package's streaming reader (CRCs checked) up to the first bad record, and writes everything it
read, in file order, with `mcap.writer.Writer`: schemas, channels, messages (log and publish
times and sequence numbers kept), metadata and attachments, in zstd chunks with message and
chunk indexes, statistics and summary offsets. Messages of the unfinished chunk were never on
disk whole and are lost; every message of a flushed chunk is kept.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from .recorder import CHUNK_BYTES, RecordingError

MCAP_MAGIC = b"\x89MCAP0\r\n"
_READ_ERRORS = (McapError, ValueError, struct.error, EOFError, RuntimeError, zstandard.ZstdError)


@dataclass(frozen=True)
class Recovered:
    """What `recover` wrote: message count, topics with messages, whether the input was complete,
    and where and why its read stopped (None for a complete file)."""

    messages: int
    topics: dict[str, int]
    complete: bool
    stopped: str | None
    out: Path


def default_out(path: Path) -> Path:
    """`run.mcap` → `run.recovered.mcap` beside it."""
    path = Path(path)
    return path.with_name(f"{path.stem}.recovered{path.suffix or '.mcap'}")


def recover(path: Path, out: Path | None = None) -> Recovered:
    """Rewrite the readable part of `path` into a complete MCAP file `out` (never overwritten).

    Raises `RecordingError` with one line when `path` is not an MCAP file, when nothing in it is
    recoverable (no message before the first bad record), or when `out` exists.
    """
    path = Path(path)
    out = default_out(path) if out is None else Path(out)
    if out.exists():
        raise RecordingError(f"{out}: already exists; give another --out")
    if out.resolve() == path.resolve():
        raise RecordingError(f"{out}: the output must not be the input")
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"{path}: {exc.strerror or exc}") from None
    with f:
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise RecordingError(
                f"{path}: not an MCAP recording ({'an empty file' if not head else 'no MCAP magic at its start'})"
            )
        f.seek(0)
        records, complete, stopped = _read(f)
    if not any(isinstance(r, Message) for r in records):
        raise RecordingError(
            f"{path}: nothing recoverable (no whole message before {stopped or 'the end of the file'})"
        )
    topics = _write(records, out)
    return Recovered(sum(topics.values()), topics, complete, stopped, out)


def _read(f) -> tuple[list, bool, str | None]:
    """Every record up to the first bad one, whether the footer was reached, and why it stopped."""
    records: list = []
    try:
        for record in StreamReader(f, validate_crcs=True).records:
            if isinstance(record, Footer):
                return records, True, None
            records.append(record)
        return records, False, "the end of the file (no footer)"
    except _READ_ERRORS as exc:
        what = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return records, False, f"byte {f.tell()} ({type(exc).__name__}: {what})"


def _write(records: list, out: Path) -> dict[str, int]:
    out.parent.mkdir(parents=True, exist_ok=True)
    header = next((r for r in records if isinstance(r, Header)), None)
    topics: dict[str, int] = {}
    tmp = out.with_name(out.name + ".part")
    try:
        _write_to(tmp, records, header, topics)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    tmp.rename(out)  # a recovery that fails half-way leaves no file that looks whole
    return topics


def _write_to(tmp: Path, records: list, header: Header | None, topics: dict[str, int]) -> None:
    with open(tmp, "wb") as stream:
        writer = Writer(
            stream,
            chunk_size=CHUNK_BYTES,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
            use_chunking=True,
            use_statistics=True,
            use_summary_offsets=True,
        )
        writer.start(
            profile=header.profile if header else "",
            library=(header.library if header else "") + " (rescue-ctl recover)",
        )
        schema_ids: dict[int, int] = {0: 0}  # 0: a channel without a schema
        channel_ids: dict[int, int] = {}
        channel_topics: dict[int, str] = {}
        for r in records:
            if isinstance(r, Schema) and r.id not in schema_ids:
                schema_ids[r.id] = writer.register_schema(r.name, r.encoding, r.data)
            elif isinstance(r, Channel) and r.id not in channel_ids and r.schema_id in schema_ids:
                channel_ids[r.id] = writer.register_channel(
                    r.topic, r.message_encoding, schema_ids[r.schema_id], dict(r.metadata)
                )
                channel_topics[r.id] = r.topic
            elif isinstance(r, Message) and r.channel_id in channel_ids:
                writer.add_message(channel_ids[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence)
                topic = channel_topics[r.channel_id]
                topics[topic] = topics.get(topic, 0) + 1
            elif isinstance(r, Metadata):
                writer.add_metadata(r.name, dict(r.metadata))
            elif isinstance(r, Attachment):
                writer.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
        writer.finish()
