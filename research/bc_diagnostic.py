"""Diagnostic (docs/learning.md): can an actor imitate greedy from the S25 observation?

Supervised behaviour cloning of an MLP actor (256 units, Adam 1e-3, 4000 steps of 512) on 1000
greedy episodes of paper-fig9 (worlds 10**6…), checked on 200 held-out episodes and evaluated
on 200 episodes of seed 1000. `--candidate-features` appends each candidate's mean-channel
remote time and energy and the local time and energy (greedy's own inputs) to the observation.

    .venv/bin/python research/bc_diagnostic.py [--candidate-features] [--episodes 1000] [--steps 4000]

`--episodes` sets the greedy episodes cloned (5 slots each), `--steps` the Adam steps.
"""

import argparse
import time

import numpy as np
import torch

from controller.decision.env import RescueEnv
from controller.decision.observation import candidate_mask, decode_action, encode_decision
from controller.learning.evaluate import interval, run_episodes
from controller.policy.registry import resolve_policy
from policies.nets import AgentMLP
from sitl.model.scenario import load
from sitl.model.world import ChannelDraws, evaluate_slot

torch.set_num_threads(1)

scn = load("paper-fig9")
K = scn.k_max
tau = scn.tasks.deadline_s
eb = scn.energy_budget_wh


def cand_features(ctx):
    view = ctx.view
    w, u = ctx.areas.shape
    k = ctx.mask.shape[-1]
    valid = candidate_mask(ctx.mask)
    cands = np.where(valid, np.arange(k + 1), k)
    target = np.concatenate([cands, cands], -1)
    share = np.concatenate([np.zeros((w, u, k + 1)), np.ones((w, u, k + 1))], -1)
    out = evaluate_slot(
        view,
        ctx.areas,
        target,
        share,
        ChannelDraws.mean(target.shape, scn),
        airship_users=np.ones((w, target.shape[-1]), dtype=np.int64),
    )
    off, on = slice(0, k + 1), slice(k + 1, 2 * (k + 1))
    t_rem = np.where(valid, out.t_remote[..., off], 10 * tau) / tau
    e_off = np.where(valid, (out.e_tran + out.e_prop + out.e_dete)[..., off], 0) / 3600 / eb
    t_loc = out.t_local[..., on][..., :1] / tau
    e_loc = ((out.e_comp + out.e_prop + out.e_dete)[..., on][..., :1]) / 3600 / eb
    f = np.concatenate([np.log1p(t_rem), e_off, np.log1p(t_loc), e_loc], -1)
    return f.astype(np.float32)


_ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
_ap.add_argument(
    "--candidate-features", action="store_true", help="append greedy's own per-candidate inputs to the observation"
)
_ap.add_argument("--episodes", type=int, default=1000, help="greedy episodes cloned (5 slots each)")
_ap.add_argument("--steps", type=int, default=4000, help="Adam steps")
_args = _ap.parse_args()
WITH_FEATURES, EPISODES, STEPS = _args.candidate_features, _args.episodes, _args.steps


def aug(ctx):
    return np.concatenate([ctx.obs, cand_features(ctx)], -1) if WITH_FEATURES else ctx.obs


def collect(n, first):
    O, A, M = [], [], []
    env = RescueEnv(scn, n, 0, first_world=first)
    pol = resolve_policy("greedy", scn)
    while True:
        ctx = env.context()
        d = pol(ctx)
        O.append(aug(ctx))
        A.append(encode_decision(d, K))
        M.append(ctx.mask)
        r = env.step(d)
        if r.done:
            break
    return np.concatenate(O).astype(np.float32), np.concatenate(A).astype(np.float32), np.concatenate(M)


O, A, M = collect(EPISODES, 10**6)
Ov, Av, Mv = collect(200, 2 * 10**6)
print(O.shape)
U, N = O.shape[1], O.shape[2]
net = AgentMLP(U, N, A.shape[-1], 256)
opt = torch.optim.Adam(net.parameters(), lr=1e-3)
To, Ta = torch.from_numpy(O.transpose(1, 0, 2).copy()), torch.from_numpy(A.transpose(1, 0, 2).copy())
Vo = torch.from_numpy(Ov.transpose(1, 0, 2).copy())
rng = np.random.default_rng(0)
t0 = time.time()
for step in range(STEPS + 1):
    idx = torch.from_numpy(rng.integers(0, O.shape[0], 512))
    loss = (torch.tanh(net(To[:, idx])) - Ta[:, idx]).pow(2).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
    if step % max(STEPS // 4, 1) == 0:
        with torch.no_grad():
            x = torch.tanh(net(Vo)).numpy().transpose(1, 0, 2)
        d = decode_action(x, Mv)
        g = decode_action(Av, Mv)
        print(
            step,
            round(loss.item(), 4),
            "target agree",
            round(float((d.target == g.target).mean()), 3),
            "share mae",
            round(float(np.abs(d.local_share - g.local_share).mean()), 3),
            round(time.time() - t0, 1),
        )


def pol_factory(first):
    def pol(ctx):
        with torch.no_grad():
            x = torch.tanh(net(torch.from_numpy(aug(ctx).transpose(1, 0, 2).copy()))).numpy().transpose(1, 0, 2)
        return decode_action(x, ctx.mask)

    return pol


ep = run_episodes(scn, pol_factory, 200, 1000)
print(
    "BC-MLP" + (" + candidate features" if WITH_FEATURES else ""),
    "P3",
    interval(ep.p3_cost),
    "lat",
    interval(ep.latency_s)["mean"],
    "compl",
    ep.completion_rate.mean(),
)
