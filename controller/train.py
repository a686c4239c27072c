"""Training over the vectorised environment: `rescue-ctl train` (SPEC §10–§11).

One iteration runs one episode in each of W worlds (W = `worlds`), so
`--episodes N` is ceil(N / W) iterations. Off-policy learners (HG-MADDPG,
MADDPG) store every slot and update `updates_per_step` times per slot once
the replay is warm; MAPPO collects the I-slot rollout of all worlds and
updates at its end. Every iteration appends one row of scalars to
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

from policies import checkpoint
from sitl.model.scenario import Scenario
from sitl.model.scenario import load as load_scenario

from .env import RescueEnv
from .learned import load_learner_state, make_learner
from .observation import Decision

ALGOS = ("hg-maddpg", "maddpg", "mappo")
SCALARS = ("episodes", "charts/episode_reward", "charts/p3_cost", "charts/latency_s",
           "charts/completion_rate", "losses/critic", "losses/actor", "losses/policy",
           "losses/value", "losses/entropy", "charts/epsilon", "charts/updates",
           "losses/demo", "charts/demo_kept", "charts/updates_per_s", "charts/wall_s")


def config_class(algo: str):
    """The configuration dataclass of a learner."""
    if algo in ("hg-maddpg", "maddpg"):
        from policies.maddpg import MADDPGConfig
        return MADDPGConfig
    if algo == "mappo":
        from policies.mappo import MAPPOConfig
        return MAPPOConfig
    raise ValueError(f"algo {algo!r}")


def config_fields(algo: str) -> dict[str, str]:
    """{setting: type name ('int', 'float', 'bool', 'str')} of a learner's config, less `algo`."""
    from dataclasses import fields

    known = {f.name: f.type if isinstance(f.type, str) else f.type.__name__ for f in fields(config_class(algo))}
    known.pop("algo", None)
    return known


def parse_overrides(algo: str, pairs: list[str]) -> dict:
    """`KEY=VALUE` strings → {field: value} of the learner's config, typed by its fields
    (bool accepts true/false/1/0). Unknown keys and unparsable values raise ValueError."""
    known = config_fields(algo)
    out: dict = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or key not in known:
            raise ValueError(f"--set {pair!r}: expected KEY=VALUE with KEY one of {algo}'s settings: "
                             + ", ".join(sorted(known)))
        kind = known[key]
        try:
            if kind == "bool":
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                out[key] = text.lower() in ("true", "1")
            else:
                out[key] = {"int": int, "float": float, "str": str}[kind](text)
        except (ValueError, KeyError):
            raise ValueError(f"--set {pair!r}: {key} takes a {kind}") from None
    return out


def _episode_offpolicy(learner, env: RescueEnv) -> dict:
    obs, _ = env.reset()
    stats = _EpisodeStats(env)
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
            return {**stats.summary(), **losses}


def _episode_mappo(learner, env: RescueEnv) -> dict:
    obs, mask = env.reset()
    stats = _EpisodeStats(env)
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


class _EpisodeStats:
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
        return {"charts/episode_reward": float(self.ret.mean()),
                "charts/p3_cost": float(self.cost.mean() / self.slots),
                "charts/latency_s": self.lat / max(self.ok, 1),
                "charts/completion_rate": self.ok / self.n}


def _meta(algo, scenario: Scenario, seed: int, episodes_done: int, env, metrics: dict) -> dict:
    from .observation import candidate_layout, observation_size

    return {
        "algo": algo, "scenario": scenario.name, "scenario_digest": scenario.digest(),
        "scenario_values": scenario.model_dump(mode="json"),
        "shape": {"agents": scenario.uav.count, "obs_dim": observation_size(scenario.k_max),
                  "k_max": scenario.k_max, "layout": list(candidate_layout())},
        "seed": seed, "episodes": episodes_done, "code_version": checkpoint.code_version(),
        "metrics": metrics, "worlds": env.num_worlds,
    }


def _save(learner, algo, scenario, seed, out: Path, episodes_done, env, metrics) -> None:
    meta = _meta(algo, scenario, seed, episodes_done, env, metrics)
    full = {"learner": learner_state(learner, full=True),
            "world_rngs": [rng.bit_generator.state for rng in env.world._rngs],
            "torch_rng": torch.get_rng_state()}
    checkpoint.save(out / "checkpoint.pt", meta, full)
    checkpoint.save(out / "policy.pt", meta, {"learner": learner_state(learner, full=False)})


def train(
    algo: str, scenario: Scenario, episodes: int, seed: int, out: Path, resume: bool = False,
    worlds: int = 16, save_every: int = 50, overrides: dict | None = None,
    progress: Callable[[int, dict], None] | None = None,
    demos: str | None = None, demo_episodes: int = 0,
) -> dict:
    """Train and write out/; returns the last iteration's scalars.

    `demos` names a heuristic (e.g. "greedy") whose `demo_episodes` episodes, in worlds of
    their own (first world 10⁶), seed the replay and the behaviour-cloning set of the
    off-policy learners before training (DDPG from demonstrations; weight `demo_weight`).
    `progress(episodes, row)` is called after each iteration, and during `demo_pretrain` as
    (0, {"pretrain": updates done, losses…}) every 100 updates.
    """
    if algo not in ALGOS:
        raise ValueError(f"algo {algo!r}")
    torch.manual_seed(seed)
    worlds = max(1, min(worlds, episodes))
    env = RescueEnv(scenario, worlds, seed)
    learner = make_learner(algo, scenario, seed, overrides)
    # other scenarios' demonstrations (a shared actor): a bad name stops before out/ is written
    names = getattr(learner.config, "demo_scenarios", "").split(",")
    fleet = [(n.strip(), load_scenario(n.strip())) for n in names if n.strip()]
    episodes_done, start = 0, time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "scalars.csv"
    if resume:
        meta, state = checkpoint.load(out / "checkpoint.pt", full=True)
        from .observation import observation_size

        checkpoint.check_shape(meta, out / "checkpoint.pt", scenario.uav.count,
                               observation_size(scenario.k_max), scenario.k_max)
        if meta.get("algo") != algo:
            raise checkpoint.CheckpointError(
                f"checkpoint '{out / 'checkpoint.pt'}': trained with {meta.get('algo')}, not {algo}")
        if meta.get("worlds") != worlds:
            raise checkpoint.CheckpointError(
                f"checkpoint '{out / 'checkpoint.pt'}': trained with {meta.get('worlds')} worlds, not {worlds}")
        try:
            load_learner_state(learner, state["learner"])
            for rng, st in zip(env.world._rngs, state["world_rngs"], strict=True):
                rng.bit_generator.state = st
            torch.set_rng_state(state["torch_rng"])
            episodes_done = int(meta["episodes"])
        except (KeyError, RuntimeError, TypeError, ValueError) as exc:
            raise checkpoint.CheckpointError(
                f"checkpoint '{out / 'checkpoint.pt'}': does not load ({type(exc).__name__})") from None
    else:
        with csv_path.open("w", newline="") as f:
            csv.writer(f).writerow(SCALARS)

    if demos and not resume:
        if algo == "mappo":
            raise ValueError("demonstrations apply to the off-policy learners (hg-maddpg, maddpg)")
        _store_demos(learner, scenario, demos, demo_episodes, worlds, seed)
        for name, other in fleet:
            _store_demos(learner, other, demos, demo_episodes, worlds, seed, source=name)
    if getattr(learner.config, "demo_pretrain", 0) and not resume:  # MADDPG.pretrain refuses it without demos
        t0 = time.perf_counter()
        report = None if progress is None else (lambda done, losses: progress(0, {"pretrain": done, **losses}))
        row = {"episodes": 0, **learner.pretrain(report), "charts/updates": _updates(learner),
               "charts/updates_per_s": _updates(learner) / (time.perf_counter() - t0),
               "charts/wall_s": time.perf_counter() - start}
        _append_row(csv_path, row)
        checkpoint.save(out / "policy-pretrained.pt", _meta(algo, scenario, seed, 0, env, row),
                        {"learner": learner_state(learner, full=False)})
    run_episode = _episode_mappo if algo == "mappo" else _episode_offpolicy
    row: dict = {}
    iteration = 0
    while episodes_done < episodes:
        t0, u0 = time.perf_counter(), _updates(learner)
        row = run_episode(learner, env)
        episodes_done += worlds
        iteration += 1
        dt = time.perf_counter() - t0
        row.update({"episodes": episodes_done, "charts/updates": _updates(learner),
                    "charts/updates_per_s": (_updates(learner) - u0) / dt,
                    "charts/wall_s": time.perf_counter() - start})
        if algo != "mappo":
            row["charts/epsilon"] = learner.epsilon
        _append_row(csv_path, row)
        if progress is not None:
            progress(worlds, row)
        if iteration % save_every == 0:
            _save(learner, algo, scenario, seed, out, episodes_done, env, row)
    _save(learner, algo, scenario, seed, out, episodes_done, env, row)
    return row


def _store_demos(learner, scenario: Scenario, name: str, episodes: int, worlds: int, seed: int,
                 source: str | None = None) -> None:
    """Roll out heuristic `name`; its transitions go to the replay and the demonstration set.
    `source` (another scenario, for a shared actor): to that scenario's demonstration set only."""
    from .observation import encode_decision, observation_scale
    from .registry import resolve_policy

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

