"""The learning stack: batched per-agent nets, the DDPM actor, prioritised replay,
MADDPG/HG-MADDPG updates, checkpoints, and `rescue-ctl train` end to end."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from controller.decision.env import RescueEnv
from controller.decision.observation import Decision, decode_action, encode_decision
from controller.learning.train import train
from controller.policy.learned import load_policy, make_learner
from policies import checkpoint
from policies.diffusion import Diffusion, vp_beta_schedule
from policies.maddpg import MADDPG, MADDPGConfig
from policies.nets import AgentCandidateNet, AgentLinear, AgentMLP, choice_weights, decision_cloning_loss, frozen
from policies.replay import PrioritizedReplay
from sitl.model.scenario import load


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "controller.cli", *args], capture_output=True, text=True, timeout=600)


# -- networks ---------------------------------------------------------------------


def test_agent_linear_is_one_linear_map_per_agent():
    layer = AgentLinear(3, 4, 2)
    x = torch.randn(3, 5, 4)
    y = layer(x)
    for a in range(3):
        expected = x[a] @ layer.weight[a] + layer.bias[a]
        torch.testing.assert_close(y[a], expected)


def test_agent_mlp_agents_do_not_share_parameters():
    mlp = AgentMLP(2, 3, 1, hidden=8)
    x = torch.randn(2, 4, 3)
    mlp(x)[0].sum().backward()
    assert mlp.out.weight.grad[0].abs().sum() > 0
    assert mlp.out.weight.grad[1].abs().sum() == 0


def test_split_forward_equals_the_concatenated_one_and_frozen_skips_weight_grads():
    mlp = AgentMLP(3, 7, 1, hidden=16)
    fixed = torch.randn(3, 5, 4)
    a = torch.randn(3, 5, 3, requires_grad=True)
    b = a.detach().clone().requires_grad_(True)
    full = mlp(torch.cat([fixed, b], -1))
    full.sum().backward()
    mlp.zero_grad()
    with frozen(mlp):
        split = mlp.forward_split(fixed, a)
        split.sum().backward()
    torch.testing.assert_close(split, full)
    torch.testing.assert_close(a.grad, b.grad)
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in mlp.parameters())
    assert all(p.requires_grad for p in mlp.parameters())


# -- diffusion actor (SPEC §10) ---------------------------------------------------


def test_schedule_is_held_as_buffers():
    d = Diffusion(2, 4, 3, steps=5)
    state = d.state_dict()
    for name in ("betas", "alphas", "alphas_cumprod", "sqrt_alphas_cumprod"):
        assert name in state
    torch.testing.assert_close(d.alphas_cumprod, torch.cumprod(1 - d.betas, 0))
    # VP schedule, T = 5: β_1 = 1 − exp(−0.1/5 − 0.5·9.9·1/25) = 1 − e^−0.218 = 0.19586
    assert float(vp_beta_schedule(5)[0]) == pytest.approx(0.195858, rel=1e-4)


def test_q_sample_matches_the_forward_process():
    d = Diffusion(1, 2, 1, steps=5)
    x0, noise = torch.full((1, 1, 1), 0.5), torch.full((1, 1, 1), 2.0)
    t = torch.tensor([0])
    ab = float(d.alphas_cumprod[0])  # ᾱ_1 = 1 − β_1 = 0.804142
    expected = ab**0.5 * 0.5 + (1 - ab) ** 0.5 * 2.0  # 0.44838 + 0.88509 = 1.33347
    assert float(d.q_sample(x0, t, noise)) == pytest.approx(expected, rel=1e-5)
    assert expected == pytest.approx(1.33347, rel=1e-4)


def test_sampler_is_clipped_and_differentiable():
    d = Diffusion(3, 6, 4, steps=5)
    obs = torch.randn(3, 16, 6)
    x = d.sample(obs, torch.Generator().manual_seed(0))
    assert x.shape == (3, 16, 4)
    assert x.abs().max() <= 1.0
    x.sum().backward()  # gradients reach the ε-network through all T steps
    assert d.eps_net.hidden[0].weight.grad.abs().sum() > 0


def test_sampler_equals_the_reference_chain():
    """The sampler (conditioning hoisted out of the chain) against T plain `p_sample` steps
    through `epsilon`, with the same noise, with and without autograd."""
    torch.manual_seed(0)
    d = Diffusion(3, 7, 4, steps=5, hidden=32)
    obs = torch.randn(3, 64, 7)
    x = d.sample(obs, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        x_ng = d.sample(obs, generator=torch.Generator().manual_seed(1))
        noise = torch.randn((5, 3, 64, 4), generator=torch.Generator().manual_seed(1))
        ref = noise[0]
        for t in reversed(range(5)):
            ref = d.p_sample(ref, obs, t, noise[t] if t > 0 else None)
    assert torch.allclose(x, ref.clamp(-1, 1), atol=1e-5)
    assert torch.allclose(x_ng, ref.clamp(-1, 1), atol=1e-5)
    with torch.no_grad():  # and step by step before the clip
        cond = d._conditioning(obs)
        for t in range(5):
            xt = torch.randn(3, 64, 4)
            assert torch.allclose(d._epsilon_step(xt, cond, t), d.epsilon(xt, obs, t), rtol=1e-5, atol=1e-5)


def test_candidate_net_is_equivariant_and_ignores_invalid_candidates():
    torch.manual_seed(0)
    net = AgentCandidateNet(2, 5, hidden=16)
    z = torch.randn(2, 8, 4, 5)
    valid = torch.tensor([True, True, False, True]).expand(8, 4)
    out = net(z, valid)
    assert out.shape == (2, 8, 5)
    perm = torch.tensor([3, 0, 2, 1])  # permuting the candidates permutes their scores only
    out_p = net(z[:, :, perm], valid[:, perm])
    assert torch.allclose(out_p[..., :4], out[..., perm], atol=1e-6)
    assert torch.allclose(out_p[..., 4], out[..., 4], atol=1e-6)
    z2 = z.clone()
    z2[:, :, 2] = 100.0  # an invalid candidate changes nothing of the valid ones or the share
    out2 = net(z2, valid)
    keep = torch.tensor([0, 1, 3, 4])
    assert torch.allclose(out2[..., keep], out[..., keep], atol=1e-6)


def test_candidate_net_share_follows_the_chosen_candidate():
    torch.manual_seed(0)
    net = AgentCandidateNet(2, 5, hidden=16)
    z = torch.randn(2, 8, 4, 5)
    valid = torch.ones(8, 4, dtype=torch.bool)
    per_share = []
    for c in range(4):  # a one-hot choice gives that candidate's own share
        chosen = nn.functional.one_hot(torch.full((2, 8), c), 4).float()
        per_share.append(net(z, valid, chosen)[..., 4])
    mix = torch.tensor([0.5, 0.0, 0.25, 0.25]).expand(2, 8, 4)
    out = net(z, valid, mix)
    torch.testing.assert_close(out[..., 4], 0.5 * per_share[0] + 0.25 * per_share[2] + 0.25 * per_share[3])
    torch.testing.assert_close(out[..., :4], net(z, valid)[..., :4])  # the scores do not change
    assert not torch.allclose(per_share[0], per_share[1])
    own = torch.softmax(out[..., :4] / 0.2, dim=-1)  # "scores": weights from the call's own scores
    torch.testing.assert_close(net(z, valid, "scores"), net(z, valid, own))
    with pytest.raises(ValueError):
        Diffusion(2, 16, 5, candidates=(4, 4, 3), share_from="mean")


def test_decision_cloning_loss_reads_x0_as_decoding_does():
    valid = torch.tensor([[True, False, True, True]] * 3)
    target = torch.tensor([2, 2, 0])
    share = torch.tensor([0.2, 1.0, 0.0], dtype=torch.float64)
    demo = torch.from_numpy(encode_decision(Decision(target.numpy()[None], share.numpy()[None]), 3))[0]
    right = decision_cloning_loss(demo, target, share, valid)
    wrong = demo.clone()
    wrong[:, [0, 2]] = wrong[:, [2, 0]]  # the other valid GER wins
    loss_wrong = decision_cloning_loss(wrong, target, share, valid)
    assert right.max() < 1e-3
    assert loss_wrong[0] > 5 and loss_wrong[2] > 5  # offloads to the wrong target are costly
    assert loss_wrong[1] == pytest.approx(right[1].item())  # ς = 1: the target is moot
    invalid = demo.clone()
    invalid[:, 1] = 5.0  # a masked slot's score, however high, is ignored; only its excess counts
    torch.testing.assert_close(decision_cloning_loss(invalid, target, share, valid), right + 16.0)
    x = demo.clone().requires_grad_(True)  # above 1 the share still gets a gradient back
    with torch.no_grad():
        x[0, -1] = 1.5
    decision_cloning_loss(x, target, share, valid).sum().backward()
    assert x.grad[0, -1] > 0
    # local_margin: a local demonstration (row 1) wants ς ≥ 1 + margin, any amount above is free
    margin = lambda x: decision_cloning_loss(x, target, share, valid, local_margin=0.1)  # noqa: E731
    torch.testing.assert_close(margin(demo)[[0, 2]], right[[0, 2]])  # offloading rows unchanged
    assert margin(demo)[1] == pytest.approx(10 * 0.1**2, rel=1e-4)  # ς = 1 exactly: short of the margin
    for above in (1.2, 3.0):  # ς = 1.1 and 2: past the margin, no loss, no excess
        far = demo.clone()
        far[1, -1] = above
        assert margin(far)[1] == pytest.approx(0.0, abs=1e-6)


def test_unclipped_sample_is_the_chain_before_the_clip():
    torch.manual_seed(0)
    d = Diffusion(2, 6, 4, steps=5, hidden=16)
    obs = 3 * torch.randn(2, 64, 6)
    raw = d.sample(obs, torch.Generator().manual_seed(3), clip=False)
    assert raw.abs().max() > 1  # the test is not vacuous
    torch.testing.assert_close(d.sample(obs, torch.Generator().manual_seed(3)), raw.clamp(-1, 1))
    with torch.no_grad():
        torch.testing.assert_close(d.sample(obs, torch.Generator().manual_seed(3), clip=False), raw.detach())


def test_candidate_net_computes_its_formula_with_or_without_a_precomputed_lead():
    """h_c = relu(W₁ z_c), g_c = relu(W₂ [h_c, max_valid h]), out = [w_s·g_c …, share], written out
    with the concatenations, against the regrouped forward pass (and with W₁'s lead columns
    given by `first_part`)."""
    torch.manual_seed(0)
    net = AgentCandidateNet(2, 9, hidden=16)
    z = torch.randn(2, 5, 4, 9)
    valid = torch.rand(5, 4) > 0.4
    valid[:, -1] = True
    (w1, b1), (w2, b2), (w3, b3) = [(m.weight, m.bias) for m in (net.first, net.second, net.out)]
    pool = lambda x: x.masked_fill(~valid[None, ..., None], float("-inf")).amax(dim=2)  # noqa: E731
    h = torch.relu(torch.einsum("abci,aio->abco", z, w1) + b1[:, None])
    g = torch.relu(
        torch.einsum("abci,aio->abco", torch.cat([h, pool(h)[:, :, None].expand_as(h)], -1), w2) + b2[:, None]
    )
    per = torch.einsum("abci,aio->abco", g, w3) + b3[:, None]
    pooled_share = (torch.einsum("abi,aio->abo", pool(g), w3) + b3)[..., 1:]
    weights = torch.softmax(torch.randn(2, 5, 4), dim=-1)
    for chosen, share in (
        (None, pooled_share),
        (weights, (weights * per[..., 1]).sum(-1, keepdim=True)),
        ("scores", (choice_weights(per[..., 0], valid) * per[..., 1]).sum(-1, keepdim=True)),
    ):
        want = torch.cat([per[..., 0], share], dim=-1)
        torch.testing.assert_close(net(z, valid, chosen), want)
        torch.testing.assert_close(net(z[..., 6:], valid, chosen, lead=net.first_part(z[..., :6])), want)


def test_candidate_diffusion_samples_through_the_chain():
    torch.manual_seed(0)
    k, own, per = 3, 4, 4  # obs = own 4 + 3 GER slots of (dx, dy, compute, valid)
    d = Diffusion(2, own + per * k, k + 2, steps=5, hidden=16, candidates=(own, per, 3))
    obs = torch.randn(2, 32, own + per * k)
    obs[..., own + 3 :: per] = (torch.rand(2, 32, k) > 0.3).float()
    x = d.sample(obs, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        x_ng = d.sample(obs, generator=torch.Generator().manual_seed(1))
    assert x.shape == (2, 32, k + 2) and torch.allclose(x, x_ng, atol=1e-6)
    x.sum().backward()
    assert d.eps_net.first.weight.grad.abs().sum() > 0
    with torch.no_grad():  # the noiseless chain: deterministic, and the plain chain with zero draws
        quiet = d.sample_without_noise(obs)
        ref = torch.zeros_like(quiet)
        for t in reversed(range(5)):
            c_eps = d.betas[t] / d.sqrt_one_minus_alphas_cumprod[t]
            ref = (ref - c_eps * d.epsilon(ref, obs, t)) / d.alphas[t].sqrt()
    assert torch.allclose(quiet, ref.clamp(-1, 1), atol=1e-5)
    with pytest.raises(ValueError):
        Diffusion(2, own + per * k + 1, k + 2, candidates=(own, per, 3))


def test_denoising_loss_learns_a_fixed_action():
    torch.manual_seed(0)
    d = Diffusion(1, 2, 2, steps=5, hidden=64)
    opt = torch.optim.Adam(d.parameters(), lr=3e-3)
    obs = torch.zeros(1, 256, 2)
    x0 = torch.tensor([0.6, -0.4]).expand(1, 256, 2)
    gen = torch.Generator().manual_seed(1)
    first = d.loss(x0, obs, generator=gen).item()
    for _ in range(300):
        opt.zero_grad()
        d.loss(x0, obs, generator=gen).backward()
        opt.step()
    with torch.no_grad():
        sample = d.sample(obs, torch.Generator().manual_seed(2)).mean(dim=1)[0]
    assert d.loss(x0, obs, generator=gen).item() < first / 3
    torch.testing.assert_close(sample, torch.tensor([0.6, -0.4]), atol=0.1, rtol=0)


# -- replay ------------------------------------------------------------------------


def test_prioritised_replay_samples_by_priority():
    r = PrioritizedReplay(100, {"x": (1,)}, alpha=1.0, eps=0.0, seed=0)
    r.add(x=np.arange(4, dtype=np.float32)[:, None])
    r.update(np.arange(4), np.array([1.0, 1.0, 1.0, 7.0]))  # P = 0.1, 0.1, 0.1, 0.7
    idx, batch, weight = r.sample(20_000, beta=1.0)
    share = np.bincount(idx, minlength=4) / idx.size
    np.testing.assert_allclose(share, [0.1, 0.1, 0.1, 0.7], atol=0.02)
    # w = (N·P)^−β / max: (0.4)^−1 = 2.5 for the rare ones, (2.8)^−1 = 0.357 → 1 and 0.143
    assert weight.max() == pytest.approx(1.0)
    assert weight[idx == 3][0] == pytest.approx(0.4 / 2.8, rel=1e-5)
    assert (batch["x"][:, 0] == idx).all()


# -- MADDPG / HG-MADDPG ------------------------------------------------------------


@pytest.mark.parametrize("algo,critic_layers", [("hg-maddpg", 1), ("maddpg", 1), ("hg-maddpg", 2)])
def test_maddpg_update_runs_and_fits_the_critic(algo, critic_layers):
    cfg = MADDPGConfig(algo=algo, batch=64, hidden=32, warmup=8, lr_critic=1e-3, critic_layers=critic_layers)
    m = MADDPG(2, 5, 3, cfg, seed=0)
    assert len(m.critic.hidden) == critic_layers
    rng = np.random.default_rng(0)
    for _ in range(8):
        obs = rng.random((16, 2, 5), dtype=np.float32)
        m.store(obs, m.act(obs, explore=True), np.full((16, 2), -150.0), obs, True)
    assert m.ready()
    losses = [m.update()["losses/critic"] for _ in range(150)]
    # Terminal transitions with scaled reward −1: Q → −1, the loss falls.
    assert losses[-1] < losses[0] / 5
    assert np.isfinite(losses).all()


def test_decision_critic_input_is_the_s26_decoding_with_a_gradient_to_the_scores():
    scn = load("paper-fig9")
    env = RescueEnv(scn, 6, 0)
    obs, mask = env.reset()
    m = make_learner("hg-maddpg", scn, 0, {"critic_input": "decision", "hidden": 16})
    x = np.random.default_rng(1).uniform(-1, 1, obs.shape[:2] + (scn.k_max + 2,)).astype(np.float32)
    seen = m._decision(torch.from_numpy(x), torch.from_numpy(obs))
    # Exactly the decision S26 decodes (masked GERs never win), re-encoded.
    np.testing.assert_array_equal(seen.numpy(), encode_decision(decode_action(x, mask), scn.k_max))
    # The straight-through softmax carries a gradient to the valid scores only.
    xt = torch.from_numpy(x).requires_grad_(True)
    weights = torch.randn(seen.shape, generator=torch.Generator().manual_seed(0))
    (m._decision(xt, torch.from_numpy(obs)) * weights).sum().backward()
    grad = xt.grad.numpy()
    assert (np.abs(grad[..., :-2][mask]) > 0).any()
    np.testing.assert_array_equal(grad[..., :-2][~mask], 0.0)
    # The x0 default leaves actions as they are.
    plain = make_learner("hg-maddpg", scn, 0, {"hidden": 16})
    np.testing.assert_array_equal(plain._decision(torch.from_numpy(x), torch.from_numpy(obs)).numpy(), x)


def test_actions_are_in_range_and_exploration_decays():
    m = MADDPG(3, 4, 6, MADDPGConfig(eps_decay=0.01), seed=1)
    obs = np.zeros((10, 3, 4), dtype=np.float32)
    a = m.act(obs, explore=True)
    assert a.shape == (10, 3, 6) and np.abs(a).max() <= 1.0
    before = m.epsilon
    m.store(obs, a, np.zeros((10, 3)), obs, False)
    assert m.epsilon < before


# -- checkpoints and training ---------------------------------------------------------


def test_train_writes_a_loadable_checkpoint_and_resumes_exactly(tmp_path: Path):
    scn = load("tiny")
    straight = tmp_path / "straight"
    train("hg-maddpg", scn, episodes=16, seed=3, out=straight, worlds=4)
    split = tmp_path / "split"
    train("hg-maddpg", scn, episodes=8, seed=3, out=split, worlds=4)
    train("hg-maddpg", scn, episodes=16, seed=3, out=split, worlds=4, resume=True)

    def untimed(path: Path) -> list[dict]:
        rows = list(csv.DictReader(path.open()))
        return [{k: v for k, v in r.items() if k not in ("charts/updates_per_s", "charts/wall_s")} for r in rows]

    a, b = untimed(straight / "scalars.csv"), untimed(split / "scalars.csv")
    assert len(a) == 4 and a == b
    meta, _ = checkpoint.load(split / "policy.pt")
    assert meta["algo"] == "hg-maddpg" and meta["episodes"] == 16
    assert meta["scenario_digest"] == scn.digest() and meta["seed"] == 3
    assert meta["code_version"]
    policy = load_policy(str(split / "policy.pt"), scn)
    assert policy.algo == "hg-maddpg"


DECISION_CLONING = {"demo_loss": "decision", "lr_actor": 1e-3, "demo_q_filter": False}


@pytest.mark.slow
@pytest.mark.parametrize(
    "algo, extra",
    [
        ("hg-maddpg", {}),
        ("maddpg", {}),
        ("maddpg", DECISION_CLONING),
        (
            "hg-maddpg",
            {**DECISION_CLONING, "actor_net": "candidates", "candidate_share": "chosen", "diffusion_predict": "x0"},
        ),
    ],
)
def test_demonstrations_seed_replay_and_clone_the_heuristic(tmp_path: Path, algo: str, extra: dict):
    """--demos greedy: its transitions are in the replay and the demonstration set, encoded so
    that they decode back to greedy's decisions, and the behaviour-cloning term is trained
    (S37 / squared error, or the decision loss through the sampler)."""
    from controller.decision.env import RescueEnv
    from controller.decision.observation import decode_action
    from controller.learning.train import _store_demos
    from controller.policy.baselines import make_policy

    scn = load("tiny")
    learner = make_learner(algo, scn, 0, {"demo_weight": 1.0, "batch": 16, **extra})
    _store_demos(learner, scn, "greedy", episodes=6, worlds=4, seed=0)
    slots = scn.episode.slots
    assert len(learner.demos["obs"]) == 6 * slots == len(learner.replay)
    env = RescueEnv(scn, 4, 0, first_world=10**6)  # the demo worlds: greedy's own decisions come back
    d = make_policy("greedy")(env.context())
    back = decode_action(learner.demos["act"][:4], env.context().mask)
    assert (back.target == d.target).all() and np.allclose(back.local_share, d.local_share)

    def mean_loss() -> float:
        return float(np.mean([learner._demo_loss(q_filter=False)[0].item() for _ in range(20)]))

    before = mean_loss()
    for _ in range(100):
        out = learner.update()
    assert out["losses/demo"] > 0 and 0 < out["charts/demo_kept"] <= 1 and mean_loss() < before
    # the Q-filter: a critic that rates every action alike keeps no demonstration
    with torch.no_grad():
        learner.critic.out.weight.zero_()
    loss, kept = learner._demo_loss(q_filter=True)
    assert kept == 0.0 and loss.item() == 0.0


def test_demo_pretrain_clones_before_the_first_step(tmp_path: Path):
    """demo_pretrain: the critic and the cloning term train before any environment step, at
    demo_pretrain_lr; training then goes on at lr_actor, and policy-pretrained.pt is the clone."""
    scn, out = load("tiny"), tmp_path / "pre"
    settings = {
        **DECISION_CLONING,
        "actor_net": "candidates",
        "candidate_share": "chosen",
        "diffusion_predict": "x0",
        "batch": 16,
        "lr_actor": 1e-5,
        "demo_weight": 1.0,
        "demo_pretrain": 60,
        "demo_pretrain_lr": 3e-3,
    }
    calls: list = []
    row = train(
        "hg-maddpg",
        scn,
        episodes=4,
        seed=0,
        out=out,
        worlds=4,
        overrides=settings,
        demos="greedy",
        demo_episodes=8,
        progress=lambda n, r: calls.append((n, r.get("pretrain"))),
    )
    assert calls == [(0, 60), (4, None)]
    rows = list(csv.DictReader((out / "scalars.csv").open()))
    assert [r["episodes"] for r in rows] == ["0", "4"]
    assert int(rows[0]["charts/updates"]) == 60 and int(row["charts/updates"]) > 60
    assert float(rows[0]["losses/critic"]) > 0 and float(rows[0]["losses/demo"]) > 0
    meta, _ = checkpoint.load(out / "policy-pretrained.pt")
    assert meta["episodes"] == 0
    assert load_policy(str(out / "policy-pretrained.pt"), scn).algo == "hg-maddpg"
    # the same pre-training by hand: the cloning loss falls, and the learning rate comes back
    from controller.learning.train import _store_demos

    learner = make_learner("hg-maddpg", scn, 0, settings)
    _store_demos(learner, scn, "greedy", episodes=8, worlds=4, seed=0)
    before = np.mean([learner._demo_loss(q_filter=False)[0].item() for _ in range(20)])
    learner.pretrain()
    after = np.mean([learner._demo_loss(q_filter=False)[0].item() for _ in range(20)])
    assert after < before and learner.updates == 60
    assert learner.actor_opt.param_groups[0]["lr"] == 1e-5
    for p, q in zip(learner.actor.parameters(), learner.actor_target.parameters()):
        assert torch.equal(p, q)


@pytest.mark.slow
def test_bad_checkpoints_are_clear_errors(tmp_path: Path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x80\x04 not a checkpoint")
    with pytest.raises(checkpoint.CheckpointError, match="unreadable"):
        checkpoint.load(bad)
    out = tmp_path / "run"
    train("maddpg", load("tiny"), episodes=4, seed=0, out=out, worlds=4)
    with pytest.raises(checkpoint.CheckpointError, match="agents = 2"):
        load_policy(str(out / "policy.pt"), load("default"))
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes((out / "policy.pt").read_bytes()[:1000])
    r = cli("evaluate", "--policy", str(truncated), "--scenario", "tiny", "--episodes", "2")
    assert r.returncode == 2 and "unreadable" in r.stderr and "Traceback" not in r.stderr
    r = cli("evaluate", "--policy", str(out / "policy.pt"), "--scenario", "default")
    assert r.returncode == 2 and "trained for agents = 2" in r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["hg-maddpg", "maddpg", "mappo"])
def test_cli_train_tiny_20_episodes(tmp_path: Path, algo: str):
    out = tmp_path / algo
    r = cli("train", "--algo", algo, "--scenario", "tiny", "--episodes", "20", "--worlds", "4", "--out", str(out))
    assert r.returncode == 0, r.stderr
    for name in ("policy.pt", "checkpoint.pt", "scalars.csv"):
        assert (out / name).is_file()
    rows = (out / "scalars.csv").read_text().splitlines()
    assert len(rows) == 1 + 5
    last = dict(zip(rows[0].split(","), rows[-1].split(",")))
    assert int(last["charts/updates"]) > 0
    r = cli("evaluate", "--policy", str(out / "policy.pt"), "--scenario", "tiny", "--episodes", "8", "--json")
    assert r.returncode == 0, r.stderr


@pytest.mark.slow
def test_cli_train_bad_input(tmp_path: Path):
    r = cli("train", "--algo", "dqn", "--out", str(tmp_path))
    assert r.returncode == 2 and "--algo 'dqn'" in r.stderr
    r = cli("train", "--resume", "--out", str(tmp_path / "nothing"))
    assert r.returncode == 2 and "no checkpoint" in r.stderr
    r = cli("train", "--algo", "mappo", "--batch", "64", "--out", str(tmp_path))
    assert r.returncode == 2 and "--batch applies" in r.stderr
    r = cli("train", "--algo", "maddpg", "--diffusion-steps", "3", "--out", str(tmp_path))
    assert r.returncode == 2 and "hg-maddpg only" in r.stderr
    r = cli("train", "--lr", "-1", "--out", str(tmp_path))
    assert r.returncode == 2 and "--lr" in r.stderr
    for bad, says in (
        (["--set", "nonsense=1"], "--set 'nonsense=1'"),
        (["--set", "gamma=high"], "gamma takes a float"),
        (["--set", "actor_net=transformer"], "actor_net 'transformer'"),
        (["--algo", "maddpg", "--set", "candidate_share=chosen"], "hg-maddpg's ε-network"),
        (["--set", "actor_shared=true"], "actor_shared needs actor_net 'candidates'"),
        (["--algo", "maddpg", "--set", "diffusion_predict=x0"], "hg-maddpg's ε-network"),
        (["--algo", "mappo", "--set", "demo_weight=1"], "mappo's settings"),
        (["--set", "demo_pretrain=100"], "add --demos"),
        (["--set", "demo_local_margin=-0.1"], "demo_local_margin = -0.1: must be ≥ 0"),
    ):
        r = cli("train", *bad, "--out", str(tmp_path / "set"))
        assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "set").exists()


def test_set_overrides_are_typed_by_the_config():
    from controller.policy.algorithms import parse_overrides

    got = parse_overrides(
        "hg-maddpg", ["gamma=0", "updates_per_step=16", "demo-q-filter=false", "actor_net=candidates"]
    )
    assert got == {"gamma": 0.0, "updates_per_step": 16, "demo_q_filter": False, "actor_net": "candidates"}
    assert isinstance(got["updates_per_step"], int) and isinstance(got["gamma"], float)
    assert parse_overrides("mappo", ["clip=0.1"]) == {"clip": 0.1}


@pytest.mark.parametrize("algo", ["hg-maddpg", "maddpg", "mappo"])
def test_shipped_checkpoints_beat_random(algo: str):
    """Each shipped checkpoint loads on paper-fig9 and beats `random` on P3 cost."""
    from controller.learning.evaluate import evaluate
    from controller.policy.names import checkpoint_path

    meta, _ = checkpoint.load(checkpoint_path(algo))
    assert meta["algo"] == algo and meta["scenario"] == "paper-fig9"
    scn = load("paper-fig9")
    learned = evaluate(scn, algo, episodes=64, seed=11)["metrics"]["p3_cost"]["mean"]
    rand = evaluate(scn, "random", episodes=64, seed=11)["metrics"]["p3_cost"]["mean"]
    assert learned < rand


@pytest.mark.slow
def test_a_checkpoint_for_another_shape_is_exit_2_naming_one_that_serves():
    r = cli("evaluate", "--policy", "mappo", "--scenario", "large", "--episodes", "2")
    assert r.returncode == 2 and "trained for agents = 3" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "use hg-maddpg or maddpg" in r.stderr


@pytest.mark.parametrize("algo", ["hg-maddpg", "maddpg"])
@pytest.mark.parametrize("preset", ["tiny", "default", "fig10", "large"])
def test_shipped_actors_serve_every_fleet(algo: str, preset: str):
    """The shipped HG-MADDPG and MADDPG actors (trained on paper-fig9, cloned on tiny and large
    too) decide on scenarios of other U and K_max; there they beat `random` (the tables of
    docs/results.md compare them with local, greedy and the oracle on 100+ episodes)."""
    from controller.learning.evaluate import evaluate

    scn = load(preset)
    learned = evaluate(scn, algo, episodes=16, seed=5)
    assert learned["failures"] < learned["tasks"]
    rand = evaluate(scn, "random", episodes=16, seed=5)["metrics"]["p3_cost"]["mean"]
    assert learned["metrics"]["p3_cost"]["mean"] < rand


def test_a_shared_actor_is_one_network_for_any_fleet_and_candidate_count():
    """actor_shared: one weight set (agents = 1) serves U = 2, K_max = 1 and U = 10, K_max = 6; the
    same observation row gives the same x₀ whichever fleet it sits in (parameters shared across
    agents, so no agent index enters)."""
    for algo, extra in (
        ("hg-maddpg", {"candidate_share": "chosen", "diffusion_predict": "x0"}),
        ("maddpg", {"candidate_share": "scored"}),
    ):
        cfg = {"actor_net": "candidates", "actor_shared": True, "candidate_hidden": 16, **extra}
        small = make_learner(algo, load("tiny"), 0, cfg)
        big = make_learner(algo, load("large"), 1, cfg)
        big.load_actor(small.state_dict_full(with_replay=False))
        env = RescueEnv(load("large"), 2, seed=3)
        x = big.act(env.obs, explore=False)
        assert x.shape == (2, 10, load("large").k_max + 2) and np.all(np.abs(x) <= 1)
        if algo == "maddpg":  # deterministic: agent 0's row alone gives agent 0's x₀
            alone = big.act(env.obs[:, :1], explore=False)
            np.testing.assert_allclose(alone[:, 0], x[:, 0], atol=1e-6)
        assert all(p.shape[0] == 1 for p in big.actor.parameters() if p.dim() == 3)


@pytest.mark.slow
def test_fleet_demonstrations_clone_other_scenarios_into_one_actor(tmp_path: Path):
    """demo_scenarios: the shared actor also clones greedy on other fleets; the policy it writes
    loads on those (and any other) scenarios, where the non-shared one is exit 2."""
    out = tmp_path / "fleet"
    over = {
        "actor_net": "candidates",
        "actor_shared": True,
        "candidate_hidden": 16,
        "candidate_share": "scored",
        "demo_loss": "decision",
        "demo_weight": 1.0,
        "demo_pretrain": 6,
        "demo_scenarios": "large",
        "batch": 32,
        "updates_per_step": 1,
    }
    train(
        "maddpg", load("tiny"), episodes=4, seed=0, out=out, worlds=4, overrides=over, demos="greedy", demo_episodes=4
    )
    meta, state = checkpoint.load(out / "checkpoint.pt", full=True)
    assert state["learner"]["fleet_demos"]["large"]["obs"].shape[1:] == (10, 11 + 4 * load("large").k_max)
    for preset in ("large", "default"):
        policy = load_policy(str(out / "policy.pt"), load(preset))
        ctx = RescueEnv(load(preset), 2, seed=0).context()
        d = policy(ctx)
        assert d.target.shape == (2, load(preset).uav.count)
    with pytest.raises(ValueError, match="demo_scenarios needs actor_shared"):
        MADDPGConfig(algo="maddpg", demo_scenarios="large")
    from sitl.model.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="nowhere"):
        train(
            "maddpg",
            load("tiny"),
            episodes=4,
            seed=0,
            out=tmp_path / "bad",
            worlds=4,
            overrides={**over, "demo_scenarios": "large,nowhere"},
            demos="greedy",
            demo_episodes=4,
        )
    assert not (tmp_path / "bad").exists()


def test_rewards_keep_a_scale_when_latency_has_no_weight():
    """S23's rewards are in units of V·τ; at V = 0 (the energy queue alone) the unit is τ, as for V = 1,
    so that a V-sweep down to 0 trains rather than dividing by zero."""
    scn = load("tiny")
    assert make_learner("maddpg", scn, 0).config.reward_scale == scn.episode.latency_weight * scn.tasks.deadline_s
    flat = scn.model_copy(update={"episode": scn.episode.model_copy(update={"latency_weight": 0.0})})
    assert make_learner("hg-maddpg", flat, 0).config.reward_scale == scn.tasks.deadline_s
