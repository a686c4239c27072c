"""Diagnostic (docs/learning.md): does a trained critic know when greedy beats local?

For a checkpoint of hg-maddpg or maddpg, every UAV in every slot takes greedy's decision where
its critic rates greedy's joint action above the same joint action with its own entry set to
local, and local's otherwise. This "critic-pick" policy is centralised (it needs every UAV's
observation), so it is a measurement of the critic, not a policy to ship. It prints its P3 cost
on 200 episodes of seed 1000 of paper-fig9 and the share of decisions where greedy was picked.

    .venv/bin/python research/critic_diagnostic.py [--corners] CHECKPOINT [CHECKPOINT ...]

`--corners`: the critic chooses instead among all K_max + 2 corners of the action space (local,
or a full offload to each valid GER slot or the airship), the other UAVs acting from their actors.
"""

import argparse
import json

import numpy as np
import torch

from controller.decision.observation import Decision, candidate_mask, decode_action, encode_decision
from controller.learning.evaluate import interval, run_episodes
from controller.policy.registry import resolve_policy
from sitl.model.scenario import load

torch.set_num_threads(1)
SCENARIO = load("paper-fig9")


def critic_pick(path: str) -> dict:
    learner = resolve_policy(path, SCENARIO).learner
    k, u = SCENARIO.k_max, learner.agents
    greedy, local = resolve_policy("greedy", SCENARIO), resolve_policy("local", SCENARIO)
    eye = torch.eye(u)[:, None, :, None]  # (U, 1, U, 1): agent u's own entry
    picked = []

    def make(first_world: int):
        def policy(ctx) -> Decision:
            g, loc = greedy(ctx), local(ctx)
            a_g = torch.from_numpy(encode_decision(g, k).astype(np.float32))  # (W, U, A)
            a_l = torch.from_numpy(encode_decision(loc, k).astype(np.float32))
            obs = torch.from_numpy(ctx.obs)
            with torch.no_grad():
                q_g = learner.critic(learner._joint(obs, a_g))[..., 0]  # (U, W)
                own_local = a_g[None] * (1 - eye) + a_l.transpose(0, 1)[:, :, None, :] * eye
                q_l = learner.critic(learner._joint(obs, own_local))[..., 0]
            pick = (q_g > q_l).T.numpy()  # (W, U)
            picked.append(pick.mean())
            return Decision(np.where(pick, g.target, loc.target), np.where(pick, g.local_share, loc.local_share))

        return policy

    ep = run_episodes(SCENARIO, make, 200, 1000)
    return {"checkpoint": path, "p3_cost": interval(ep.p3_cost), "greedy_picked": float(np.mean(picked))}


def corner_pick(path: str) -> dict:
    learner = resolve_policy(path, SCENARIO).learner
    k, u = SCENARIO.k_max, learner.agents
    eye = torch.eye(u)[:, None, :, None]
    # row c ≤ K: a full offload to candidate c; row K + 1: local
    corners = torch.from_numpy(
        encode_decision(Decision(np.r_[np.arange(k + 1), 0][None], np.r_[np.zeros(k + 1), 1.0][None]), k)[0]
    ).float()
    local_share = []

    def make(first_world: int):
        def policy(ctx) -> Decision:
            obs = torch.from_numpy(ctx.obs)
            own = torch.from_numpy(learner.act(ctx.obs, explore=False))  # (W, U, A)
            w = own.shape[0]
            q = []
            with torch.no_grad():
                for x in corners:
                    joint = own[None] * (1 - eye) + x.expand(u, w, 1, -1) * eye
                    q.append(learner.critic(learner._joint(obs, joint))[..., 0].T)  # (W, U)
            q = torch.stack(q, dim=-1).numpy()
            valid = np.concatenate([candidate_mask(ctx.mask), np.ones((w, u, 1), bool)], axis=-1)
            best = np.where(valid, q, -np.inf).argmax(axis=-1)
            d = decode_action(corners.numpy()[best], ctx.mask)
            local_share.append((d.local_share >= 1.0).mean())
            return d

        return policy

    ep = run_episodes(SCENARIO, make, 200, 1000)
    return {
        "checkpoint": path,
        "corners": True,
        "p3_cost": interval(ep.p3_cost),
        "completion": float(ep.completion_rate.mean()),
        "local": float(np.mean(local_share)),
    }


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--corners", action="store_true", help="choose among all K_max + 2 corners of the action space instead"
    )
    ap.add_argument("checkpoints", nargs="+", metavar="CHECKPOINT", help="hg-maddpg or maddpg policy files")
    args = ap.parse_args()
    pick = corner_pick if args.corners else critic_pick
    for path in args.checkpoints:
        print(json.dumps(pick(path)), flush=True)
