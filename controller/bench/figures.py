"""`rescue-ctl bench`: performance figures as ratios against anchors run in the same process.

Absolute rates move with the machine's load; a ratio of two measurements
taken back to back in one process moves much less, so the targets are ratios
(plus an absolute environment rate target on paper-fig9).
"""

from __future__ import annotations

import platform
import re
import time
from collections.abc import Callable

import numpy as np
from scipy.optimize import linear_sum_assignment

from controller.decision.areas import area_costs, select_areas
from controller.decision.env import RescueEnv
from controller.decision.slot import ActorPolicy, decide
from controller.policy.learned import load_policy, make_learner
from sitl.model.offload import airship_users, served_by
from sitl.model.scenario import load
from sitl.model.world import ChannelDraws, SlotOutcome, evaluate_slot


def _rate(work: Callable[[], int], seconds: float, warm_up: bool = True) -> float:
    """Units of work per second, repeating `work` (which returns its units) for ≥ seconds."""
    if warm_up:
        work()
    done, start = 0, time.perf_counter()
    while True:
        done += work()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return done / elapsed


def _paired_rates(works: list[Callable[[], int]], seconds: float, blocks: int = 8) -> list[float]:
    """The rates of `works` measured side by side: `blocks` rounds, each running every work for
    seconds / blocks in turn; each work's best block counts. On a shared, noisy machine a
    neighbour's burst then slows one block of each work, not the whole of one of them."""
    for work in works:
        work()  # warm-up
    best = [0.0] * len(works)
    for _ in range(blocks):
        for i, work in enumerate(works):
            best[i] = max(best[i], _rate(work, seconds / blocks, warm_up=False))
    return best


def _episode_runner(env: RescueEnv, rng: np.random.Generator) -> Callable[[], int]:
    """One full episode with random raw actions x₀: reset, S24, S25, S26, the slot, S20."""
    u = env.scenario.uav.count

    def run() -> int:
        env.reset()
        steps = 0
        while True:
            action = rng.uniform(-1, 1, (env.num_worlds, u, env.act_size))
            steps += 1
            if env.step_action(action).done:
                return steps * env.num_worlds * u

    return run


def _uav_loop_runner(env: RescueEnv, rng: np.random.Generator) -> Callable[[], int]:
    """The per-UAV anchor: one world whose slot is stepped UAV by UAV.

    The same functions as the batched env (S24 once per slot, as it is a joint
    assignment; the decision path S25, S26 and the slot physics per UAV; S20 and
    the commit once), with n_g counted from all UAVs' decisions first. It skips
    the separation push, so it does slightly less work than the batched step.
    """
    world, scn = env.world, env.scenario
    u = scn.uav.count
    actor = ActorPolicy(lambda obs: rng.uniform(-1, 1, (1, 1, env.act_size)))

    def run() -> int:
        env.reset()
        steps = 0
        while not world.done:
            view = world.view()
            areas = select_areas(view)
            draws = world.realised_draws()
            decisions = []
            for i in range(u):
                one = slice(i, i + 1)
                decisions.append(decide(view.for_uavs(one), env.queues.q[:, one], actor, areas=areas[:, one])[1])
            target = np.concatenate([d.target for d in decisions], axis=1)[..., None]
            share = np.concatenate([d.local_share for d in decisions], axis=1)[..., None]
            _, _, _, airship, _ = served_by(view, areas, target)
            n_g = airship_users(airship, share < 1)
            chosen = draws.gather(target)
            parts = []
            for i in range(u):
                one = slice(i, i + 1)
                mine = ChannelDraws(
                    *(
                        a[:, one]
                        for a in (chosen.fading_los, chosen.fading_nlos, chosen.shadow_los_db, chosen.shadow_nlos_db)
                    )
                )
                parts.append(
                    evaluate_slot(
                        view.for_uavs(one), areas[:, one], target[:, one], share[:, one], mine, airship_users=n_g
                    ).squeeze()
                )
            out = SlotOutcome(
                **{name: np.concatenate([getattr(p, name) for p in parts], axis=1) for name in parts[0].__dict__}
            )
            env.queues.update(out.energy_wh)
            world.advance(areas, out)
            steps += 1
        return steps * u

    return run


def env_throughput(preset: str, worlds: int, seconds: float) -> dict:
    """Agent-slots/s at W worlds against one world stepped in a Python loop over UAVs.

    A second, stricter anchor is reported beside it: the same env at W = 1
    stepped world by world, with its UAV axis vectorised.
    """
    scn = load(preset)
    rng = np.random.default_rng(0)
    batched, anchor, strict = _paired_rates(
        [
            _episode_runner(RescueEnv(scn, worlds, seed=0), rng),
            _uav_loop_runner(RescueEnv(scn, 1, seed=0), rng),
            _episode_runner(RescueEnv(scn, 1, seed=0), rng),
        ],
        seconds,
    )
    return {
        "name": f"env throughput {preset} W={worlds}",
        "unit": "agent-slots/s",
        "value": batched,
        "anchor": anchor,
        "anchor_is": "one world stepped in a Python loop over UAVs",
        "ratio": batched / anchor,
        "strict_anchor": strict,
        "strict_anchor_is": "same env, W=1, stepped world by world (UAV axis vectorised)",
        "strict_ratio": batched / strict,
        "target": "≥ 20×" + (", ≥ 200000/s" if preset == "paper-fig9" else ""),
    }


def area_selection(preset: str, worlds: int, seconds: float) -> dict:
    """Time per world of S24 (costs + solve) against a bare linear_sum_assignment on the same matrix."""
    scn = load(preset)
    env = RescueEnv(scn, worlds, seed=0)
    view = env.view
    cost = area_costs(view)

    def full() -> int:
        select_areas(view)
        return worlds

    def bare() -> int:
        for w in range(worlds):
            linear_sum_assignment(cost[w])
        return worlds

    t_full, t_bare = (1.0 / r for r in _paired_rates([full, bare], seconds))
    return {
        "name": f"area selection {preset} W={worlds}",
        "unit": "µs/world",
        "value": t_full * 1e6,
        "anchor": t_bare * 1e6,
        "anchor_is": "bare linear_sum_assignment on the same cost matrix",
        "ratio": t_full / t_bare,
        "target": "report (lower is better)",
    }


def decision_latency(preset: str, seconds: float) -> dict:
    """One slot's decision for one world (S24, S25, the shipped HG-MADDPG actor, S26) against its floor.

    The actor is the shipped checkpoint's (`policies/checkpoints/hg-maddpg.pt`, one actor for
    every fleet). The floor is a bare assignment solve on the same cost matrix plus the T
    batched ε-network forwards of its DDPM chain on the same observations, measured in the same run.
    """
    import torch

    scn = load(preset)
    env = RescueEnv(scn, 1, seed=0)
    policy = load_policy("hg-maddpg", scn)
    learner = policy.learner
    view, queues = env.view, env.queues.q
    cost = area_costs(view)
    obs_t = torch.from_numpy(env.obs.transpose(1, 0, 2).copy())
    if learner.config.actor_shared:  # as the actor sees them: fixed scales, agents in the batch
        obs_t = (obs_t * learner.obs_scale).reshape(1, -1, obs_t.shape[-1])
    actor = learner.actor
    act_dim = actor.action_dim(obs_t)

    def full() -> int:
        decide(view, queues, policy)
        return 1

    def floor() -> int:
        linear_sum_assignment(cost[0])
        with torch.no_grad():
            x = torch.randn(obs_t.shape[0], obs_t.shape[1], act_dim)
            for t in range(actor.steps):
                x = actor.epsilon(x, obs_t, t)
        return 1

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny matmuls: extra threads only add contention here
    try:
        t_full, t_floor = (1.0 / r for r in _paired_rates([full, floor], seconds))
    finally:
        torch.set_num_threads(threads)
    return {
        "name": f"decision latency {preset} (U={scn.uav.count}, B={scn.subareas.count}, "
        f"J={scn.ger.count}, T={actor.steps})",
        "unit": "ms/slot",
        "value": t_full * 1e3,
        "anchor": t_floor * 1e3,
        "anchor_is": "bare linear_sum_assignment + T batched ε-network forwards of the shipped actor",
        "ratio": t_full / t_floor,
        "target": "≤ 2×",
    }


def _per_agent_update_loop(learner) -> Callable[[], int]:
    """The same HG-MADDPG update written as a Python loop over agents (one update per call).

    U single-agent actors and critics (the batched learner's weights, one agent
    each), the same batch: target actions, critic step, actor step and soft
    updates agent by agent. The anchor for `training_rate`.
    """
    import copy

    import torch

    from policies.diffusion import Diffusion
    from policies.nets import AgentMLP, frozen, soft_update

    c, u = learner.config, learner.agents
    n, a = learner.obs_dim, learner.act_dim
    actors = [Diffusion(1, n, a, c.diffusion_steps, c.hidden) for _ in range(u)]
    critics = [AgentMLP(1, u * (n + a), 1, c.hidden) for _ in range(u)]
    actors_t, critics_t = copy.deepcopy(actors), copy.deepcopy(critics)
    opt_a = [torch.optim.Adam(m.parameters(), lr=c.lr_actor) for m in actors]
    opt_c = [torch.optim.Adam(m.parameters(), lr=c.lr_critic) for m in critics]

    def one() -> int:
        idx, batch, weight = learner.replay.sample(c.batch, c.per_beta)
        t = {k: torch.from_numpy(v) for k, v in batch.items()}
        w = torch.from_numpy(weight)
        obs, act, nxt = t["obs"], t["act"], t["next_obs"]
        b = obs.shape[0]
        with torch.no_grad():
            nxt_act = torch.stack([actors_t[i].sample(nxt[:, i][None])[0] for i in range(u)], 1)
        flat = lambda o, x: torch.cat([o.reshape(b, -1), x.reshape(b, -1)], -1)[None]  # noqa: E731
        for i in range(u):
            with torch.no_grad():
                y = t["rew"][:, i] + c.gamma * (1 - t["done"]) * critics_t[i](flat(nxt, nxt_act))[0, :, 0]
            q = critics[i](flat(obs, act))[0, :, 0]
            loss = (w * (q - y).pow(2)).mean()
            opt_c[i].zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(critics[i].parameters(), c.grad_clip)
            opt_c[i].step()
            own = actors[i].sample(obs[:, i][None])[0]
            joint = torch.cat([act[:, :i], own[:, None], act[:, i + 1 :]], 1)
            with frozen(critics[i]):
                actor_loss = -critics[i].forward_split(obs.reshape(b, -1)[None], joint.reshape(b, -1)[None]).mean()
            opt_a[i].zero_grad()
            actor_loss.backward()
            torch.nn.utils.clip_grad_norm_(actors[i].parameters(), c.grad_clip)
            opt_a[i].step()
            soft_update(critics_t[i], critics[i], c.tau)
            soft_update(actors_t[i], actors[i], c.tau)
        learner.replay.update(idx, np.zeros(len(idx)))
        return 1

    return one


def training_rate(preset: str, seconds: float) -> dict:
    """HG-MADDPG updates/s (batched over agents) against the per-agent loop, same batch size.

    Both run with torch's current thread count (the bench leaves it as it finds it).
    """
    scn = load(preset)
    learner = make_learner("hg-maddpg", scn, seed=0, overrides={"batch": 512, "diffusion_steps": 5})
    rng = np.random.default_rng(0)
    u, n, a = learner.agents, learner.obs_dim, learner.act_dim
    for _ in range(8):  # a replay with 2048 random transitions
        obs = rng.random((256, u, n), dtype=np.float32)
        learner.store(obs, rng.uniform(-1, 1, (256, u, a)).astype(np.float32), -rng.random((256, u)) * 100, obs, False)
    batched, loop = _paired_rates(
        [lambda: (learner.update(), 1)[1], _per_agent_update_loop(learner)], seconds, blocks=4
    )
    return {
        "name": f"HG-MADDPG training {preset} (U={u}, batch 512, T=5)",
        "unit": "updates/s",
        "value": batched,
        "anchor": loop,
        "anchor_is": "the same update as a Python loop over agents",
        "ratio": batched / loop,
        "target": "≥ 3×",
    }


def recording_overhead(quick: bool) -> dict:
    """Share of a live run's wall time spent inside the recorder (target ≤ 5 %).

    A real `run --sitl` (tiny, greedy, speed-up 100) with a recorder that times every call
    made to it; the anchor is the same run's wall time.
    """
    import socket
    import tempfile
    from pathlib import Path

    from controller.live.runner import RunOptions, run_episode
    from controller.policy.registry import resolve_policy
    from mavlink_bridge.recorder import Recorder
    from sitl.model.scenario import load as load_scenario

    class TimedRecorder(Recorder):
        spent = 0.0

    for name in ("raw", "json", "location", "scene", "transforms", "log"):

        def timed(self, *a, _f=getattr(Recorder, name), **k):
            t0 = time.perf_counter()
            try:
                return _f(self, *a, **k)
            finally:
                TimedRecorder.spent += time.perf_counter() - t0

        setattr(TimedRecorder, name, timed)

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    base = max(1034, min(probe.getsockname()[1], 65000))
    probe.close()
    scn = load_scenario("tiny")
    with tempfile.TemporaryDirectory(prefix="rescue-bench-") as tmp:
        t0, c0 = time.perf_counter(), time.process_time()
        options = RunOptions(
            scn,
            "tiny",
            lambda: resolve_policy("greedy", scn),
            "greedy",
            Path(tmp) / "bench.mcap",
            seed=0,
            slots=1 if quick else 2,
            speedup=100.0,
            base_port=base,
        )
        res = run_episode(options, recorder_class=TimedRecorder, log=lambda m: None)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if res.error:
        raise RuntimeError(f"bench run failed: {res.error}")
    share = TimedRecorder.spent / wall
    return {
        "name": "recording overhead on a run (tiny, speed-up 100)",
        "value": 100 * share,
        "unit": "% of wall",
        "anchor": 100.0,
        "ratio": share,
        "target": "≤ 5 % of wall time",
        "recorded_frames": sum(v["rx"] + v["tx"] for v in res.summary.frames.values()),
        "share_of_controller_cpu": TimedRecorder.spent / cpu,
    }


_BOUND = re.compile(r"^(≥|≤)\s*([0-9][0-9.]*)\s*(.*)$")


def target_met(figure: dict) -> bool | None:
    """Whether a figure meets its `target`: every comma-separated bound of it, each `≥ N` or `≤ N`
    with N followed by `×` alone (a bound on `ratio`) or by the figure's unit (`/s`, `%`,
    `× real time`: a bound on `value`). None for a figure without a bound ("report …")."""
    bounds = [_BOUND.match(part.strip()) for part in figure.get("target", "").split(",")]
    if not bounds or not all(bounds):
        return None
    met = True
    for m in bounds:
        op, number, rest = m.group(1), float(m.group(2)), m.group(3).strip()
        have = figure["ratio"] if rest == "×" else figure["value"]
        met &= have >= number if op == "≥" else have <= number
    return bool(met)


def run_all(quick: bool = False, log: Callable[[str], None] = print) -> dict:
    seconds = 0.3 if quick else 3.0
    worlds = 64 if quick else 1024
    figures = []
    for preset in ("paper-fig9", "large"):
        log(f"bench: env throughput {preset} …")
        figures.append(env_throughput(preset, worlds, seconds))
    for preset in ("paper-fig9", "large"):
        log(f"bench: area selection {preset} …")
        figures.append(area_selection(preset, worlds, seconds))
    log("bench: HG-MADDPG training rate large …")
    figures.append(training_rate("large", seconds))
    log("bench: decision latency large …")
    figures.append(decision_latency("large", seconds))
    from sitl.bench import frame_rate, real_time_factor

    log("bench: SITL real-time factor large …")
    figures.append(real_time_factor(max(seconds, 1.0)))
    log("bench: MAVLink frames per vehicle …")
    figures.append(frame_rate(seconds))
    from mavlink_bridge.recorder_bench import bench_recorder

    log("bench: MCAP recorder throughput …")
    figures += bench_recorder(quick)
    log("bench: recording overhead on a live run …")
    figures.append(recording_overhead(quick))
    for f in figures:
        f["target_met"] = target_met(f)
    return {
        "machine": {"python": platform.python_version(), "processor": platform.machine(), "numpy": np.__version__},
        "quick": quick,
        "figures": figures,
    }
