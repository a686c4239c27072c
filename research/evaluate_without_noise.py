"""Evaluate HG-MADDPG checkpoints with the sampler's draws set to zero (docs/learning.md).

`rescue-ctl evaluate` samples the DDPM actor as S10 says (x_T ~ N(0, I), noise at every step
but the last). This runs the same evaluation with `Diffusion.sample_without_noise` instead:
200 episodes of seed 1000 on paper-fig9, one JSON line per checkpoint.

    .venv/bin/python research/evaluate_without_noise.py CHECKPOINT [CHECKPOINT ...]
"""

import argparse
import json
import sys

import torch

from controller.learning.evaluate import interval, run_episodes
from controller.policy.registry import resolve_policy
from sitl.model.scenario import load

torch.set_num_threads(1)
SCENARIO = load("paper-fig9")

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("checkpoints", nargs="+", metavar="CHECKPOINT", help="hg-maddpg policy files")
for path in ap.parse_args().checkpoints:
    policy = resolve_policy(path, SCENARIO)
    if policy.algo != "hg-maddpg":
        sys.exit(f"{path}: a {policy.algo} checkpoint; only hg-maddpg samples a chain")
    learner = policy.learner
    learner.policy = lambda actor, obs: learner.actor_x0(actor, obs, noiseless=True)
    ep = run_episodes(SCENARIO, lambda first: policy, 200, 1000)
    print(
        json.dumps(
            {"checkpoint": path, "p3_cost": interval(ep.p3_cost), "completion": float(ep.completion_rate.mean())}
        ),
        flush=True,
    )
