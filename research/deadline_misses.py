"""Diagnostic (docs/learning.md): which decisions of a policy miss deadlines?

For every task that a policy fails on paper-fig9 (200 episodes of SEED), print the policy's
target and ς beside greedy's decision for the same slot and state. Greedy is evaluated on the
policy's own trajectory, so both read the same observation.

    .venv/bin/python research/deadline_misses.py POLICY [SEED]

POLICY: a policy name (hg-maddpg, maddpg, local, …) or a checkpoint file; SEED defaults to 1000.
"""

import argparse

import numpy as np
import torch

from controller.decision.env import RescueEnv
from controller.policy.baselines import POLICIES
from controller.policy.registry import resolve_policy
from sitl.model.scenario import load

torch.set_num_threads(1)
SCN = load("paper-fig9")

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy", help="a policy name (hg-maddpg, maddpg, local, …) or a checkpoint file")
    ap.add_argument("seed", nargs="?", type=int, default=1000, help="evaluation seed (default 1000)")
    args = ap.parse_args()
    name, seed = args.policy, args.seed
    # a learned policy loads with seed 0, as the figures of docs/learning.md were measured
    policy = resolve_policy(name, SCN, seed if name in POLICIES else 0)
    greedy = resolve_policy("greedy", SCN)
    env = RescueEnv(SCN, 200, seed)
    airship = SCN.k_max  # the candidate index of the airship
    misses = 0
    while True:
        ctx = env.context()
        d, g = policy(ctx), greedy(ctx)
        r = env.step(d)
        for w, u in zip(*np.nonzero(~r.outcome.success)):
            misses += 1
            print(
                f"episode {w} UAV {u}: target {d.target[w, u]} ς {d.local_share[w, u]:.4f} | "
                f"greedy: target {g.target[w, u]} ς {g.local_share[w, u]:.4f} | "
                f"latency {r.outcome.latency[w, u]:.0f} s (airship = {airship})"
            )
        if r.done:
            break
    print(f"{misses} missed deadlines of {200 * SCN.episode.slots * SCN.uav.count} tasks")
