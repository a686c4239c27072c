"""How each learner is built for a scenario and acts in a slot: the hooks `algorithms.ALGORITHMS` names.

Building sets what a learner takes from the scenario (the discount γ_m; HG-MADDPG's and MADDPG's
reward unit V·τ, S23) unless the settings give it. Acting is deterministic execution, each UAV
from its own observation (decentralised): the actors of HG-MADDPG and MADDPG emit raw x₀,
decoded by S26; MAPPO's categorical head gives the target and ς directly.
"""

from __future__ import annotations

import numpy as np
import torch

from controller.decision.observation import Decision, action_size, candidate_layout, observation_scale, observation_size
from controller.decision.slot import SlotContext, decode
from sitl.model.scenario import Scenario


def make_maddpg(algorithm, scenario: Scenario, seed: int, settings: dict):
    """HG-MADDPG or MADDPG (the row's name picks the actor)."""
    from policies.maddpg import MADDPG

    settings.setdefault("gamma", scenario.episode.discount)
    # rewards in units of V·τ (S23); with V = 0 (energy queue only) in units of τ, as for V = 1
    v = scenario.episode.latency_weight
    settings.setdefault("reward_scale", (v if v > 0 else 1.0) * scenario.tasks.deadline_s)
    cfg = algorithm.build_config(settings)
    k = scenario.k_max
    learner = MADDPG(scenario.uav.count, observation_size(k), action_size(k), cfg, seed, layout=candidate_layout())
    if cfg.actor_shared:  # one actor for every fleet sees fixed physical scales
        learner.obs_scale = torch.from_numpy(observation_scale(scenario))
    return learner


def make_mappo(algorithm, scenario: Scenario, seed: int, settings: dict):
    """MAPPO with its categorical target and Beta share heads over K_max slots."""
    from policies.mappo import MAPPO

    settings.setdefault("gamma", scenario.episode.discount)
    k = scenario.k_max
    return MAPPO(scenario.uav.count, observation_size(k), k, algorithm.build_config(settings), seed)


def act_raw(learner, ctx: SlotContext) -> Decision:
    """An actor's raw x₀ without exploration, decoded by S26 under the slot's mask."""
    return decode(learner.act(ctx.obs, explore=False), ctx.mask)


def act_heads(learner, ctx: SlotContext) -> Decision:
    """The modes of a stochastic policy's target and share heads."""
    out = learner.act(ctx.obs, ctx.mask, deterministic=True)
    return Decision(np.asarray(out["target"]), np.asarray(out["share"]))
