"""Policy evaluation over many episodes, with 95 % intervals (`rescue-ctl evaluate`).

Episode e of seed s runs in the world whose stream is SeedSequence(s, spawn_key=(e,)),
so a result does not depend on how the episodes are batched. A metric's interval is a
Student-t interval over the episodes' values, except for the shares of tasks (`PROPORTIONS`),
whose interval is the Wilson score interval over all tasks: it stays within [0, 1].
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import stats

from controller.decision.env import RescueEnv
from controller.decision.slot import Policy
from controller.policy.registry import policy_factory
from sitl.model.scenario import Scenario

METRICS = {
    "latency_s": "mean task latency over successful tasks (s)",
    "completion_rate": "share of tasks finished within the deadline τ",
    "energy_wh": "mean energy per UAV per slot (Wh)",
    "final_queue_wh": "mean energy queue Q at the end of the episode (Wh)",
    "queue_rate_wh": "Q/T: final mean queue over the number of slots (Wh per slot)",
    "p3_cost": "mean per-slot P3 objective V·T^tota + Σ_u Q_u y_u (S22)",
}
PROPORTIONS = ("completion_rate",)
"""The metrics that are shares of tasks: their 95 % interval is `proportion_interval`'s."""


def interval(values: np.ndarray, level: float = 0.95) -> dict:
    """Mean and a Student-t confidence interval over independent episodes."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    n = x.size
    if n == 0:
        return {"mean": None, "ci95": [None, None], "n": 0}
    mean = float(x.mean())
    if n < 2:
        return {"mean": mean, "ci95": [mean, mean], "n": n}
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * x.std(ddof=1) / np.sqrt(n))
    return {"mean": mean, "ci95": [mean - half, mean + half], "n": n}


def proportion_interval(successes: int, trials: int, level: float = 0.95) -> list[float]:
    """The Wilson score interval of a share of `successes` in `trials` (within [0, 1], unlike a
    normal or Student-t interval near 0 or 1)."""
    ci = stats.binomtest(successes, trials).proportion_ci(confidence_level=level, method="wilson")
    return [float(ci.low), float(ci.high)]


@dataclass
class EpisodeStats:
    """Per-episode figures, each (E,)."""

    latency_s: np.ndarray
    completion_rate: np.ndarray
    energy_wh: np.ndarray
    final_queue_wh: np.ndarray
    queue_rate_wh: np.ndarray
    p3_cost: np.ndarray
    tasks: int
    failures: int


def run_episodes(
    scenario: Scenario,
    make_batch_policy: Callable[[int], Policy],
    episodes: int,
    seed: int,
    batch: int = 256,
    progress: Callable[[int], None] | None = None,
) -> EpisodeStats:
    """Roll out `episodes` episodes, `batch` worlds at a time.

    `make_batch_policy(first_world)` gives the policy for the batch whose first
    world (episode) is `first_world`.
    """
    slots = scenario.episode.slots
    parts: dict[str, list] = {k: [] for k in METRICS}
    tasks = failures = 0
    for first in range(0, episodes, batch):
        w = min(batch, episodes - first)
        env = RescueEnv(scenario, w, seed, first_world=first)
        policy = make_batch_policy(first)
        lat_sum = np.zeros(w)
        ok = np.zeros(w)
        energy = np.zeros(w)
        cost = np.zeros(w)
        while True:
            r = env.step(env.decide(policy))
            o = r.outcome
            lat_sum += np.where(o.success, o.latency, 0.0).sum(axis=1)
            ok += o.success.sum(axis=1)
            energy += o.energy_wh.mean(axis=1)
            cost += r.cost.sum(axis=1)
            if progress is not None:
                progress(w)
            if r.done:
                break
        n_tasks = slots * scenario.uav.count
        tasks += w * n_tasks
        failures += int(w * n_tasks - ok.sum())
        with np.errstate(invalid="ignore", divide="ignore"):
            parts["latency_s"].append(np.where(ok > 0, lat_sum / ok, np.nan))
        parts["completion_rate"].append(ok / n_tasks)
        parts["energy_wh"].append(energy / slots)
        final_q = r.queue_wh.mean(axis=1)
        parts["final_queue_wh"].append(final_q)
        parts["queue_rate_wh"].append(final_q / slots)
        parts["p3_cost"].append(cost / slots)
    return EpisodeStats(**{k: np.concatenate(v) for k, v in parts.items()}, tasks=tasks, failures=failures)


def evaluate(
    scenario: Scenario,
    policy_name: str,
    episodes: int,
    seed: int,
    batch: int = 256,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """The report of `rescue-ctl evaluate`: every metric with its 95 % interval."""
    # a heuristic per batch of worlds; a learned policy (name or checkpoint) loaded once
    ep = run_episodes(scenario, policy_factory(policy_name, scenario, seed), episodes, seed, batch, progress)
    metrics = {k: interval(getattr(ep, k)) for k in METRICS}
    for k in PROPORTIONS:  # the mean stays the episodes' mean; the interval is over the tasks
        metrics[k]["ci95"] = proportion_interval(ep.tasks - ep.failures, ep.tasks)
    return {
        "policy": policy_name,
        "scenario": scenario.name,
        "scenario_digest": scenario.digest(),
        "episodes": episodes,
        "seed": seed,
        "tasks": ep.tasks,
        "failures": ep.failures,
        "metrics": metrics,
    }
