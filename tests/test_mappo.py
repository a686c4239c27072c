"""MAPPO (policies/mappo.py): GAE, value normalisation, masking, the clipped objective, learning."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from policies import mappo as mappo_module
from policies.mappo import MAPPO, MAPPOConfig, ValueNorm, clipped_surrogate, gae

U, N, K = 2, 6, 3  # agents, observation size, GER slots (+ the airship = K + 1 targets)
SMALL = MAPPOConfig(hidden=64, minibatches=2)


@pytest.fixture(autouse=True)
def one_thread():
    # Tiny matmuls on a busy 2-core box: intra-op threads cost ~1000× (measured 8 ms vs 4 µs).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _toy_rollout(learner: MAPPO, rng: np.random.Generator, worlds: int = 64, slots: int = 3):
    """Random observations and masks; reward = [target is the airship] − 2|ς − 0.8| (no env)."""
    keys = ("obs", "mask", "target", "share", "logprob", "value", "reward")
    ro = {k: [] for k in keys}
    for _ in range(slots):
        obs = rng.uniform(-1, 1, (worlds, U, N)).astype(np.float32)
        mask = rng.random((worlds, U, K)) < 0.5
        a = learner.act(obs, mask)
        ro["obs"].append(obs)
        ro["mask"].append(mask)
        ro["reward"].append((a["target"] == K).astype(float) - 2.0 * np.abs(a["share"] - 0.8))
        for k in ("target", "share", "logprob", "value"):
            ro[k].append(a[k])
    return {k: np.stack(v) for k, v in ro.items()}


# -- GAE ------------------------------------------------------------------------------


def test_gae_hand_worked():
    # r = (1, 2, 3), V = (0.5, 1.0, 1.5), γ = 0.9, λ = 0.5, terminal after slot 3:
    # δ₂ = 3 − 1.5 = 1.5                      A₂ = 1.5
    # δ₁ = 2 + 0.9·1.5 − 1.0 = 2.35           A₁ = 2.35 + 0.45·1.5   = 3.025
    # δ₀ = 1 + 0.9·1.0 − 0.5 = 1.4            A₀ = 1.4  + 0.45·3.025 = 2.76125
    # returns = A + V = (3.26125, 4.025, 3.0)
    adv, ret = gae(np.array([1.0, 2.0, 3.0]), np.array([0.5, 1.0, 1.5]), 0.9, 0.5)
    np.testing.assert_allclose(adv, [2.76125, 3.025, 1.5])
    np.testing.assert_allclose(ret, [3.26125, 4.025, 3.0])
    # λ = 1: the returns are the discounted Monte-Carlo returns 1 + 0.9·2 + 0.81·3 = 5.23, 2 + 2.7, 3.
    _, ret = gae(np.array([1.0, 2.0, 3.0]), np.array([0.5, 1.0, 1.5]), 0.9, 1.0)
    np.testing.assert_allclose(ret, [5.23, 4.7, 3.0])
    # A terminal slot in the middle cuts the bootstrap: two episodes (1, 2) and (3).
    # A₁ = 2 − 1.0 = 1.0, A₀ = 1 + 0.9·1.0 − 0.5 + 0.45·1.0 = 1.85, A₂ = 1.5.
    adv, _ = gae(np.array([1.0, 2.0, 3.0]), np.array([0.5, 1.0, 1.5]), 0.9, 0.5, done=np.array([False, True, True]))
    np.testing.assert_allclose(adv, [1.85, 1.0, 1.5])


def test_gae_batched_axes_match_scalar():
    rng = np.random.default_rng(0)
    r, v = rng.normal(size=(4, 3, 2)), rng.normal(size=(4, 3, 2))
    adv, _ = gae(r, v, 0.9, 0.95)
    adv_0, _ = gae(r[:, 1, 0], v[:, 1, 0], 0.9, 0.95)
    np.testing.assert_allclose(adv[:, 1, 0], adv_0)


# -- value normalisation --------------------------------------------------------------


def test_value_norm_round_trip_and_stats():
    norm = ValueNorm(U)
    rng = np.random.default_rng(1)
    batch = torch.from_numpy(np.stack([rng.normal(-300, 40, 500), rng.normal(5, 2, 500)]))
    norm.update(batch)
    mean, var = norm.mean_var()
    # Debiased moments: after one batch they are the batch's own.
    np.testing.assert_allclose(mean.squeeze(1), batch.mean(1), rtol=1e-9)
    np.testing.assert_allclose(var.squeeze(1), batch.var(1, unbiased=False), rtol=1e-6)
    x = torch.randn(U, 7, dtype=torch.float64)
    torch.testing.assert_close(norm.denormalize(norm.normalize(x)), x)
    torch.testing.assert_close(norm.normalize(norm.denormalize(x)), x)
    assert abs(norm.normalize(batch).mean()) < 1e-6


def test_act_value_is_denormalised_and_update_uses_it(monkeypatch):
    learner = MAPPO(U, N, K, SMALL, seed=0)
    learner.value_norm.update(torch.tensor([[500.0, 700.0], [-50.0, -30.0]]))
    rng = np.random.default_rng(2)
    obs = rng.uniform(-1, 1, (5, U, N)).astype(np.float32)
    mask = np.ones((5, U, K), bool)
    value = learner.act(obs, mask, deterministic=True)["value"]
    with torch.no_grad():
        raw = learner.critic(torch.from_numpy(obs.reshape(5, U * N))).T.numpy()
    mean, var = (t.squeeze(1).numpy() for t in learner.value_norm.mean_var())
    np.testing.assert_allclose(value, raw * np.sqrt(var) + mean, rtol=1e-5)
    assert np.all(np.abs(value[:, 0] - 600) < 200) and np.all(np.abs(raw) < 50)

    seen = {}
    real_gae = mappo_module.gae

    def spy(reward, value, *args, **kwargs):
        seen["value"] = np.asarray(value)
        return real_gae(reward, value, *args, **kwargs)

    monkeypatch.setattr(mappo_module, "gae", spy)
    ro = _toy_rollout(learner, rng, worlds=8)
    learner.update(ro)
    np.testing.assert_array_equal(seen["value"], ro["value"])  # GAE sees return units, not raw outputs


def test_value_head_tracks_returns_in_return_units():
    # Constant reward 100 in a one-slot episode: the return is 100 everywhere.
    learner = MAPPO(U, N, K, SMALL, seed=0)
    rng = np.random.default_rng(3)
    ro = _toy_rollout(learner, rng, worlds=32, slots=1)
    ro["reward"] = np.full_like(ro["reward"], 100.0)
    learner.update(ro)
    value = learner.act(ro["obs"][0], ro["mask"][0], deterministic=True)["value"]
    np.testing.assert_allclose(value, 100.0, atol=1.0)


# -- acting ---------------------------------------------------------------------------


def test_masked_targets_never_sampled():
    learner = MAPPO(U, N, K, SMALL, seed=0)
    with torch.no_grad():  # make the masked slots the actor's favourites
        learner.actor.net.mlp.out.bias[:, 0, [0, 2]] = 20.0
    rng = np.random.default_rng(4)
    obs = rng.uniform(-1, 1, (1000, U, N)).astype(np.float32)
    mask = np.zeros((1000, U, K), bool)
    mask[:, 0, 1] = True  # agent 0: slot 1 or the airship; agent 1: the airship only
    a = learner.act(obs, mask)
    assert set(np.unique(a["target"][:, 0])) == {1, K}
    assert np.all(a["target"][:, 1] == K)
    assert np.all((a["share"] >= 0) & (a["share"] <= 1))
    assert np.all(np.isfinite(a["logprob"]))
    d = learner.act(obs, mask, deterministic=True)
    assert not np.isin(d["target"][:, 0], [0, 2]).any()


def test_shares_in_unit_interval_and_deterministic_act():
    learner = MAPPO(U, N, K, SMALL, seed=5)
    rng = np.random.default_rng(5)
    obs = rng.uniform(-1, 1, (200, U, N)).astype(np.float32)
    mask = rng.random((200, U, K)) < 0.5
    for _ in range(3):
        share = learner.act(obs, mask)["share"]
        assert np.all((share >= 0) & (share <= 1)) and share.std() > 0.05
    d1, d2 = learner.act(obs, mask, True), learner.act(obs, mask, True)
    for k in d1:
        np.testing.assert_array_equal(d1[k], d2[k])
    s1, s2 = learner.act(obs, mask), learner.act(obs, mask)
    assert not np.array_equal(s1["share"], s2["share"])


def test_same_seed_same_samples():
    rng = np.random.default_rng(6)
    obs = rng.uniform(-1, 1, (10, U, N)).astype(np.float32)
    mask = rng.random((10, U, K)) < 0.5
    a, b = (MAPPO(U, N, K, SMALL, seed=7).act(obs, mask) for _ in range(2))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_bad_shapes_raise():
    learner = MAPPO(U, N, K, SMALL, seed=0)
    with pytest.raises(ValueError):
        learner.act(np.zeros((4, U, N + 1), np.float32), np.ones((4, U, K), bool))
    with pytest.raises(ValueError):
        learner.act(np.zeros((4, U, N), np.float32), np.ones((4, U, K + 1), bool))


# -- the clipped objective ------------------------------------------------------------


def test_clipped_surrogate_gradient():
    adv = torch.tensor([1.0, -2.0, 0.5, 3.0])
    old = torch.tensor([-1.0, -0.5, -2.0, -0.1])
    # New = old: ρ = 1 inside the clip, gradient is the unclipped one, ∂/∂logπ = −A/n.
    new = old.clone().requires_grad_(True)
    loss, ratio = clipped_surrogate(new, old, adv, 0.2)
    loss.backward()
    torch.testing.assert_close(ratio, torch.ones(4))
    torch.testing.assert_close(new.grad, -adv / 4)
    # ρ = e^0.5 > 1.2 with A > 0 (and ρ = e^-0.5 < 0.8 with A < 0): clipped, no gradient.
    new = (old + torch.tensor([0.5, -0.5, 0.0, 0.0])).requires_grad_(True)
    loss, _ = clipped_surrogate(new, old, adv, 0.2)
    loss.backward()
    torch.testing.assert_close(new.grad, torch.tensor([0.0, 0.0, -0.5 / 4, -3.0 / 4]))


def test_ratio_is_one_before_the_first_step():
    learner = MAPPO(U, N, K, SMALL, seed=0)
    ro = _toy_rollout(learner, np.random.default_rng(8), worlds=16)
    obs, valid, _ = learner._inputs(ro["obs"], ro["mask"])
    with torch.no_grad():
        logprob, _ = learner.actor.evaluate(
            obs,
            valid,
            learner._to_agent_first(ro["target"], torch.int64),
            learner._to_agent_first(ro["share"], torch.float32),
        )
    old = learner._to_agent_first(ro["logprob"], torch.float32)
    torch.testing.assert_close(torch.exp(logprob - old), torch.ones_like(old), atol=1e-5, rtol=0)
    logs = learner.update(ro)
    assert logs["charts/updates"] == SMALL.ppo_epochs * SMALL.minibatches
    assert 0 <= logs["losses/clipfrac"] <= 1 and logs["losses/approx_kl"] > -1e-6


# -- learning and checkpoints ---------------------------------------------------------


def test_learns_toy_problem():
    learner = MAPPO(U, N, K, SMALL, seed=0)
    rng = np.random.default_rng(9)
    means = []
    for _ in range(30):
        ro = _toy_rollout(learner, rng)
        means.append(ro["reward"].mean())
        learner.update(ro)
    # Start ≈ −0.2 (airship ~40 %, ς ~ Beta(1.7, 1.7)); optimum 1.0.
    assert np.mean(means[-5:]) > np.mean(means[:5]) + 0.5, means
    d = learner.act(ro["obs"][0], ro["mask"][0], deterministic=True)
    assert np.mean(d["target"] == K) > 0.9 and abs(np.mean(d["share"]) - 0.8) < 0.1


def test_state_dict_round_trip_resumes_exactly():
    learner = MAPPO(U, N, K, SMALL, seed=0)
    rng = np.random.default_rng(10)
    learner.update(_toy_rollout(learner, rng))
    buf = io.BytesIO()
    torch.save(learner.state_dict(), buf)
    buf.seek(0)
    restored = MAPPO.from_state_dict(torch.load(buf))
    assert restored.config == learner.config and restored.updates == learner.updates

    ro = _toy_rollout(learner, np.random.default_rng(11))
    ro_restored = _toy_rollout(restored, np.random.default_rng(11))
    for k in ro:  # stochastic actions too: the sampler's state travels
        np.testing.assert_array_equal(ro[k], ro_restored[k])
    assert learner.update(ro) == restored.update(ro_restored)
    obs, mask = ro["obs"][0], ro["mask"][0]
    for k, v in learner.act(obs, mask, True).items():
        np.testing.assert_array_equal(v, restored.act(obs, mask, True)[k])

    other = MAPPO(U, N, K, MAPPOConfig(hidden=32), seed=0)
    with pytest.raises(ValueError):
        other.load_state_dict(learner.state_dict())


def test_shared_policy_runs():
    learner = MAPPO(U, N, K, MAPPOConfig(hidden=32, share_policy=True), seed=0)
    logs = learner.update(_toy_rollout(learner, np.random.default_rng(12), worlds=8))
    assert all(np.isfinite(v) for v in logs.values())


# -- the real environment -------------------------------------------------------------


def test_one_episode_on_the_env():
    from controller.decision.env import RescueEnv
    from controller.decision.observation import Decision
    from sitl.model.scenario import load

    env = RescueEnv(load("tiny"), 8, seed=0)
    obs, mask = env.reset(seed=0)
    learner = MAPPO(
        env.scenario.uav.count,
        env.obs_size,
        env.k_max,
        MAPPOConfig(hidden=64, gamma=env.scenario.episode.discount),
        seed=0,
    )
    keys = ("obs", "mask", "target", "share", "logprob", "value", "reward")
    ro = {k: [] for k in keys}
    done = False
    while not done:
        a = learner.act(obs, mask)
        step = env.step(Decision(a["target"], a["share"]))
        for k, v in (("obs", obs), ("mask", mask), ("reward", step.reward)):
            ro[k].append(v)
        for k in ("target", "share", "logprob", "value"):
            ro[k].append(a[k])
        obs, mask, done = step.obs, step.mask, step.done
    rollout = {k: np.stack(v) for k, v in ro.items()}
    assert rollout["reward"].shape == (env.scenario.episode.slots, 8, env.scenario.uav.count)
    logs = learner.update(rollout)
    assert all(np.isfinite(v) for k, v in logs.items() if k != "losses/explained_variance")
    assert logs["charts/updates"] > 0


# -- settings' former names (policies/settings.py RENAMED) -----------------------------


def test_a_state_with_the_former_setting_names_loads():
    """Checkpoints written before MAPPOConfig took MADDPGConfig's names store actor_lr,
    critic_lr and max_grad_norm; they still build and load the same learner."""
    learner = MAPPO(U, N, K, MAPPOConfig(hidden=32, lr_actor=1e-3, grad_clip=5.0), seed=0)
    state = learner.state_dict()
    config = dict(state["config"])
    former = {"lr_actor": "actor_lr", "lr_critic": "critic_lr", "grad_clip": "max_grad_norm"}
    state["config"] = {former.get(k, k): v for k, v in config.items()}
    restored = MAPPO.from_state_dict(state)
    assert restored.config == learner.config
    learner.load_state_dict(state)


def test_former_and_current_name_of_one_setting_together_is_refused():
    from policies.settings import current_names

    assert current_names({"actor_lr": 1e-3, "clip": 0.1}) == {"lr_actor": 1e-3, "clip": 0.1}
    with pytest.raises(ValueError, match="actor_lr and lr_actor name one setting"):
        current_names({"lr_actor": 1e-3, "actor_lr": 1e-3})
