"""The experiment figures (SPEC §12): real runs at a tiny budget, checked through their files."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from controller.decision.env import RescueEnv
from controller.experiments.figures import (
    EVAL_SEED_OFFSET,
    EXPERIMENTS,
    LABELS,
    METHODS,
    PANELS,
    Budget,
    reward_of,
    run_experiment,
)
from controller.learning.evaluate import evaluate
from controller.policy.baselines import make_policy
from sitl.model.scenario import load

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TINY = Budget(train_episodes=16, eval_episodes=8, worlds=16, checkpoints=2, quick=True)


def _rows(path: Path) -> tuple[list[str], list[dict]]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def _check_files(paths: list[Path], out: Path, fig: str) -> None:
    assert paths == [out / f"{fig}.png", out / f"{fig}.csv", out / f"{fig}.md"]
    png = paths[0].read_bytes()
    assert png[:8] == PNG_MAGIC and len(png) > 10_000


@pytest.fixture(scope="module")
def fig9(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig9")
    return out, run_experiment("fig9", out, quick=True, seeds=1, budget=TINY, log=lambda s: None)


@pytest.mark.slow
def test_fig9_files(fig9):
    out, paths = fig9
    _check_files(paths, out, "fig9")
    columns, rows = _rows(paths[1])
    for col in (
        "panel",
        "parameter",
        "setting",
        "method",
        "seed",
        "eval_seed",
        "train_episodes",
        "latency_s",
        "latency_s_lo",
        "latency_s_hi",
        "completion_rate",
        "n",
    ):
        assert col in columns
    expected = {
        (panel, sweep.show(v), m, "0")
        for panel, sweep in zip("abc", PANELS["fig9"])
        for v in sweep.quick_values
        for m in METHODS
    }
    got = [(r["panel"], r["setting"], r["method"], r["seed"]) for r in rows]
    assert len(got) == len(set(got)) == len(expected)  # one row per (setting, method, seed)
    assert set(got) == expected
    for r in rows:
        assert r["eval_seed"] == str(EVAL_SEED_OFFSET)
        assert int(r["n"]) == TINY.eval_episodes
        assert 0.0 <= float(r["completion_rate"]) <= 1.0
        lat, lo, hi = float(r["latency_s"]), float(r["latency_s_lo"]), float(r["latency_s_hi"])
        assert 0.0 < lat and lo <= lat <= hi
        assert (r["train_episodes"] == str(TINY.train_episodes)) == (r["method"] in ("hg-maddpg", "maddpg", "mappo"))
    md = paths[2].read_text()
    for m in METHODS:
        assert f"| {LABELS[m]} " in md or f" {LABELS[m]} |" in md
    assert "20.35" in md and "12.56" in md and "HG-MADDPG vs MADDPG" in md
    # The relative differences average the 4 distinct scenarios (the base setting counts once).
    summary = [ln for ln in md.splitlines() if ln.startswith("| HG-MADDPG vs ")]
    assert len(summary) == 2 and all(ln.rstrip().endswith("| 4 |") for ln in summary)


@pytest.mark.slow
def test_fig9_base_setting_is_one_run(fig9):
    """The base setting recurs in all three panels: trained once, the same numbers everywhere."""
    out, paths = fig9
    _, rows = _rows(paths[1])
    base = {"a": "10", "b": "75", "c": "125"}  # paper-fig9's own f_j^max top, J, data size top
    by_method: dict[str, set] = {}
    for r in rows:
        if base[r["panel"]] == r["setting"]:
            by_method.setdefault(r["method"], set()).add((r["latency_s"], r["completion_rate"]))
    assert set(by_method) == set(METHODS)
    assert all(len(v) == 1 for v in by_method.values())
    # 4 distinct scenarios (base, 5 TFLOPS, 150 GERs, 50 GB) × 3 learned methods × 1 seed.
    assert len([d for d in (out / "runs").iterdir() if (d / "run.json").is_file()]) == 4 * 3
    assert all((d / "policy.pt").is_file() for d in (out / "runs").iterdir())


def test_fig10_files(tmp_path):
    paths = run_experiment("fig10", tmp_path, quick=True, seeds=1, log=lambda s: None)
    _check_files(paths, tmp_path, "fig10")
    columns, rows = _rows(paths[1])
    scn = load("fig10")
    u, slots = scn.uav.count, scn.episode.slots
    assert {"uav", "slot", "area", "served_by", "end_x", "end_y", "path"} <= set(columns)
    assert len(rows) == u * slots
    # U·I = B here, so the Hungarian selection visits every subarea exactly once (S24).
    assert sorted(int(r["area"]) for r in rows) == list(range(scn.subareas.count))
    for r in rows:
        assert 0 <= float(r["end_x"]) <= scn.zone.width_m and 0 <= float(r["end_y"]) <= scn.zone.height_m
        assert float(r["distance_m"]) <= scn.uav.v_max * scn.episode.slot_s + 1e-6
    md = paths[2].read_text()
    assert "Fig. 10" in md and md.count("\n| ") >= u * slots


def test_reward_from_p3_cost_matches_episode_reward():
    """−p3_cost·I/U (fig5's heuristic lines) is the episode return train.py logs, by a second route."""
    scn = load("tiny")
    episodes, seed = 8, 3
    env = RescueEnv(scn, episodes, seed)
    policy = make_policy("greedy", seed, 0)
    ret = np.zeros(episodes)
    while True:
        r = env.step(policy(env.context()))
        ret += r.reward.mean(axis=1)
        if r.done:
            break
    report = evaluate(scn, "greedy", episodes, seed)
    assert reward_of(report["metrics"], scn)["mean"] == pytest.approx(ret.mean(), rel=1e-9)


def test_unknown_experiment(tmp_path):
    assert EXPERIMENTS == ("fig5", "fig6", "fig7", "fig8", "fig9", "fig10")
    with pytest.raises(ValueError, match="fig11"):
        run_experiment("fig11", tmp_path, quick=True, seeds=1)


@pytest.mark.parametrize(
    "fig, budget",
    [
        ("fig5", TINY),
        ("fig6", TINY),
        ("fig8", TINY),
        ("fig7", Budget(train_episodes=32, eval_episodes=8, worlds=16, checkpoints=2, quick=True)),
    ],
)
@pytest.mark.slow
def test_training_figures_write_their_files(fig, budget, tmp_path):
    paths = run_experiment(fig, tmp_path, quick=True, seeds=1, budget=budget, log=lambda s: None)
    _check_files(paths, tmp_path, fig)
    columns, rows = _rows(paths[1])
    assert {"method", "seed"} <= set(columns) and rows
    methods = {r["method"] for r in rows}
    assert methods == ({"hg-maddpg", *METHODS[3:]} if fig == "fig6" else set(METHODS))
    assert {r["seed"] for r in rows} == {"0"}
    md = paths[2].read_text()
    assert all(LABELS[m] in md for m in methods)
    if fig == "fig7":  # one change of energy per run: between the two evaluations
        deltas = [r for r in rows if r["queuing_energy_wh"] not in ("",)]
        assert len(deltas) == 4 * 2 * 3  # panels × quick settings × learned methods (1 seed)
        tight = [r for r in rows if r["parameter"] == "latency_weight_tight"]
        assert {r["method"] for r in tight} == set(METHODS)
        assert "tight-energy" in md and "latency (s)" in md
