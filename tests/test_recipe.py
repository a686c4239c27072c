"""Training recipes: the shipped ones are the runs of the shipped checkpoints; `train --recipe`."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

from controller.learning import recipe
from controller.policy.algorithms import check_config
from policies import checkpoint

CHECKPOINTS = Path(__file__).resolve().parents[1] / "policies" / "checkpoints"


def cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "controller.cli", *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.parametrize("algo", ["hg-maddpg", "maddpg"])
def test_shipped_recipe_is_the_shipped_checkpoints_run(algo):
    """Recipe settings over the config's defaults give the config and run stored in the checkpoint."""
    r = recipe.load(f"shipped-{algo}")
    meta, state = checkpoint.load(CHECKPOINTS / f"{algo}.pt")
    assert r.run["algo"] == meta["algo"] == algo
    assert (r.run["scenario"], r.run["episodes"], r.run["seed"]) == (meta["scenario"], meta["episodes"], meta["seed"])
    assert r.run.get("worlds", 16) == meta["worlds"]
    assert asdict(check_config(algo, r.learner)) == state["learner"]["config"]
    assert r.run["demos"] == "greedy" and r.run["demo_episodes"] == 500
    assert state["learner"]["config"]["actor_shared"] and meta["shape"]["layout"] == [11, 4, 3]


def test_shipped_recipes_listed():
    assert recipe.shipped() == ("shipped-hg-maddpg", "shipped-maddpg")


@pytest.mark.slow
def test_train_with_shipped_recipe_and_overrides(tmp_path):
    """Explicit options and --set override the recipe; the rest of it reaches the checkpoint."""
    out = tmp_path / "run"
    res = cli(
        "train",
        "--recipe",
        "shipped-hg-maddpg",
        "--episodes",
        "16",
        "--demo-episodes",
        "16",
        "--set",
        "demo_pretrain=10",
        "--out",
        str(out),
    )
    assert res.returncode == 0, res.stderr
    assert "trained hg-maddpg on paper-fig9: 16 episodes" in res.stdout
    meta, state = checkpoint.load(out / "policy.pt")
    assert (meta["algo"], meta["scenario"], meta["episodes"], meta["seed"]) == ("hg-maddpg", "paper-fig9", 16, 0)
    expected = {**recipe.load("shipped-hg-maddpg").learner, "demo_pretrain": 10}
    config = state["learner"]["config"]
    assert {k: config[k] for k in expected} == expected
    assert (out / "policy-pretrained.pt").is_file()  # pre-training ran: the recipe's demos were used


BAD = [
    ("missing.toml", None, "no such file, and not a shipped recipe"),
    ("unknown.toml", 'algo = "maddpg"\nepisodez = 10\n', "unknown key 'episodez'"),
    ("type.toml", 'algo = "maddpg"\nepisodes = "many"\n', "episodes = 'many': expected an int"),
    ("learner-key.toml", 'algo = "maddpg"\n[learner]\nbatchsize = 3\n', "learner.batchsize: not a setting of maddpg"),
    (
        "learner-type.toml",
        'algo = "maddpg"\n[learner]\ndemo_q_filter = 1\n',
        "learner.demo_q_filter = 1: expected a bool",
    ),
    ("learner-value.toml", 'algo = "hg-maddpg"\n[learner]\nactor_net = "cnn"\n', "actor_net 'cnn'"),
    ("algo.toml", 'algo = "ppo"\n', "algo must be one of"),
    ("toml.toml", "algo = \n", "not valid TOML"),
]


@pytest.mark.slow
@pytest.mark.parametrize("name, body, expect", BAD, ids=[b[0] for b in BAD])
def test_bad_recipe_is_one_line_exit_2(tmp_path, name, body, expect):
    path = tmp_path / name
    if body is not None:
        path.write_text(body)
    res = cli("train", "--recipe", str(path), "--out", str(tmp_path / "out"), timeout=60)
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert "--recipe" in lines[0] and expect in lines[0], lines[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_unknown_shipped_name_and_mismatched_algo():
    res = cli("train", "--recipe", "shipped-nope", timeout=60)
    assert res.returncode == 2 and "shipped-hg-maddpg, shipped-maddpg" in res.stderr
    res = cli("train", "--recipe", "shipped-hg-maddpg", "--algo", "mappo", timeout=60)
    assert res.returncode == 2 and "not a setting of mappo" in res.stderr and "--algo mappo" in res.stderr
