"""Learned policies for evaluation and the live controller: shipped names or checkpoint paths.

The name of a learned algorithm (`algorithms.NAMES`) names its shipped checkpoint in
`policies/checkpoints/` (trained on `paper-fig9` by `rescue-ctl train`; the
commands are in docs/results.md). Any other value is a checkpoint path.
This is the inference side: it builds learners (by their rows in
`algorithms.ALGORITHMS`) and loads their networks (`load_learner_state`, which
training imports too) without importing the training loop.
"""

from __future__ import annotations

from controller.decision.observation import Decision, candidate_layout, observation_size
from controller.decision.slot import SlotContext
from policies import checkpoint
from sitl.model.scenario import Scenario

from .algorithms import BY_NAME, algorithm
from .names import FLEET_POLICIES, checkpoint_path


def make_learner(algo: str, scenario: Scenario, seed: int, overrides: dict | None = None):
    """A fresh learner of `algo` sized for the scenario (U agents, S25 observations, S26 actions)."""
    return algorithm(algo).make_learner(scenario, seed, overrides)


def load_learner_state(learner, state: dict) -> None:
    if hasattr(learner, "load_state_dict_full"):
        learner.load_state_dict_full(state)
    else:
        learner.load_state_dict(state)


TRAINING_ONLY = ("optim", "replay", "rng", "demos", "fleet_demos")
"""What `checkpoint.pt` holds of an HG-MADDPG or MADDPG learner beyond `policy.pt`: optimisers,
replay, demonstrations, and the generator states where training stopped."""


def acting_state(state: dict) -> dict:
    """A learner's state as a policy acts from it: without `TRAINING_ONLY`. Loading the diffusion
    actor's generator state from a checkpoint would make its DDPM chain draw other noise than the
    same run's `policy.pt` (whose generator starts from the evaluation seed), so both files of a
    run act alike only without it."""
    return {k: v for k, v in state.items() if k not in TRAINING_ONLY}


def load_policy(name: str, scenario: Scenario, seed: int = 0) -> "LearnedPolicy":
    """A policy (SlotContext → Decision) from a shipped name or a checkpoint file."""
    path = checkpoint_path(name)
    meta, state = checkpoint.load(path)
    config = dict(state["learner"]["config"])
    shared = bool(config.get("actor_shared"))
    if shared:  # any U and K_max; the observation's layout must still be this code's
        checkpoint.check_layout(meta, path, candidate_layout(), FLEET_POLICIES)
    else:
        checkpoint.check_shape(
            meta, path, scenario.uav.count, observation_size(scenario.k_max), scenario.k_max, hint=FLEET_POLICIES
        )
    algo = meta.get("algo")
    if algo not in BY_NAME:
        raise checkpoint.CheckpointError(f"checkpoint '{path}': unknown algorithm {algo!r}")
    config.pop("algo", None)
    try:
        if shared:  # the actor alone: the critic and replay are the training scenario's
            learner = make_learner(algo, scenario, seed, {**config, "buffer": 1})
            learner.load_actor(state["learner"])
        else:
            learner = make_learner(algo, scenario, seed, config)
            full = hasattr(learner, "load_state_dict_full")  # MAPPO's one state has no such parts
            load_learner_state(learner, acting_state(state["learner"]) if full else state["learner"])
    except (KeyError, RuntimeError, TypeError, ValueError) as exc:
        raise checkpoint.CheckpointError(f"checkpoint '{path}': networks do not load ({type(exc).__name__})") from None
    return LearnedPolicy(learner, meta)


class LearnedPolicy:
    """Deterministic execution, each UAV from its own observation (decentralised), as the
    algorithm's row says (`controller.policy.learners`)."""

    def __init__(self, learner, meta: dict):
        self.learner, self.meta = learner, meta
        self.algo = meta["algo"]
        self.algorithm = algorithm(self.algo)

    def __call__(self, ctx: SlotContext) -> Decision:
        return self.algorithm.decide(self.learner, ctx)
