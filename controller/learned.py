"""Learned policies for evaluation and the live controller: shipped names or checkpoint paths.

`hg-maddpg`, `maddpg` and `mappo` name the shipped checkpoints in
`policies/checkpoints/` (trained on `paper-fig9` by `rescue-ctl train`; the
commands are in docs/results.md). Any other value is a checkpoint path.
This is the inference side: it builds learners and loads their networks
(`make_learner`, `load_learner_state`, which training imports too) without
importing the training loop.
"""

from __future__ import annotations

import numpy as np
import torch

from policies import checkpoint
from sitl.model.scenario import Scenario

from .decision import SlotContext, decode
from .observation import Decision, action_size, candidate_layout, observation_scale, observation_size
from .registry import FLEET_POLICIES, LEARNED, checkpoint_path

def make_learner(algo: str, scenario: Scenario, seed: int, overrides: dict | None = None):
    """A fresh learner of `algo` sized for the scenario (U agents, S25 observations, S26 actions)."""
    u, k = scenario.uav.count, scenario.k_max
    overrides = dict(overrides or {})
    if algo in ("hg-maddpg", "maddpg"):
        from policies.maddpg import MADDPG, MADDPGConfig

        overrides.setdefault("gamma", scenario.episode.discount)
        # rewards in units of V·τ (S23); with V = 0 (energy queue only) in units of τ, as for V = 1
        v = scenario.episode.latency_weight
        overrides.setdefault("reward_scale", (v if v > 0 else 1.0) * scenario.tasks.deadline_s)
        cfg = MADDPGConfig(algo=algo, **overrides)
        learner = MADDPG(u, observation_size(k), action_size(k), cfg, seed, layout=candidate_layout())
        if cfg.actor_shared:  # one actor for every fleet sees fixed physical scales
            learner.obs_scale = torch.from_numpy(observation_scale(scenario))
        return learner
    if algo == "mappo":
        from policies.mappo import MAPPO, MAPPOConfig

        overrides.setdefault("gamma", scenario.episode.discount)
        return MAPPO(u, observation_size(k), k, MAPPOConfig(**overrides), seed)
    raise ValueError(f"algo {algo!r}")


def load_learner_state(learner, state: dict) -> None:
    if hasattr(learner, "load_state_dict_full"):
        learner.load_state_dict_full(state)
    else:
        learner.load_state_dict(state)


def load_policy(name: str, scenario: Scenario, seed: int = 0) -> "LearnedPolicy":
    """A policy (SlotContext → Decision) from a shipped name or a checkpoint file."""
    path = checkpoint_path(name)
    meta, state = checkpoint.load(path)
    config = dict(state["learner"]["config"])
    shared = bool(config.get("actor_shared"))
    if shared:  # any U and K_max; the observation's layout must still be this code's
        checkpoint.check_layout(meta, path, candidate_layout(), FLEET_POLICIES)
    else:
        checkpoint.check_shape(meta, path, scenario.uav.count, observation_size(scenario.k_max),
                               scenario.k_max, hint=FLEET_POLICIES)
    algo = meta.get("algo")
    if algo not in LEARNED:
        raise checkpoint.CheckpointError(f"checkpoint '{path}': unknown algorithm {algo!r}")
    config.pop("algo", None)
    try:
        if shared:  # the actor alone: the critic and replay are the training scenario's
            learner = make_learner(algo, scenario, seed, {**config, "buffer": 1})
            learner.load_actor(state["learner"])
        else:
            learner = make_learner(algo, scenario, seed, config)
            load_learner_state(learner, state["learner"])
    except (KeyError, RuntimeError, TypeError, ValueError) as exc:
        raise checkpoint.CheckpointError(
            f"checkpoint '{path}': networks do not load ({type(exc).__name__})") from None
    return LearnedPolicy(learner, meta)


class LearnedPolicy:
    """Deterministic execution: each UAV acts from its own observation (decentralised).

    The actors of HG-MADDPG and MADDPG emit raw x₀, decoded by S26; MAPPO's
    categorical head gives the target and ς directly.
    """

    def __init__(self, learner, meta: dict):
        self.learner, self.meta = learner, meta
        self.algo = meta["algo"]

    def __call__(self, ctx: SlotContext) -> Decision:
        if self.algo == "mappo":
            out = self.learner.act(ctx.obs, ctx.mask, deterministic=True)
            return Decision(np.asarray(out["target"]), np.asarray(out["share"]))
        return decode(self.learner.act(ctx.obs, explore=False), ctx.mask)
