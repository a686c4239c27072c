"""The command line as a user meets it: real subprocesses, exit codes, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from controller.learning.evaluate import evaluate
from sitl.model.scenario import PRESETS, load


def cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "controller.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def _one_line_error(result: subprocess.CompletedProcess) -> str:
    assert result.returncode == 2, result.stderr
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    return lines[0]


@pytest.mark.parametrize(
    "body, expect",
    [
        ("[uav]\ncount = 3\nspeed = 30.0\n", ["uav.speed", "unknown key", "v_max"]),
        ('[uav]\ncount = "three"\n', ["uav.count", '"three"', "integer"]),
        ("[uav]\nv_max = -5.0\n", ["uav.v_max", "-5.0", "greater than 0"]),
        ("[uav]\ncount = 0\n", ["uav.count", "0", "greater than or equal to 1"]),
        ("[uav]\ncount = 20\n", ["uav.count = 20", "subareas.count = 15"]),
        ("[uav]\ntx_power_w = [0.2, 0.1]\n", ["uav.tx_power_w", "low end 0.2 exceeds high end 0.1"]),
        ("[ger]\ncompute_hz = [-1.0, 5e12]\n", ["ger.compute_hz", "≥ 0"]),
        ('[episode]\nlatency_mode = "fast"\n', ["episode.latency_mode", "'sum' or 'parallel'"]),
        ("[[uav]]\n", ["uav"]),
        ("not toml = = 1\n", ["not valid TOML"]),
    ],
)
@pytest.mark.slow
def test_validate_rejects_bad_files(tmp_path: Path, body: str, expect: list[str]):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    line = _one_line_error(cli("scenario", "validate", str(path)))
    assert str(path) in line
    for fragment in expect:
        assert fragment in line, line


def test_validate_accepts_a_good_file(tmp_path: Path):
    # A path longer than rich's 80-column default must not split the line.
    folder = tmp_path / ("long-folder-name-" * 6)
    folder.mkdir()
    path = folder / "ok.toml"
    path.write_text('base = "large"\nname = "mine"\n[episode]\nlatency_weight = 2.0\n')
    result = cli("scenario", "validate", str(path))
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == [f"{path}: ok (mine, digest {result.stdout.split()[-1]}"]


@pytest.mark.slow
@pytest.mark.parametrize("name", PRESETS)
def test_show_prints_every_preset_resolved(name: str):
    result = cli("scenario", "show", name)
    assert result.returncode == 0, result.stderr
    assert f'name = "{name}"' in result.stdout
    assert f"K_max {load(name).k_max}" in result.stdout


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["evaluate", "--policy", "bogus"], "policy 'bogus'"),
        (["evaluate", "--episodes", "0"], "--episodes = 0"),
        (["evaluate", "--episodes", "ten"], "'--episodes'"),
        (["evaluate", "--scenario", "nowhere.toml"], "no such file"),
        (["evaluate", "--policy", "nowhere.pt"], "nor a checkpoint file"),
        (["evaluate", "--no-such-flag"], "--no-such-flag"),
        (["scenario", "show", "missing-preset"], "not a preset"),
    ],
)
@pytest.mark.slow
def test_bad_flags_exit_2_with_one_line(args, fragment):
    line = _one_line_error(cli(*args))
    assert fragment in line, line


def test_local_latency_matches_the_closed_form():
    """Local-only mean latency = E[D]·E[C]/f_u = 38.5 s (closed form) within its 95 % interval."""
    result = cli("evaluate", "--policy", "local", "--scenario", "default", "--episodes", "200", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    lat = report["metrics"]["latency_s"]
    lo, hi = lat["ci95"]
    scn = load("default")
    mean_d = sum(scn.tasks.data_bytes) / 2 * 8
    mean_c = sum(scn.tasks.intensity_cycles_per_bit) / 2
    expected = mean_d * mean_c / scn.uav.compute_hz
    assert expected == pytest.approx(38.5)
    assert lo <= expected <= hi, (lo, hi)
    assert hi - lo < 3.0  # the interval is informative, not vacuous
    assert report["failures"] == 0
    assert report["metrics"]["completion_rate"]["mean"] == 1.0


def test_p3_cost_orders_oracle_greedy_random_on_paper_fig9():
    scn = load("paper-fig9")
    cost = {
        p: evaluate(scn, p, episodes=64, seed=1)["metrics"]["p3_cost"]["mean"] for p in ("oracle", "greedy", "random")
    }
    assert cost["oracle"] <= cost["greedy"] <= cost["random"], cost


@pytest.mark.parametrize("policy", ["greedy", "random"])
def test_evaluate_does_not_depend_on_batching(policy):
    scn = load("tiny")
    a = evaluate(scn, policy, episodes=12, seed=5, batch=12)
    b = evaluate(scn, policy, episodes=12, seed=5, batch=5)
    assert a["metrics"] == b["metrics"]


@pytest.mark.slow
def test_evaluate_table_output():
    result = cli("evaluate", "--policy", "nearest", "--scenario", "tiny", "--episodes", "8")
    assert result.returncode == 0, result.stderr
    assert "mean task latency" in result.stdout
    assert "95 % interval" in result.stdout


@pytest.mark.slow
def test_bench_quick_prints_ratios():
    result = cli("bench", "--quick", "--json")
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)["figures"]
    names = [f["name"] for f in figures]
    assert any("env throughput paper-fig9" in n for n in names)
    assert any("area selection" in n for n in names)
    for needle in ("SITL real-time factor", "MAVLink frames handled", "MCAP recorder throughput", "recording overhead"):
        assert any(needle in n for n in names), (needle, names)
    for f in figures:
        assert f["ratio"] > 0 and f["value"] > 0 and f["anchor"] > 0


@pytest.mark.slow
def test_experiment_fig10_writes_its_files(tmp_path: Path):
    result = cli("experiment", "fig10", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    for name in ("fig10.png", "fig10.csv", "fig10.md"):
        assert (tmp_path / name).is_file()
        assert str(tmp_path / name) in result.stdout
    assert (tmp_path / "fig10.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_experiment_unknown_figure_is_exit_2():
    line = _one_line_error(cli("experiment", "fig99"))
    assert "fig99" in line and "fig5" in line


def test_the_run_summary_tells_lost_from_re_admitted_and_a_lost_uav_had_no_task(capsys):
    """What `rescue-ctl run` prints of a run with a fault: a UAV lost before a slot has no task in
    it, a UAV lost and heard again is named as such, and the slot model's column says it has no faults."""
    from controller.cli.run import _print_run
    from controller.live.runner import RunResult
    from controller.live.slots import LiveSummary, SlotRecord

    def record(slot, alive, status):
        return SlotRecord(
            slot,
            [3, 4],
            [0, 1],
            ["local", "ger2"],
            [1.0, 0.5],
            [10.0, None],
            [True, False],
            [1.0, 0.0],
            [0.0, 0.0],
            alive,
            status,
            ["", "uav lost"],
        )

    slots = [record(0, [True, True], ["completed", "completed"]), record(1, [True, False], ["completed", "none"])]
    lost = {"uav1": {"slot": 1, "silent_s": 2.0}, "uav0": {"slot": 0, "silent_s": 2.0, "readmitted_slot": 1}}
    summary = LiveSummary("tiny", "greedy", 0, slots, lost, 1.0, {}, {}, 100.0)
    _print_run(RunResult(summary, "x.mcap", {}, []), json_out=False, faults=True)
    out = capsys.readouterr().out
    assert "slot model s: the same episode in the slot model, without the --fail faults" in out
    assert "no task" in out
    assert "; lost: uav1 (slot 1); lost and re-admitted: uav0 (slot 0, back at slot 1)" in out


def test_autopilots_slower_than_the_speed_up_asked_are_named():
    from controller.cli.run import _slow_autopilots

    assert (
        _slow_autopilots([4.9, 3.1, float("nan")], 5.0)
        == "autopilot clocks slower than the speed-up asked (5×): uav1 3.1×"
    )
    assert _slow_autopilots([4.9, 4.6], 5.0) == ""
    assert _slow_autopilots([1.0], None) == ""  # run --connect: the speed-up is the SITL's own
