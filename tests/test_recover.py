"""`rescue-ctl recover`: a recording cut by kill -9 (or truncated) rewritten into a complete, indexed
MCAP file that a seeking reader opens, with every message that was flushed; bad input is exit 2."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from mcap.reader import SeekingReader
from mcap.stream_reader import StreamReader

from controller.cli.app import main
from mavlink_bridge.recorder import Recorder
from mavlink_bridge.replay import summarise
from tests.ports import free_port_block

ROOT = Path(__file__).resolve().parents[1]


def _cli(capsys, *args: str) -> SimpleNamespace:
    """`rescue-ctl ARGS` in this process (the command's own code path, without a 2 s interpreter start)."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        main(list(args))
    cap = capsys.readouterr()
    return SimpleNamespace(returncode=exit_.value.code, stdout=cap.out, stderr=cap.err)


def _streamed(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, data) of every message a streaming reader gets from `path` before the
    first bad record, in file order."""
    channels, out = {}, []
    with open(path, "rb") as f:
        try:
            for r in StreamReader(f, validate_crcs=True).records:
                if type(r).__name__ == "Channel":
                    channels[r.id] = r.topic
                elif type(r).__name__ == "Message":
                    out.append((channels[r.channel_id], r.log_time, r.data))
        except Exception:  # the cut: what was read up to here is what counts
            pass
    return out


def _indexed(path: Path) -> list[tuple[str, int, bytes]]:
    """The same through the seeking reader, which reads the footer and summary first (as a viewer)."""
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None and summary.chunk_indexes
        msgs = [(ch.topic, m.log_time, m.data) for _, ch, m in reader.iter_messages(log_time_order=False)]
        assert summary.statistics.message_count == len(msgs)
    return msgs


def _recording(path: Path, n: int = 400) -> None:
    with Recorder(path, metadata={"scenario": "tiny"}, vehicles=["uav0"]) as rec:
        for i in range(n):
            rec.raw("uav0", "rx", os.urandom(40), t=1_700_000_000 + i * 0.01)
            rec.json(
                "/controller/queues",
                {"slot": i, "queue_wh": [0.5], "energy_wh": [1.0], "budget_wh": 2.0},
                t=1_700_000_000 + i * 0.01,
            )
            if i == n // 2:
                rec._writer.flush()  # two chunks: a cut in the second keeps the first


def test_truncated_file_recovers_every_whole_chunk(capsys, tmp_path):
    whole = tmp_path / "whole.mcap"
    _recording(whole)
    data = whole.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.8)])  # inside the second chunk (or the summary)
    flushed = _streamed(cut)
    assert 0 < len(flushed) < 800

    proc = _cli(capsys, "recover", str(cut))
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "cut.recovered.mcap"
    assert proc.stdout.strip() == str(out) and "read up to" in proc.stderr
    assert _indexed(out) == flushed
    s = summarise(out)
    assert s["complete"] and s["metadata"] == {"rescue-ctl": {"scenario": "tiny"}}


def test_complete_file_is_copied_whole(capsys, tmp_path):
    whole = tmp_path / "whole.mcap"
    _recording(whole, n=50)
    out = tmp_path / "copy.mcap"
    proc = _cli(capsys, "recover", str(whole), "--out", str(out))
    assert proc.returncode == 0 and "was complete" in proc.stderr
    assert _indexed(out) == _streamed(whole) and len(_streamed(whole)) == 100


@pytest.mark.parametrize(
    "content, words",
    [
        (b"", "not an MCAP recording (an empty file)"),
        (b"PK\x03\x04 a zip file, not a recording" * 10, "not an MCAP recording (no MCAP magic"),
        (b"\x89MCAP0\r\n", "nothing recoverable"),
        (b"\x89MCAP0\r\n" + b"\xff" * 64, "nothing recoverable"),
    ],
)
def test_bad_input_is_exit_2_with_one_line(capsys, tmp_path, content, words):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    proc = _cli(capsys, "recover", str(bad))
    assert proc.returncode == 2 and words in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "bad.recovered.mcap").exists() and not list(tmp_path.glob("*.part"))


def test_existing_out_and_missing_file_are_exit_2(capsys, tmp_path):
    whole = tmp_path / "whole.mcap"
    _recording(whole, n=10)
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"keep me")
    proc = _cli(capsys, "recover", str(whole), "--out", str(taken))
    assert proc.returncode == 2 and "already exists" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert taken.read_bytes() == b"keep me"
    proc = _cli(capsys, "recover", str(tmp_path / "none.mcap"))
    assert proc.returncode == 2 and "no such file" in proc.stderr


@pytest.mark.slow
@pytest.mark.interop
def test_kill_9_of_a_real_run_recovers_every_flushed_message(capsys, tmp_path):
    """A real `rescue-ctl run --sitl` (controller and its SITL child in one process group), killed
    with SIGKILL once slot 0's decisions are on disk: the cut file has no footer, its recovery
    opens in a seeking reader with every message the streaming reader got from the cut file."""
    record = tmp_path / "killed.mcap"
    base = free_port_block(above=4, below=10)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "run",
            "--sitl",
            "--scenario",
            "tiny",
            "--policy",
            "greedy",
            "--speedup",
            "20",
            "--base-port",
            str(base),
            "--gcs",
            "none",
            "--record",
            str(record),
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        process_group=0,
    )
    try:
        deadline = time.monotonic() + 180
        while not (record.exists() and summarise(record)["decisions"] >= 1):
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, "no decision flushed in 180 s"
            time.sleep(0.5)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the run and its SITL child, by their group id
        proc.wait(30)
    cut = summarise(record)
    assert not cut["complete"]
    flushed = _streamed(record)
    with open(record, "rb") as f:
        try:
            summary = SeekingReader(f).get_summary()
        except Exception:  # the reader's own errors for a file without a footer
            summary = None
    assert summary is None  # what a viewer, which reads the footer first, cannot open

    res = _cli(capsys, "recover", str(record), "--out", str(tmp_path / "whole.mcap"))
    assert res.returncode == 0, res.stderr
    msgs = _indexed(tmp_path / "whole.mcap")
    assert msgs == flushed and len(msgs) == cut["messages"]
    topics = {t for t, _, _ in msgs}
    assert {"/mavlink/raw", "/controller/decisions", "/tf", "/scene", "/events"} <= topics
    assert summarise(tmp_path / "whole.mcap")["decisions"] == cut["decisions"]
