"""`rescue-ctl bench`: performance figures as ratios against anchors run in the same process.

Absolute rates move with the machine's load; a ratio of two measurements
taken back to back in one process moves much less, so the targets are ratios
(plus the absolute environment rate the foundation issue names).
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable

import numpy as np
from scipy.optimize import linear_sum_assignment

from sitl.model.scenario import load

from .areas import area_costs, select_areas
from .env import RescueEnv


def _rate(work: Callable[[], int], seconds: float) -> float:
    """Units of work per second, repeating `work` (which returns its units) for ≥ seconds."""
    work()  # warm-up
    done, start = 0, time.perf_counter()
    while True:
        done += work()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return done / elapsed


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


def env_throughput(preset: str, worlds: int, seconds: float) -> dict:
    """Agent-slots/s at W worlds against the same env at W = 1 stepped world by world.

    The anchor keeps the UAV axis vectorised, so it is faster than a loop over
    UAVs would be; the ratio is therefore a conservative one.
    """
    scn = load(preset)
    rng = np.random.default_rng(0)
    batched = _rate(_episode_runner(RescueEnv(scn, worlds, seed=0), rng), seconds)
    anchor = _rate(_episode_runner(RescueEnv(scn, 1, seed=0), rng), seconds)
    return {
        "name": f"env throughput {preset} W={worlds}",
        "unit": "agent-slots/s",
        "value": batched,
        "anchor": anchor,
        "anchor_is": "same env, W=1, stepped world by world",
        "ratio": batched / anchor,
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

    t_full = 1.0 / _rate(full, seconds)
    t_bare = 1.0 / _rate(bare, seconds)
    return {
        "name": f"area selection {preset} W={worlds}",
        "unit": "µs/world",
        "value": t_full * 1e6,
        "anchor": t_bare * 1e6,
        "anchor_is": "bare linear_sum_assignment on the same cost matrix",
        "ratio": t_full / t_bare,
        "target": "report (lower is better)",
    }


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
    return {
        "machine": {"python": platform.python_version(), "processor": platform.machine(),
                    "numpy": np.__version__},
        "quick": quick,
        "figures": figures,
    }
