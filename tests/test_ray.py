"""Independent runs on Ray (`experiment --ray`, `sweep --ray`): the same results as the
sequential path, a two-node cluster on this machine, retry of a failing run, Ctrl-C, bad input."""

from __future__ import annotations

import filecmp
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from ports import free_port_block

from controller.experiments.figures import Budget, run_experiment

pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parent.parent
RAY = Path(sys.executable).parent / "ray"
TINY = Budget(train_episodes=16, eval_episodes=8, worlds=16, checkpoints=2, quick=True)
SMALL_SWEEP = ("--episodes", "16", "--eval-episodes", "4")


def cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "controller.cli", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


@pytest.mark.slow
@pytest.mark.interop
def test_fig9_on_ray_writes_what_the_sequential_path_writes(tmp_path):
    ray_log: list[str] = []
    run_experiment("fig9", tmp_path / "ray", quick=True, seeds=1, budget=TINY, log=ray_log.append, ray="local")
    run_experiment("fig9", tmp_path / "seq", quick=True, seeds=1, budget=TINY, log=lambda s: None)
    for name in ("fig9.csv", "fig9.md"):
        assert filecmp.cmp(tmp_path / "ray" / name, tmp_path / "seq" / name, shallow=False), name
    assert any(line.startswith("fig9: ") and "runs on Ray" in line for line in ray_log)
    assert not [line for line in ray_log if line.startswith("  training")]  # the driver trained nothing
    # the run cache decides: a second --ray run of the same figure trains nothing (it evaluates again,
    # as the sequential path does) and writes the same files
    again: list[str] = []
    run_experiment("fig9", tmp_path / "ray", quick=True, seeds=1, budget=TINY, log=again.append, ray="local")
    assert any("runs on Ray" in line and "0 to train" in line for line in again), again
    assert filecmp.cmp(tmp_path / "ray" / "fig9.csv", tmp_path / "seq" / "fig9.csv", shallow=False)


def _node_args(base: int) -> list[str]:
    """Every port a Ray node opens, from a block of its own (two nodes share this machine)."""
    return [
        "--node-manager-port",
        str(base + 1),
        "--object-manager-port",
        str(base + 2),
        "--dashboard-agent-listen-port",
        str(base + 3),
        "--dashboard-agent-grpc-port",
        str(base + 4),
        "--runtime-env-agent-port",
        str(base + 5),
        "--metrics-export-port",
        str(base + 6),
        "--min-worker-port",
        str(base + 10),
        "--max-worker-port",
        str(base + 39),
        "--num-cpus",
        "1",
        "--disable-usage-stats",
    ]


def _stop_nodes(temp_dir: str) -> None:
    """Stop the processes of our nodes only (`ray stop` would stop every Ray on the machine):
    those whose command line names our temp dir, and their children."""

    def ours() -> list[int]:
        pids = []
        for proc in Path("/proc").iterdir():
            if proc.name.isdigit():
                try:
                    if temp_dir.encode() in (proc / "cmdline").read_bytes():
                        pids.append(int(proc.name))
                except OSError:
                    continue
        kids = []
        for proc in Path("/proc").iterdir():
            if proc.name.isdigit():
                try:
                    ppid = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
                except (OSError, IndexError, ValueError):
                    continue
                if ppid in pids:
                    kids.append(int(proc.name))
        return sorted(set(pids + kids))

    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in ours():
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 5
        while ours() and time.monotonic() < deadline:
            time.sleep(0.2)
    assert not ours()


@pytest.mark.slow
@pytest.mark.interop
def test_two_node_cluster_runs_a_sweep_and_retries_a_failing_run(tmp_path):
    temp_dir = tempfile.mkdtemp(prefix="rt", dir="/tmp")  # short: Ray's socket paths are bounded
    head, second = free_port_block(above=50, kind=socket.SOCK_STREAM), None
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_USAGE_STATS_ENABLED": "0"}
    try:
        subprocess.run(
            [
                str(RAY),
                "start",
                "--head",
                "--port",
                str(head),
                "--temp-dir",
                temp_dir,
                "--include-dashboard=false",
                "--dashboard-port",
                str(head + 7),
                "--ray-client-server-port",
                str(head + 8),
                *_node_args(head),
            ],
            env=env,
            check=True,
            capture_output=True,
            timeout=120,
        )
        second = free_port_block(above=50, kind=socket.SOCK_STREAM)
        subprocess.run(
            [str(RAY), "start", "--address", f"127.0.0.1:{head}", "--temp-dir", temp_dir, *_node_args(second)],
            env=env,
            check=True,
            capture_output=True,
            timeout=120,
        )
        out = tmp_path / "sweep"
        # demo_pretrain without demonstrations passes the config and fails when training starts
        r = cli(
            "sweep",
            "--seeds",
            "0-1",
            "--set",
            "demo_pretrain=4,0",
            *SMALL_SWEEP,
            "--out",
            str(out),
            "--ray",
            f"127.0.0.1:{head}",
        )
        assert "4 runs on Ray (2 CPUs): 4 to train" in r.stderr, r.stderr
        assert r.returncode == 1, r.stderr
        failing = [ln for ln in r.stderr.splitlines() if "failed:" in ln]
        assert len(failing) == 2 and all(
            "retrying once" in ln and "demo_pretrain needs demonstrations" in ln for ln in failing
        ), r.stderr
        assert r.stderr.count("failed again") == 2
        rows = (out / "sweep.csv").read_text().splitlines()
        assert sorted((row.split(",")[0], row.split(",")[4]) for row in rows[1:]) == [
            ("0", "done"),
            ("0", "done"),
            ("4", "failed"),
            ("4", "failed"),
        ]
        done = [row.split(",")[3] for row in rows[1:] if ",done," in row]
        assert all(
            (out / "runs" / d / "run.json").is_file() and (out / "runs" / d / "policy.pt").is_file() for d in done
        )
        assert "| demo_pretrain=0 |" in (out / "sweep.md").read_text()
        # a driver of another version of the project: refused before any run, nothing written
        copy = tmp_path / "copy"
        copy.mkdir()
        for pkg in ("controller", "sitl", "policies", "mavlink_bridge"):
            subprocess.run(["cp", "-r", str(ROOT / pkg), str(copy)], check=True)
        other = subprocess.run(
            [
                sys.executable,
                "-m",
                "controller.cli",
                "sweep",
                *SMALL_SWEEP,
                "--out",
                str(tmp_path / "other"),
                "--ray",
                f"127.0.0.1:{head}",
            ],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=tmp_path,
            env={**os.environ, "PYTHONPATH": str(copy)},
        )
        assert other.returncode == 2, other.stderr
        assert "this driver" in other.stderr.strip().splitlines()[-1]
        assert not (tmp_path / "other").exists()
    finally:
        _stop_nodes(temp_dir)


@pytest.mark.slow
@pytest.mark.interop
def test_ctrl_c_cancels_the_sweep_and_keeps_finished_runs(tmp_path):
    out = tmp_path / "sweep"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "sweep",
            "--seeds",
            "0-19",
            "--episodes",
            "32",
            "--eval-episodes",
            "4",
            "--out",
            str(out),
            "--ray",
        ],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        cwd=ROOT,
        # as a terminal's foreground job: a shell without job control starts
        # background jobs (and so this test's children) with SIGINT ignored
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    lines = []
    try:
        for line in proc.stderr:
            lines.append(line)
            if line.startswith("  done "):
                break
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    log = "".join(lines) + rest
    assert proc.returncode == 130, log
    assert "interrupted: cancelled" in log
    kept = [d for d in (out / "runs").iterdir() if (d / "run.json").is_file()]
    assert 1 <= len(kept) < 20
    assert not [
        d for d in (out / "runs").iterdir() if not d.name.endswith(".partial") and not (d / "run.json").is_file()
    ]


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, words",
    [
        (("--set", "lr_actor=1e-4,,x"), "no empty value"),
        (("--set", "lr_actor=1e-4,x"), "takes a float"),
        (("--seeds", "0-x"), "--seeds"),
        (("--ray", "127.0.0.1:1"), "no Ray cluster answers"),
    ],
)
def test_sweep_bad_input_is_one_line_before_any_run(tmp_path, args, words):
    r = cli("sweep", *args, "--out", str(tmp_path / "o"), timeout=60)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and words in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_experiment_unreachable_address_is_exit_2(tmp_path):
    r = cli("experiment", "fig9", "--quick", "--ray", "127.0.0.1:1", "--out", str(tmp_path / "o"), timeout=60)
    assert r.returncode == 2 and "no Ray cluster answers at 127.0.0.1:1" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_bare_ray_option_means_a_local_ray():
    from controller.experiments.distributed import is_address

    assert all(is_address(a) for a in ("local", "auto", "ray://10.0.0.1:10001", "head:6379"))
    assert not any(is_address(a) for a in ("--quick", "fig9", "x:y"))


@pytest.mark.slow
def test_a_terminal_sees_one_bar_with_running_done_and_failed_counts(tmp_path):
    """On a terminal (a pseudo-terminal here) the sweep draws its progress bar on stderr."""
    import pty

    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "sweep",
            "--seeds",
            "0-1",
            "--episodes",
            "4",
            "--eval-episodes",
            "2",
            "--scenario",
            "tiny",
            "--out",
            str(tmp_path / "o"),
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=slave,
        cwd=ROOT,
        env={**os.environ, "COLUMNS": "160", "TERM": "xterm"},
    )
    os.close(slave)
    screen = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        screen += chunk
    os.close(master)
    assert proc.wait(timeout=120) == 0, screen.decode(errors="replace")[-2000:]
    text = screen.decode(errors="replace")
    assert "2/2" in text and "running 0 · done 2 · failed 0" in text, text[-2000:]
