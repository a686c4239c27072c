"""Recorder throughput against the bare `mcap` writer, for `rescue-ctl bench`.

Both write the same ~60-byte MAVLink frames (ATTITUDE_QUATERNION, MAVLink 2, packed by
pymavlink) with a fresh `time.time_ns()` each, zstd-compressed in 1 MiB chunks, to a new file
that is closed inside the timing. The anchor puts the bytes on a schemaless channel with the
Python `mcap.writer.Writer`; `Recorder.raw` wraps each in a `rescue.MavlinkFrame`, counts it and
logs it through foxglove-sdk. Trials alternate between the two and the best of each is kept,
so a burst of load on the machine hits both or is discarded.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer
from pymavlink.dialects.v20 import common

from .recorder import CHUNK_BYTES, RAW_TOPIC, Recorder


def sample_frames(n: int = 256) -> list[bytes]:
    """`n` distinct ATTITUDE_QUATERNION frames (60 bytes each) from system 1."""
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = []
    for i in range(n):
        msg = common.MAVLink_attitude_quaternion_message(
            time_boot_ms=i * 20,
            q1=1.0,
            q2=0.001 * i,
            q3=0.0,
            q4=0.0,
            rollspeed=0.01,
            pitchspeed=-0.02,
            yawspeed=0.003 * i,
            repr_offset_q=[0.0, 0.0, 0.0, 1.0],
        )
        frames.append(bytes(msg.pack(mav)))
        mav.seq = (mav.seq + 1) % 256
    return frames


def _bare_mcap(path: Path, frames: list[bytes], n: int) -> float:
    """Frames/s through the Python mcap writer on a schemaless channel."""
    start = time.perf_counter()
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        writer.start()
        channel = writer.register_channel(topic=RAW_TOPIC, message_encoding="mavlink", schema_id=0)
        k = len(frames)
        for i in range(n):
            ns = time.time_ns()
            writer.add_message(channel, log_time=ns, data=frames[i % k], publish_time=ns)
        writer.finish()
    return n / (time.perf_counter() - start)


def _recorder(path: Path, frames: list[bytes], n: int) -> float:
    """Frames/s through `Recorder.raw`."""
    start = time.perf_counter()
    with Recorder(path) as rec:
        k = len(frames)
        for i in range(n):
            rec.raw("uav0", "rx", frames[i % k])
    return n / (time.perf_counter() - start)


def bench_recorder(quick: bool) -> list[dict]:
    """The recorder throughput figure: `Recorder.raw` frames/s over the bare mcap writer's."""
    n, trials = (20_000, 3) if quick else (200_000, 5)
    frames = sample_frames()
    best_bare = best_rec = 0.0
    with tempfile.TemporaryDirectory(prefix="recorder-bench-") as tmp:
        for trial in range(trials + 1):  # trial 0 warms both up and is not counted
            bare = _bare_mcap(Path(tmp) / f"bare-{trial}.mcap", frames, n)
            rec = _recorder(Path(tmp) / f"rec-{trial}.mcap", frames, n)
            if trial:
                best_bare, best_rec = max(best_bare, bare), max(best_rec, rec)
    return [
        {
            "name": "MCAP recorder throughput (Recorder.raw, 60-byte MAVLink frames)",
            "value": best_rec,
            "unit": "frames/s",
            "anchor": best_bare,
            "anchor_is": "bare mcap.writer.Writer, same bytes on a schemaless channel, zstd, 1 MiB chunks",
            "ratio": best_rec / best_bare,
            "target": "≥ 0.8×",
        }
    ]
