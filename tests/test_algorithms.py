"""The table of learners (controller/policy/algorithms.py): one row per algorithm, read by every caller."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import asdict, fields

import pytest

from controller.policy import algorithms, names
from controller.policy.algorithms import ALGORITHMS, NAMES, algorithm, check_config, parse_overrides


def test_the_table_is_the_one_list_of_learners():
    from controller.experiments.runs import LABELS, METHODS

    assert NAMES == ("hg-maddpg", "maddpg", "mappo")
    assert names.LEARNED == NAMES and METHODS[: len(NAMES)] == NAMES
    assert all(LABELS[a.name] == a.label for a in ALGORITHMS)
    assert algorithms.names_where(off_policy=True) == ("hg-maddpg", "maddpg")
    assert algorithms.names_where(diffusion=True) == ("hg-maddpg",)
    assert algorithms.prose(("a", "b", "c")) == "a, b and c" and algorithms.prose(("a",)) == "a"
    with pytest.raises(ValueError, match="algo 'dqn'"):
        algorithm("dqn")


def test_every_row_resolves_its_config_class():
    for a in ALGORITHMS:
        config = check_config(a.name)
        assert type(config) is a.config_class()
        if "algo" in {f.name for f in fields(config)}:
            assert config.algo == a.name


def test_the_table_loads_without_torch():
    code = "import sys\nimport controller.policy.algorithms, controller.policy.names\nprint('torch' in sys.modules)\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("algo", NAMES)
def test_one_name_per_setting(algo):
    """The learning rates and the gradient clip carry one name in every learner's config."""
    config = asdict(check_config(algo))
    assert {"lr_actor", "lr_critic", "grad_clip"} <= set(config)
    assert not {"actor_lr", "critic_lr", "max_grad_norm"} & set(config)


def test_former_setting_names_are_read_as_today():
    assert parse_overrides("mappo", ["actor_lr=0.001", "max-grad-norm=2"]) == {"lr_actor": 0.001, "grad_clip": 2.0}
    assert check_config("mappo", {"critic_lr": 1e-3}).lr_critic == 1e-3
    with pytest.raises(ValueError, match="lr_actor = -1.0: must be > 0"):
        check_config("mappo", parse_overrides("mappo", ["actor_lr=-1"]))


def test_a_recipe_may_use_a_former_setting_name():
    from controller.learning import recipe

    r = recipe.parse({"algo": "mappo", "learner": {"actor_lr": 1e-3, "clip": 0.1}}, "recipe 'x'")
    assert r.learner == {"lr_actor": 1e-3, "clip": 0.1}
    with pytest.raises(ValueError, match="given already"):
        recipe.parse({"algo": "mappo", "learner": {"actor_lr": 1e-3, "lr_actor": 1e-3}}, "recipe 'x'")


def test_the_shipped_mappo_checkpoint_stores_former_names_and_loads():
    from controller.policy.learned import load_policy
    from controller.policy.names import checkpoint_path
    from policies import checkpoint
    from sitl.model.scenario import load

    _, state = checkpoint.load(checkpoint_path("mappo"))
    stored = state["learner"]["config"]
    assert {"actor_lr", "critic_lr", "max_grad_norm"} <= set(stored)  # written before the renaming
    policy = load_policy("mappo", load("paper-fig9"))
    assert policy.algorithm is algorithm("mappo")
    cfg = policy.learner.config
    for former, now in {"actor_lr": "lr_actor", "critic_lr": "lr_critic", "max_grad_norm": "grad_clip"}.items():
        assert getattr(cfg, now) == stored[former]


def test_train_set_with_a_former_name(tmp_path):
    """`train --set actor_lr=…` trains MAPPO with lr_actor; the policy file stores today's name."""
    from policies import checkpoint

    out = tmp_path / "mappo"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "train",
            "--algo",
            "mappo",
            "--scenario",
            "tiny",
            "--episodes",
            "2",
            "--worlds",
            "2",
            "--set",
            "actor_lr=0.002",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    _, state = checkpoint.load(out / "policy.pt")
    assert state["learner"]["config"]["lr_actor"] == 0.002 and "actor_lr" not in state["learner"]["config"]
