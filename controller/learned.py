"""Learned policies for evaluation and the live controller: shipped names or checkpoint paths.

`hg-maddpg`, `maddpg` and `mappo` name the shipped checkpoints in
`policies/checkpoints/` (trained on `paper-fig9` by `rescue-ctl train`; the
commands are in docs/results.md). Any other value is a checkpoint path.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import policies
from policies import checkpoint
from sitl.model.scenario import Scenario

from .baselines import SlotContext
from .observation import Decision, decode_action, observation_size

LEARNED = ("hg-maddpg", "maddpg", "mappo")
SHIPPED = Path(policies.__file__).resolve().parent / "checkpoints"


def checkpoint_path(name: str) -> Path:
    return SHIPPED / f"{name}.pt" if name in LEARNED else Path(name)


def load_policy(name: str, scenario: Scenario, seed: int = 0):
    """A policy callable (SlotContext → Decision) from a shipped name or a checkpoint file."""
    from .train import load_learner_state, make_learner

    path = checkpoint_path(name)
    meta, state = checkpoint.load(path)
    checkpoint.check_shape(meta, path, scenario.uav.count, observation_size(scenario.k_max),
                           scenario.k_max)
    algo = meta.get("algo")
    if algo not in LEARNED:
        raise checkpoint.CheckpointError(f"checkpoint '{path}': unknown algorithm {algo!r}")
    config = dict(state["learner"]["config"])
    config.pop("algo", None)
    try:
        learner = make_learner(algo, scenario, seed, config)
        load_learner_state(learner, state["learner"])
    except (KeyError, RuntimeError, TypeError, ValueError) as exc:
        raise checkpoint.CheckpointError(
            f"checkpoint '{path}': networks do not load ({type(exc).__name__})") from None
    return LearnedPolicy(learner, meta)


class LearnedPolicy:
    """Deterministic execution: each UAV acts from its own observation (decentralised)."""

    def __init__(self, learner, meta: dict):
        self.learner, self.meta = learner, meta
        self.algo = meta["algo"]

    def __call__(self, ctx: SlotContext) -> Decision:
        if self.algo == "mappo":
            out = self.learner.act(ctx.obs, ctx.mask, deterministic=True)
            return Decision(np.asarray(out["target"]), np.asarray(out["share"]))
        return decode_action(self.learner.act(ctx.obs, explore=False), ctx.mask)
