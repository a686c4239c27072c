"""Diagnostic (docs/learning.md): which actor can imitate greedy precisely from S25?

Supervised cloning of greedy on paper-fig9 (EPISODES episodes of worlds 10**6…, Adam 1e-3,
STEPS steps of 512 slots), evaluated on 200 episodes of seed 1000 (local 57.78, greedy 52.75):

- `head`: a per-candidate classifier. One shared two-layer network scores each GER slot and the
  airship from [own features, that candidate's features, is-airship]; cross-entropy on greedy's
  target where greedy offloads. The share comes from a head on the chosen candidate's features.
- `diffusion-mlp`, `diffusion-candidates`: the S10 DDPM actor trained with the S37 denoising
  loss only, with SPEC's MLP ε-network (256 units) or the per-candidate one (--hidden units).
  Both are evaluated with the usual noisy sampler and with a deterministic one (x_T = 0, no noise).
- `chain-mlp`, `chain-candidates`: the same actors trained through the whole sampler with
  `policies.nets.decision_cloning_loss` on the unclipped x₀ (cross-entropy on the target,
  squared error on the share) instead of S37.

    .venv/bin/python research/bc_candidates.py MODE [EPISODES] [STEPS] [SEED] [--hidden H]
        [--share pool|chosen|scored] [--predict epsilon|x0] [--local-margin M]

SEED (default 0) seeds torch and the batches and moves the cloned worlds to 10**6 + SEED·10**5;
the evaluation episodes stay those of seed 1000.
"""

import json

import numpy as np
import torch
from torch import nn

from controller.decision.env import RescueEnv
from controller.decision.observation import Decision, candidate_layout, candidate_mask, decode_action, encode_decision
from controller.learning.evaluate import interval, run_episodes
from controller.policy.registry import resolve_policy
from policies.diffusion import Diffusion
from policies.nets import candidate_features, decision_cloning_loss
from sitl.model.scenario import load

torch.set_num_threads(1)
SCN = load("paper-fig9")
K = SCN.k_max
OWN, PER_GER, _ = candidate_layout()


def collect(episodes: int, first: int):
    """Greedy's slots: observations (S, U, N), targets and shares (S, U), candidate masks."""
    obs, target, share, mask = [], [], [], []
    env = RescueEnv(SCN, episodes, 0, first_world=first)
    greedy = resolve_policy("greedy", SCN)
    while True:
        ctx = env.context()
        d = greedy(ctx)
        obs.append(ctx.obs), target.append(d.target), share.append(d.local_share)
        mask.append(candidate_mask(ctx.mask))
        if env.step(d).done:
            return [torch.from_numpy(np.concatenate(x)) for x in (obs, target, share, mask)]


class CandidateHead(nn.Module):
    def __init__(self, hidden: int = 128):
        super().__init__()
        self.body = nn.Sequential(nn.Linear(OWN + PER_GER + 1, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.score = nn.Linear(hidden, 1)
        self.share = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, obs, mask):
        """obs (B, N), mask (B, K+1) → masked scores (B, K+1), ς if each were chosen (B, K+1)."""
        h = self.body(candidate_features(obs, candidate_layout(), K))
        return self.score(h)[..., 0].masked_fill(~mask, -1e9), torch.sigmoid(self.share(h)[..., 0])


def train_head(obs, target, share, mask, steps: int, rng):
    net = CandidateHead()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    obs, target, share, mask = (x.flatten(0, 1) for x in (obs, target, share, mask))
    for _ in range(steps):
        i = torch.from_numpy(rng.integers(0, len(obs), 512))
        logits, shares = net(obs[i], mask[i])
        off = (share[i] < 0.999).float()  # where greedy keeps it local the target is moot
        ce = (nn.functional.cross_entropy(logits, target[i], reduction="none") * off).sum()
        chosen = shares[torch.arange(len(i)), target[i]]
        local = mask[i].float() * (1 - off)[:, None]  # local: ς = 1 whichever target
        share_err = ((chosen - share[i].float()).pow(2) * off).sum() + (
            ((shares - 1).pow(2) * local).sum(1) / local.sum(1).clamp(min=1)
        ).sum()
        loss = (ce + 10 * share_err) / len(i)
        opt.zero_grad(), loss.backward(), opt.step()

    def policy(ctx) -> Decision:
        w, u, n = ctx.obs.shape
        with torch.no_grad():
            logits, shares = net(
                torch.from_numpy(ctx.obs.reshape(w * u, n)),
                torch.from_numpy(candidate_mask(ctx.mask).reshape(w * u, -1)),
            )
        t = logits.argmax(-1)
        return Decision(t.numpy().reshape(w, u), shares[torch.arange(len(t)), t].double().numpy().reshape(w, u))

    return {"": policy}


def train_diffusion(
    obs,
    target,
    share,
    mask,
    steps: int,
    rng,
    per_candidate: bool,
    chain: bool,
    hidden: int,
    share_from: str,
    predict: str,
    local_margin: float = 0.0,
):
    act = torch.from_numpy(encode_decision(Decision(target.numpy(), share.numpy()), K).astype(np.float32))
    o, a = obs.transpose(0, 1).contiguous(), act.transpose(0, 1).contiguous()  # (U, S, …)
    net = Diffusion(
        o.shape[0],
        o.shape[2],
        K + 2,
        5,
        hidden if per_candidate else 256,
        candidates=candidate_layout() if per_candidate else None,
        share_from=share_from,
        predict=predict,
    )
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(steps):
        i = torch.from_numpy(rng.integers(0, o.shape[1], 512))
        if chain:  # the decision loss on the sampled x₀, through the whole chain
            x = net.sample(o[:, i], gen, clip=False)
            tg, sh, mk = (v.transpose(0, 1)[:, i] for v in (target, share, mask))
            loss = decision_cloning_loss(x, tg, sh, mk, local_margin=local_margin).mean()
        else:
            loss = net.loss(a[:, i], o[:, i], generator=gen)
        opt.zero_grad(), loss.backward(), opt.step()

    def make(deterministic: bool):
        def policy(ctx) -> Decision:
            o = torch.from_numpy(np.ascontiguousarray(ctx.obs.transpose(1, 0, 2)))
            with torch.no_grad():
                x = net.sample_without_noise(o) if deterministic else net.sample(o, gen)
            return decode_action(x.numpy().transpose(1, 0, 2), ctx.mask)

        return policy

    return {"noisy": make(False), "deterministic": make(True)}


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("head", "diffusion-mlp", "diffusion-candidates", "chain-mlp", "chain-candidates"))
    ap.add_argument("episodes", nargs="?", type=int, default=1000)
    ap.add_argument("steps", nargs="?", type=int, default=4000)
    ap.add_argument("seed", nargs="?", type=int, default=0)
    ap.add_argument("--hidden", type=int, default=64, help="units per candidate of the per-candidate ε-network")
    ap.add_argument("--share", choices=("pool", "chosen", "scored"), default="pool", help="Diffusion(share_from=…)")
    ap.add_argument("--predict", choices=("epsilon", "x0"), default="epsilon", help="Diffusion(predict=…)")
    ap.add_argument(
        "--local-margin", type=float, default=0.0, help="chain modes: decision_cloning_loss(local_margin=…)"
    )
    args = ap.parse_args()
    mode, episodes, steps, seed = args.mode, args.episodes, args.steps, args.seed
    torch.manual_seed(seed)
    data = collect(episodes, 10**6 + seed * 10**5)
    rng = np.random.default_rng(seed)
    if mode == "head":
        policies = train_head(*data, steps, rng)
    else:
        policies = train_diffusion(
            *data,
            steps,
            rng,
            per_candidate=mode.endswith("candidates"),
            chain=mode.startswith("chain"),
            hidden=args.hidden,
            share_from=args.share,
            predict=args.predict,
            local_margin=args.local_margin,
        )
    for name, policy in policies.items():
        ep = run_episodes(SCN, lambda first: policy, 200, 1000)
        print(
            json.dumps(
                {
                    "mode": mode,
                    "sampler": name or None,
                    "episodes": episodes,
                    "steps": steps,
                    "seed": seed,
                    "hidden": args.hidden,
                    "share": args.share,
                    "predict": args.predict,
                    "local_margin": args.local_margin,
                    "p3_cost": interval(ep.p3_cost),
                    "latency_s": float(np.nanmean(ep.latency_s)),
                    "completion": float(ep.completion_rate.mean()),
                }
            ),
            flush=True,
        )
