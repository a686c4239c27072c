"""What the commands report: training's progress where stderr is not a terminal and a resume of a
finished run, the intervals of shares of tasks, the bench's targets, and the two files of one
training run acting alike."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from controller.bench.figures import target_met
from controller.learning.evaluate import PROPORTIONS, evaluate, proportion_interval
from controller.learning.train import train
from sitl.model.scenario import load


def cli(*args: str) -> subprocess.CompletedProcess:
    """The command with stdout and stderr captured: pipes, not a terminal."""
    return subprocess.run([sys.executable, "-m", "controller.cli", *args], capture_output=True, text=True, timeout=300)


def test_train_off_a_terminal_prints_progress_lines_and_a_finished_resume_says_so(tmp_path: Path):
    out = tmp_path / "run"
    args = ("train", "--algo", "maddpg", "--scenario", "tiny", "--episodes", "8", "--worlds", "2", "--out", str(out))
    r = cli(*args)
    assert r.returncode == 0, r.stderr
    lines = [line for line in r.stderr.splitlines() if line.startswith("train maddpg on tiny: ")]
    # an iteration is 2 of 8 episodes: a line at each (every tenth passed), the last at 8/8
    done = [line.split(": ")[1].split(" episodes")[0] for line in lines]
    assert done == ["2/8", "4/8", "6/8", "8/8"], lines
    assert all("last P3 cost" in line and line.endswith(" s") for line in lines)

    before = {p.name: p.read_bytes() for p in out.iterdir()}
    r = cli(*args, "--resume")
    assert r.returncode == 0, r.stderr
    assert "None" not in r.stdout and "nan" not in r.stdout
    assert "already holds a complete run of maddpg on tiny: 8 episodes" in r.stdout
    assert "last P3 cost " in r.stdout
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing rewritten


def test_a_resumed_run_counts_its_progress_from_the_checkpoint(tmp_path: Path):
    out = tmp_path / "run"
    base = ("train", "--algo", "maddpg", "--scenario", "tiny", "--worlds", "2", "--out", str(out))
    assert cli(*base, "--episodes", "4").returncode == 0
    r = cli(*base, "--episodes", "6", "--resume")
    assert r.returncode == 0, r.stderr
    assert "train maddpg on tiny: 6/6 episodes (resumed), last P3 cost" in r.stderr and "2/6" not in r.stderr
    assert "trained maddpg on tiny: 6 episodes" in r.stdout


def test_checkpoint_and_policy_file_of_one_hg_maddpg_run_evaluate_alike(tmp_path: Path):
    """checkpoint.pt also holds the generator state where training stopped; the diffusion actor
    must not draw its DDPM chain's noise from it, or the two files act differently."""
    scn = load("tiny")
    train("hg-maddpg", scn, episodes=8, seed=1, out=tmp_path, worlds=4)
    reports = [
        evaluate(scn, str(tmp_path / name), episodes=6, seed=2, batch=3) for name in ("policy.pt", "checkpoint.pt")
    ]
    for r in reports:
        r.pop("policy")
    assert reports[0] == reports[1]


def test_shares_of_tasks_have_intervals_within_0_and_1():
    # 4 episodes of `nearest` on tiny (seed 0): per-episode rates 1/3, 1/6, 1, 2/3, whose Student-t
    # interval is [−0.05, 1.13]
    report = evaluate(load("tiny"), "nearest", episodes=4, seed=0)
    assert PROPORTIONS == ("completion_rate",)
    m = report["metrics"]["completion_rate"]
    lo, hi = m["ci95"]
    assert 0.0 <= lo < m["mean"] < hi <= 1.0
    successes = report["tasks"] - report["failures"]
    assert m["mean"] == pytest.approx(successes / report["tasks"])
    assert [lo, hi] == proportion_interval(successes, report["tasks"])
    # every other metric keeps its Student-t interval over the episodes
    lat = report["metrics"]["latency_s"]
    assert lat["n"] == 4 and lat["ci95"][0] < lat["mean"] < lat["ci95"][1]


def test_proportion_interval_is_wilsons():
    z = 1.959963984540054
    for k, n in ((0, 20), (3, 24), (250, 300), (300, 300)):
        p = k / n
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
        lo, hi = proportion_interval(k, n)
        assert lo == pytest.approx(centre - half, abs=1e-12) and hi == pytest.approx(centre + half, abs=1e-12)
        assert 0.0 <= lo <= p <= hi <= 1.0


@pytest.mark.parametrize(
    "target, value, ratio, met",
    [
        ("≥ 20×", 1.0, 25.0, True),
        ("≥ 20×", 1.0, 19.9, False),
        ("≥ 20×, ≥ 200000/s", 265_000.0, 106.8, True),
        ("≥ 20×, ≥ 200000/s", 150_000.0, 106.8, False),
        ("≤ 2×", 1.6, 1.05, True),
        ("≥ 3×", 18.9, 1.42, False),
        ("≥ 100× real time", 447.0, 194.0, True),
        ("≥ 0.8×", 423_000.0, 1.16, True),
        ("≤ 5 % of wall time", 0.3, 0.003, True),
        ("≤ 5 % of wall time", 6.0, 0.06, False),
        ("report (lower is better)", 2.1, 2.58, None),
        ("report (anchor: bare pymavlink parse)", 1.0, 0.59, None),
    ],
)
def test_bench_says_whether_a_target_is_met(target, value, ratio, met):
    assert target_met({"target": target, "value": value, "ratio": ratio}) is met


def test_every_bench_target_is_read():
    """Each target the bench's figures carry is one `target_met` reads: a bound or a report."""
    sources = [Path(p) for p in ("controller/bench/figures.py", "sitl/bench.py", "mavlink_bridge/recorder_bench.py")]
    root = Path(__file__).resolve().parents[1]
    targets = []
    for src in sources:
        for line in (root / src).read_text().splitlines():
            if line.strip().startswith('"target": "'):
                targets.append(line.split('"target": "')[1].split('"')[0])
    assert len(targets) >= 8
    for t in targets:
        verdict = target_met({"target": t, "value": 1.0, "ratio": 1.0})
        assert (verdict is None) == t.startswith("report"), t


def test_every_command_option_is_in_the_readme_table():
    """Each option of each command (its --help) appears in that command's rows of README.md's table."""
    import re

    import click
    import typer

    from controller.cli.app import app

    root = typer.main.get_command(app)
    rows = [line for line in (Path(__file__).resolve().parents[1] / "README.md").read_text().splitlines()]
    rows = [line for line in rows if line.startswith("| `rescue-ctl ")]

    def commands(group, name, ctx):
        for sub in group.list_commands(ctx):
            cmd = group.get_command(ctx, sub)
            if isinstance(cmd, click.Group):
                yield from commands(cmd, f"{name} {sub}", click.Context(cmd, parent=ctx))
            else:
                yield f"{name} {sub}", cmd

    missing = []
    for name, cmd in commands(root, "rescue-ctl", click.Context(root)):
        mine = [r for r in rows if r.startswith(f"| `{name} ") or r.startswith(f"| `{name}`")]
        assert mine, name
        for param in cmd.params:
            for opt in param.opts:
                if opt.startswith("--") and opt != "--help":
                    if not any(re.search(re.escape(opt) + r"(?![\w-])", r) for r in mine):
                        missing.append(f"{name} {opt}")
    assert missing == []
