"""`--autopilot px4` refuses what PX4 cannot fly, before anything starts: exit 2 and one line.

In process (`controller.cli.app.main`, as tests/test_bad_input.py does) except where a PX4 has to be
started to find out (a build that does not start, an instance's port in use).
"""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest
from px4_build import SHARED, px4_build

from controller.cli.app import main


def _refused(args: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_:
        main(args)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert exit_.value.code == 2 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture
def no_build(tmp_path):
    return tmp_path / "not-px4"


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["sitl", "--autopilot", "betaflight"], "use one of builtin, px4, px4-external, ardupilot, ardupilot-external"),
        (["sitl", "--px4", "{nb}"], "--px4 applies to --autopilot px4"),
        (["sitl", "--autopilot", "px4", "--scenario", "px4-tiny", "--px4", "{nb}"], "no PX4 SITL build there"),
        (["sitl", "--autopilot", "px4", "--scenario", "tiny", "--px4", str(SHARED)], "beyond a PX4 quad"),
        (
            ["sitl", "--autopilot", "px4", "--scenario", "px4-tiny", "--speedup", "8", "--px4", str(SHARED)],
            "at most 5× with 2 instances",
        ),
        (
            ["sitl", "--autopilot", "px4", "--scenario", "px4-tiny", "--base-port", "15000", "--px4", str(SHARED)],
            "PX4's own ports",
        ),
        (
            ["sitl", "--autopilot", "px4", "--scenario", "px4-tiny", "--signing-key", "k", "--px4", str(SHARED)],
            "unsigned",
        ),
        (
            ["run", "--sitl", "--autopilot", "px4", "--scenario", "px4-tiny", "--policy", "greedy", "--px4", "{nb}"],
            "no PX4 SITL build there",
        ),
        (
            ["run", "--sitl", "--autopilot", "px4", "--scenario", "tiny", "--policy", "greedy", "--px4", str(SHARED)],
            "use --scenario px4-tiny",
        ),
    ],
)
def test_bad_px4_options_are_one_line_and_exit_2(args, fragment, no_build, capsys, monkeypatch):
    monkeypatch.delenv("RESCUE_PX4_DIR", raising=False)
    line = _refused([a.format(nb=no_build) for a in args], capsys)
    assert fragment in line, line


def test_no_build_named_anywhere_says_where_to_name_one(capsys, monkeypatch):
    monkeypatch.delenv("RESCUE_PX4_DIR", raising=False)
    assert "--px4 DIR or $RESCUE_PX4_DIR" in _refused(["sitl", "--autopilot", "px4", "--scenario", "px4-tiny"], capsys)


@pytest.mark.slow
@pytest.mark.interop
def test_a_build_that_does_not_start_is_refused_and_leaves_nothing(tmp_path):
    """A folder shaped like a PX4 build whose binary fails at once."""
    build = tmp_path / "broken-px4"
    (build / "bin").mkdir(parents=True)
    (build / "etc" / "init.d-posix").mkdir(parents=True)
    (build / "etc" / "init.d-posix" / "rcS").write_text("#!/bin/sh\n")
    px4 = build / "bin" / "px4"
    px4.write_text("#!/bin/sh\necho 'ERROR [px4] this build cannot run here'\nexit 1\n")
    px4.chmod(0o755)
    record = tmp_path / "run.mcap"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "run",
            "--sitl",
            "--autopilot",
            "px4",
            "--px4",
            str(build),
            "--scenario",
            "px4-tiny",
            "--policy",
            "greedy",
            "--gcs",
            "none",
            "--speedup",
            "5",
            "--record",
            str(record),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    # `run` announces itself first; the refusal is then one line: PX4 itself was the thing that could not start
    errors = [ln for ln in lines if not ln.startswith("run: ")]
    assert len(errors) == 1 and "did not start" in errors[0] and "cannot run here" in errors[0], proc.stderr
    assert not record.exists()  # nothing recorded: refused before the recording opened


@pytest.mark.slow
@pytest.mark.interop
def test_an_instance_port_in_use_is_refused(capsys, monkeypatch):
    build = px4_build()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("0.0.0.0", 18571))  # PX4 instance 1's GCS link
    except OSError:
        pytest.skip("udp 18571 is taken on this host already")
    try:
        line = _refused(
            ["sitl", "--autopilot", "px4", "--scenario", "px4-tiny", "--speedup", "5", "--px4", str(build)], capsys
        )
    finally:
        s.close()
    assert "udp port 18571" in line and "in use" in line, line


@pytest.mark.slow
@pytest.mark.interop
def test_a_stopped_instance_leaves_no_files_in_tmp():
    """PX4 makes `/tmp/px4-sock-N` (its command server) and leaves it when stopped: `Px4Sitl.stop()`
    removes it, and the lock file if PX4 made one."""
    import os
    from pathlib import Path

    from sitl.px4 import RUNTIME_FILES, Px4Error, Px4Sitl

    build = px4_build()
    n = int(os.environ.get("RESCUE_PX4_CLI_INSTANCE", "6"))
    sock, lock = (Path(f.format(n=n)) for f in RUNTIME_FILES)
    lock_before = lock.exists()
    sitl = Px4Sitl(build, [(47.397742, 8.545594, 488.0)], speed=5, first_instance=n)
    try:
        sitl.start()
    except Px4Error as exc:
        pytest.skip(f"PX4 instance {n} cannot start here: {exc}")
    try:
        assert sock.exists()  # PX4's own, while it runs
    finally:
        sitl.stop()
    assert not sock.exists()
    assert lock.exists() == lock_before
