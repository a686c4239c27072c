"""Training over the vectorised environment: `rescue-ctl train` (SPEC §10–§11).

One iteration runs one episode in each of W worlds (W = `worlds`), so
`--episodes N` is ceil(N / W) iterations, each the one its algorithm's row names
(`controller.learning.episodes`: off-policy learners update from a replay every
slot, on-policy ones on the rollout at its end). Every iteration appends one row of scalars to
`scalars.csv`; `checkpoint.pt` (everything, for `--resume`) and `policy.pt`
(networks and metadata only, small) are written at the end and every
`save_every` iterations. With `demo_pretrain` (off-policy learners with demonstrations) the
pre-trained networks are kept as `policy-pretrained.pt`, and scalars.csv's first row (episode 0)
is the pre-training's.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from controller.decision.env import RescueEnv
from controller.policy.algorithms import algorithm as algorithm_of
from controller.policy.algorithms import names_where
from controller.policy.learned import load_learner_state
from policies import checkpoint
from sitl.model.scenario import Scenario
from sitl.model.scenario import load as load_scenario

from .episodes import run as run_iteration

SCALARS = (
    "episodes",
    "charts/episode_reward",
    "charts/p3_cost",
    "charts/latency_s",
    "charts/completion_rate",
    "losses/critic",
    "losses/actor",
    "losses/policy",
    "losses/value",
    "losses/entropy",
    "charts/epsilon",
    "charts/updates",
    "losses/demo",
    "charts/demo_kept",
    "charts/updates_per_s",
    "charts/wall_s",
)


def _meta(algo, scenario: Scenario, seed: int, episodes_done: int, env, metrics: dict) -> dict:
    from controller.decision.observation import candidate_layout, observation_size

    return {
        "algo": algo,
        "scenario": scenario.name,
        "scenario_digest": scenario.digest(),
        "scenario_values": scenario.model_dump(mode="json"),
        "shape": {
            "agents": scenario.uav.count,
            "obs_dim": observation_size(scenario.k_max),
            "k_max": scenario.k_max,
            "layout": list(candidate_layout()),
        },
        "seed": seed,
        "episodes": episodes_done,
        "code_version": checkpoint.code_version(),
        "metrics": metrics,
        "worlds": env.num_worlds,
    }


def _save(learner, algo, scenario, seed, out: Path, episodes_done, env, metrics) -> None:
    meta = _meta(algo, scenario, seed, episodes_done, env, metrics)
    full = {
        "learner": learner_state(learner, full=True),
        "world_rngs": [rng.bit_generator.state for rng in env.world._rngs],
        "torch_rng": torch.get_rng_state(),
    }
    checkpoint.save(out / "checkpoint.pt", meta, full)
    checkpoint.save(out / "policy.pt", meta, {"learner": learner_state(learner, full=False)})


def train(
    algo: str,
    scenario: Scenario,
    episodes: int,
    seed: int,
    out: Path,
    resume: bool = False,
    worlds: int = 16,
    save_every: int = 50,
    overrides: dict | None = None,
    progress: Callable[[int, dict], None] | None = None,
    demos: str | None = None,
    demo_episodes: int = 0,
) -> dict:
    """Train and write out/; returns the last iteration's scalars. A `resume` of a run that
    already holds `episodes` episodes trains nothing, rewrites nothing and returns the scalars
    its checkpoint holds, with "complete": True.

    `demos` names a heuristic (e.g. "greedy") whose `demo_episodes` episodes, in worlds of
    their own (first world 10⁶), seed the replay and the behaviour-cloning set of the
    off-policy learners before training (DDPG from demonstrations; weight `demo_weight`).
    `progress(episodes, row)` is called after each iteration, and during `demo_pretrain` as
    (0, {"pretrain": updates done, losses…}) every 100 updates.
    """
    spec = algorithm_of(algo)
    torch.manual_seed(seed)
    worlds = max(1, min(worlds, episodes))
    env = RescueEnv(scenario, worlds, seed)
    learner = spec.make_learner(scenario, seed, overrides)
    # other scenarios' demonstrations (a shared actor): a bad name stops before out/ is written
    names = getattr(learner.config, "demo_scenarios", "").split(",")
    fleet = [(n.strip(), load_scenario(n.strip())) for n in names if n.strip()]
    episodes_done, start = 0, time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "scalars.csv"
    if resume:
        meta, state = checkpoint.load(out / "checkpoint.pt", full=True)
        from controller.decision.observation import observation_size

        checkpoint.check_shape(
            meta, out / "checkpoint.pt", scenario.uav.count, observation_size(scenario.k_max), scenario.k_max
        )
        if meta.get("algo") != algo:
            raise checkpoint.CheckpointError(
                f"checkpoint '{out / 'checkpoint.pt'}': trained with {meta.get('algo')}, not {algo}"
            )
        if meta.get("worlds") != worlds:
            raise checkpoint.CheckpointError(
                f"checkpoint '{out / 'checkpoint.pt'}': trained with {meta.get('worlds')} worlds, not {worlds}"
            )
        try:
            load_learner_state(learner, state["learner"])
            for rng, st in zip(env.world._rngs, state["world_rngs"], strict=True):
                rng.bit_generator.state = st
            torch.set_rng_state(state["torch_rng"])
            episodes_done = int(meta["episodes"])
        except (KeyError, RuntimeError, TypeError, ValueError) as exc:
            raise checkpoint.CheckpointError(
                f"checkpoint '{out / 'checkpoint.pt'}': does not load ({type(exc).__name__})"
            ) from None
        if episodes_done >= episodes:  # nothing to train: out/ is left as it is
            return {**meta.get("metrics", {}), "episodes": episodes_done, "complete": True}
    else:
        with csv_path.open("w", newline="") as f:
            csv.writer(f).writerow(SCALARS)

    if demos and not resume:
        if not spec.off_policy:
            learners = ", ".join(names_where(off_policy=True))
            raise ValueError(f"demonstrations apply to the off-policy learners ({learners})")
        _store_demos(learner, scenario, demos, demo_episodes, worlds, seed)
        for name, other in fleet:
            _store_demos(learner, other, demos, demo_episodes, worlds, seed, source=name)
    if getattr(learner.config, "demo_pretrain", 0) and not resume:  # MADDPG.pretrain refuses it without demos
        t0 = time.perf_counter()
        report = None if progress is None else (lambda done, losses: progress(0, {"pretrain": done, **losses}))
        row = {
            "episodes": 0,
            **learner.pretrain(report),
            "charts/updates": _updates(learner),
            "charts/updates_per_s": _updates(learner) / (time.perf_counter() - t0),
            "charts/wall_s": time.perf_counter() - start,
        }
        _append_row(csv_path, row)
        checkpoint.save(
            out / "policy-pretrained.pt",
            _meta(algo, scenario, seed, 0, env, row),
            {"learner": learner_state(learner, full=False)},
        )
    row: dict = {}
    iteration = 0
    while episodes_done < episodes:
        t0, u0 = time.perf_counter(), _updates(learner)
        row = run_iteration(spec, learner, env)
        episodes_done += worlds
        iteration += 1
        dt = time.perf_counter() - t0
        row.update(
            {
                "episodes": episodes_done,
                "charts/updates": _updates(learner),
                "charts/updates_per_s": (_updates(learner) - u0) / dt,
                "charts/wall_s": time.perf_counter() - start,
            }
        )
        _append_row(csv_path, row)
        if progress is not None:
            progress(worlds, row)
        if iteration % save_every == 0:
            _save(learner, algo, scenario, seed, out, episodes_done, env, row)
    _save(learner, algo, scenario, seed, out, episodes_done, env, row)
    return row


def _store_demos(
    learner, scenario: Scenario, name: str, episodes: int, worlds: int, seed: int, source: str | None = None
) -> None:
    """Roll out heuristic `name`; its transitions go to the replay and the demonstration set.
    `source` (another scenario, for a shared actor): to that scenario's demonstration set only."""
    from controller.decision.observation import encode_decision, observation_scale
    from controller.policy.registry import resolve_policy

    scale = None if source is None else observation_scale(scenario)

    first = 10**6
    for start in range(0, episodes, worlds):
        w = min(worlds, episodes - start)
        env = RescueEnv(scenario, w, seed, first_world=first + start)
        policy = resolve_policy(name, scenario, seed, first + start)
        while True:
            ctx = env.context()
            d = policy(ctx)
            act = encode_decision(d, scenario.k_max).astype(np.float32)
            r = env.step(d)
            if source is None:
                learner.store(ctx.obs, act, r.reward, r.obs, r.done)
            learner.add_demos(ctx.obs, act, source=source, scale=scale)
            if r.done:
                break


def learner_state(learner, full: bool) -> dict:
    """What a checkpoint keeps of a learner; `full` adds optimisers, replay and RNG state."""
    if hasattr(learner, "state_dict_full"):
        return learner.state_dict_full(with_replay=full)
    return learner.state_dict()


def _updates(learner) -> int:
    return int(getattr(learner, "updates", 0))


def _append_row(csv_path: Path, row: dict) -> None:
    with csv_path.open("a", newline="") as f:
        csv.writer(f).writerow([_fmt(row.get(k)) for k in SCALARS])


def _fmt(value) -> str:
    if value is None:
        return ""
    return f"{value:.6g}" if isinstance(value, float) else str(value)
