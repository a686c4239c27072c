"""One training iteration of a learner: an episode in each of the W worlds (SPEC §10–§11).

The algorithm's row (`controller.policy.algorithms`) names which of these it runs. Off-policy
learners (HG-MADDPG, MADDPG) store every slot and update `updates_per_step` times per slot
once the replay is warm; on-policy ones (MAPPO) collect the I-slot rollout of all worlds and
update at its end. Each returns the iteration's per-world means and the last losses.
"""

from __future__ import annotations

import numpy as np

from controller.decision.env import RescueEnv
from controller.decision.observation import Decision


def run(algorithm, learner, env: RescueEnv) -> dict:
    """One iteration of `algorithm`'s kind: its row's `episode` names the function here."""
    return _EPISODES[algorithm.episode](learner, env)


def off_policy(learner, env: RescueEnv) -> dict:
    """Act with exploration, store each slot, update from the replay; ε is logged."""
    obs, _ = env.reset()
    stats = EpisodeStats(env)
    losses: dict = {}
    while True:
        action = learner.act(obs, explore=True)
        r = env.step_action(action)
        learner.store(obs, action, r.reward, r.obs, r.done)
        stats.add(r)
        if learner.ready():
            for _ in range(learner.config.updates_per_step):
                losses = learner.update()
        obs = r.obs
        if r.done:
            return {**stats.summary(), **losses, "charts/epsilon": learner.epsilon}


def on_policy(learner, env: RescueEnv) -> dict:
    """Sample decisions for the whole episode, then update on the rollout."""
    obs, mask = env.reset()
    stats = EpisodeStats(env)
    keys = ("obs", "mask", "target", "share", "logprob", "value", "reward")
    rollout: dict[str, list] = {k: [] for k in keys}
    while True:
        out = learner.act(obs, mask, deterministic=False)
        r = env.step(Decision(out["target"], out["share"]))
        for k, v in (("obs", obs), ("mask", mask), ("reward", r.reward)):
            rollout[k].append(v)
        for k in ("target", "share", "logprob", "value"):
            rollout[k].append(out[k])
        stats.add(r)
        obs, mask = r.obs, r.mask
        if r.done:
            losses = learner.update({k: np.stack(v) for k, v in rollout.items()})
            return {**stats.summary(), **losses}


_EPISODES = {"off_policy": off_policy, "on_policy": on_policy}


class EpisodeStats:
    """Per-iteration means over worlds: return, P3 cost per slot, latency, completion."""

    def __init__(self, env: RescueEnv):
        w = env.num_worlds
        self.ret, self.cost = np.zeros(w), np.zeros(w)
        self.lat, self.ok, self.n, self.slots = 0.0, 0, 0, 0

    def add(self, r) -> None:
        self.ret += r.reward.mean(axis=1)
        self.cost += r.cost.sum(axis=1)
        o = r.outcome
        self.lat += float(np.where(o.success, o.latency, 0.0).sum())
        self.ok += int(o.success.sum())
        self.n += o.success.size
        self.slots += 1

    def summary(self) -> dict:
        return {
            "charts/episode_reward": float(self.ret.mean()),
            "charts/p3_cost": float(self.cost.mean() / self.slots),
            "charts/latency_s": self.lat / max(self.ok, 1),
            "charts/completion_rate": self.ok / self.n,
        }
