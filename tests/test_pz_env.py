"""The PettingZoo wrapper of the MDP (controller/learning/pz_env.py)."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from controller.learning.pz_env import RescuePZEnv
from sitl.model.scenario import load

PRESETS = ["tiny", "default"]


def _actions(env: RescuePZEnv, rng: np.random.Generator) -> dict[str, np.ndarray]:
    n = env.action_space(env.possible_agents[0]).shape[0]
    return {a: rng.uniform(-1, 1, n).astype(np.float32) for a in env.agents}


def _rollout(env: RescuePZEnv, seed: int, action_seed: int = 0):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    trace = [obs]
    rewards = []
    while env.agents:
        obs, rew, *_ = env.step(_actions(env, rng))
        trace.append(obs)
        rewards.append(rew)
    return trace, rewards


@pytest.mark.parametrize("preset", PRESETS)
def test_parallel_api(preset):
    env = RescuePZEnv(preset)
    parallel_api_test(env, num_cycles=load(preset).episode.slots + 2)


@pytest.mark.parametrize("preset", PRESETS)
def test_spaces(preset):
    scn = load(preset)
    env = RescuePZEnv(scn, seed=3)
    assert env.metadata["name"] == "rescue_v0"
    assert env.possible_agents == [f"uav_{u}" for u in range(scn.uav.count)]
    a = env.possible_agents[0]
    assert env.action_space(a).shape == (scn.k_max + 2,)
    assert env.action_space(a).dtype == np.float32
    assert np.all(env.action_space(a).low == -1) and np.all(env.action_space(a).high == 1)
    obs_space = env.observation_space(a)
    assert obs_space.dtype == np.float32 and obs_space.shape == (11 + 4 * scn.k_max,)
    assert env.state_space.shape == (scn.uav.count * obs_space.shape[0],)
    obs, infos = env.reset()
    rng = np.random.default_rng(0)
    while True:
        for ag in env.possible_agents:
            assert obs_space.contains(obs[ag]), (ag, obs[ag])
            assert infos[ag]["ger_mask"].shape == (scn.k_max,)
        state = env.state()
        assert env.state_space.contains(state)
        np.testing.assert_array_equal(state, np.concatenate([obs[ag] for ag in env.possible_agents]))
        if not env.agents:
            break
        obs, _, _, _, infos = env.step(_actions(env, rng))


@pytest.mark.parametrize("preset", PRESETS)
def test_seed_determinism(preset):
    env = RescuePZEnv(preset)
    obs_a, rew_a = _rollout(env, seed=7)
    obs_b, rew_b = _rollout(env, seed=7)
    for oa, ob in zip(obs_a, obs_b):
        for ag in env.possible_agents:
            np.testing.assert_array_equal(oa[ag], ob[ag])
    assert rew_a == rew_b
    obs_c, _ = _rollout(env, seed=8)
    assert any(not np.array_equal(obs_a[0][ag], obs_c[0][ag]) for ag in env.possible_agents)
    # The constructor's seed is the first unseeded reset's seed.
    fresh, _ = RescuePZEnv(preset, seed=7).reset()
    for ag in env.possible_agents:
        np.testing.assert_array_equal(fresh[ag], obs_a[0][ag])


@pytest.mark.parametrize("preset", PRESETS)
def test_episode_length(preset):
    slots = load(preset).episode.slots
    env = RescuePZEnv(preset)
    rng = np.random.default_rng(1)
    for seed in (None, 5):
        env.reset(seed=seed)
        steps = 0
        while env.agents:
            _, _, term, trunc, _ = env.step(_actions(env, rng))
            steps += 1
            assert not any(trunc.values())
            assert all(term.values()) == (steps == slots)
            assert len(set(term.values())) == 1
        assert steps == slots
        with pytest.raises(RuntimeError):
            env.step({})


@pytest.mark.parametrize("preset", PRESETS)
def test_rewards_are_s23(preset):
    scn = load(preset)
    v, budget = scn.episode.latency_weight, scn.energy_budget_wh
    env = RescuePZEnv(scn)
    rng = np.random.default_rng(2)
    env.reset(seed=11)
    queue = dict.fromkeys(env.possible_agents, 0.0)
    while env.agents:
        _, rew, _, _, infos = env.step(_actions(env, rng))
        for ag in env.possible_agents:
            info = infos[ag]
            assert info["queue_wh"] == pytest.approx(queue[ag])
            assert info["energy_deviation_wh"] == pytest.approx(info["energy_wh"] - budget)
            expected = -(v * info["latency"] + info["queue_wh"] * info["energy_deviation_wh"])
            assert rew[ag] == pytest.approx(expected, rel=1e-9, abs=1e-9)
            assert rew[ag] == pytest.approx(-info["cost"])
            assert info["queue_next_wh"] == pytest.approx(max(queue[ag] + info["energy_deviation_wh"], 0.0))
            assert info["success"] == (info["latency"] <= scn.tasks.deadline_s)
            assert 0.0 <= info["local_share"] <= 1.0
            assert 0 <= info["target"] <= scn.k_max
            queue[ag] = info["queue_next_wh"]


def test_masked_ger_never_chosen():
    """A padded GER slot with the top score is never the decoded target (S26)."""
    env = RescuePZEnv("tiny")
    _, infos = env.reset(seed=0)
    k = env.k_max
    for _ in range(env.slots):
        actions = {}
        for ag in env.agents:
            x = -np.ones(k + 2, dtype=np.float32)
            x[:k] = np.where(infos[ag]["ger_mask"], -1.0, 1.0)  # only masked slots score high
            x[-1] = -1.0  # offload everything
            actions[ag] = x
        masks = {ag: infos[ag]["ger_mask"] for ag in env.agents}
        _, _, _, _, infos = env.step(actions)
        for ag, mask in masks.items():
            t = infos[ag]["target"]
            assert t == k or mask[t]
