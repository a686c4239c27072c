"""Budgets, sweeps and the run cache of the experiments (SPEC §12).

`Context` trains and evaluates for the figure modules. Training runs are kept
under `out/runs/` keyed by everything that determines them (scenario values,
algorithm, resolved learner config, seed, episodes, worlds, checkpoints, code
version), so figures that need the same run train it once per output folder;
evaluations are memoised per (scenario, method, seed, episodes).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from controller.learning.evaluate import evaluate
from controller.learning.train import train
from controller.policy.algorithms import ALGORITHMS, check_config
from controller.policy.baselines import POLICIES as HEURISTICS
from controller.policy.names import LEARNED
from policies import checkpoint
from sitl.model import scenario as scenario_mod
from sitl.model.scenario import Scenario

EXPERIMENTS = ("fig5", "fig6", "fig7", "fig8", "fig9", "fig10")
SHIPPED_POLICIES = {"shipped": "hg-maddpg"}
"""Methods that evaluate a shipped checkpoint as it is (no training): method → policy name. The
shipped HG-MADDPG is the documented variant that serves every fleet (docs/learning.md)."""
EVALUATED = tuple(SHIPPED_POLICIES) + HEURISTICS
"""Methods evaluated without training: the shipped checkpoint, the heuristics and the oracle."""
METHODS = LEARNED + EVALUATED
LABELS = {
    **{a.name: a.label for a in ALGORITHMS},
    "shipped": "HG-MADDPG shipped",
    "local": "local",
    "random": "random",
    "nearest": "nearest",
    "greedy": "greedy",
    "oracle": "oracle",
}
COLOURS = {
    "hg-maddpg": "tab:red",
    "maddpg": "tab:blue",
    "mappo": "tab:green",
    "shipped": "tab:brown",
    "local": "tab:gray",
    "random": "tab:olive",
    "nearest": "tab:cyan",
    "greedy": "tab:purple",
    "oracle": "black",
}
BASE = "paper-fig9"
EVAL_SEED_OFFSET = 1000
PAPER_CLAIM = {"maddpg": 20.35, "mappo": 12.56}
"""Fig. 9: HG-MADDPG's latency is this many per cent below MADDPG's / MAPPO's (averaged)."""


@dataclass(frozen=True)
class Budget:
    """How much each figure trains and evaluates."""

    train_episodes: int
    """Training episodes per run (ceil(episodes / worlds) iterations)."""
    eval_episodes: int
    """Evaluation episodes per (setting, method, seed)."""
    worlds: int = 16
    """Worlds stepped together in training (one iteration = `worlds` episodes)."""
    checkpoints: int = 4
    """fig7: evaluation points along each training run (≥ 2 for one change of energy)."""
    quick: bool = False
    """Use the short sweeps (two points per panel)."""
    default_seeds: int = 3
    """Seeds when the caller gives none."""


QUICK = Budget(train_episodes=64, eval_episodes=16, worlds=16, checkpoints=4, quick=True, default_seeds=2)
FULL = Budget(train_episodes=2000, eval_episodes=200, worlds=16, checkpoints=10, quick=False, default_seeds=3)


@dataclass(frozen=True)
class Sweep:
    """One panel's parameter: full and quick values, and what a value changes."""

    name: str
    label: str
    values: tuple
    quick_values: tuple
    scenario: Callable[[object], dict] | None = None
    """Patch of the `base` scenario for a value."""
    learner: Callable[[object], dict] | None = None
    """Learner overrides (HG-MADDPG) for a value."""
    show: Callable[[object], str] = str
    base: str = BASE
    """The preset the patches apply to."""

    def points(self, quick: bool) -> tuple:
        return self.quick_values if quick else self.values


GER_COMPUTE = Sweep(
    "ger_compute_max",
    "GER compute upper bound max f_j^max (10^12 cycles/s)",
    (2.5e12, 5e12, 7.5e12, 10e12),
    (5e12, 10e12),
    scenario=lambda v: {"ger": {"compute_hz": [0.0, float(v)]}},
    show=lambda v: f"{v / 1e12:g}",
)
GER_COUNT = Sweep(
    "ger_count", "number of GERs J", (75, 150, 225, 300), (75, 150), scenario=lambda v: {"ger": {"count": int(v)}}
)
DATA_SIZE = Sweep(
    "data_max",
    "task data size upper bound (GB; low end 12.5 GB)",
    (25e9, 50e9, 75e9, 100e9, 125e9),
    (50e9, 125e9),
    scenario=lambda v: {"tasks": {"data_bytes": [12.5e9, float(v)]}},
    show=lambda v: f"{v / 1e9:g}",
)
LATENCY_WEIGHT = Sweep(
    "latency_weight",
    "latency weight V",
    (0.1, 0.5, 1.0, 5.0, 10.0),
    (0.5, 5.0),
    scenario=lambda v: {"episode": {"latency_weight": float(v)}},
    show=lambda v: f"{v:g}",
)
DIFFUSION_STEPS = Sweep(
    "diffusion_steps", "denoising steps T", (1, 3, 5, 7, 10), (1, 5), learner=lambda v: {"diffusion_steps": int(v)}
)
BATCH = Sweep("batch", "mini-batch size", (128, 256, 300, 512), (128, 512), learner=lambda v: {"batch": int(v)})
LEARNING_RATE = Sweep(
    "lr",
    "learning rate (actor and critic)",
    (1e-2, 1e-4, 1e-6),
    (1e-2, 1e-4),
    learner=lambda v: {"lr_actor": float(v), "lr_critic": float(v)},
    show=lambda v: f"{v:g}",
)

TIGHT = "tight-energy"
"""The preset where the energy budget binds (Ē_u below `local`'s spending, 20 slots)."""
TIGHT_LATENCY_WEIGHT = Sweep(
    "latency_weight_tight",
    "latency weight V on tight-energy (Ē = 7 Wh, 20 slots)",
    (0.1, 0.5, 1.0, 5.0, 10.0),
    (0.5, 5.0),
    scenario=lambda v: {"episode": {"latency_weight": float(v)}},
    show=lambda v: f"{v:g}",
    base=TIGHT,
)

PANELS = {
    "fig6": (DIFFUSION_STEPS, BATCH, LEARNING_RATE),
    "fig7": (LATENCY_WEIGHT, GER_COMPUTE, DATA_SIZE, TIGHT_LATENCY_WEIGHT),
    "fig8": (GER_COMPUTE, GER_COUNT, DATA_SIZE),
    "fig9": (GER_COMPUTE, GER_COUNT, DATA_SIZE),
}


@dataclass
class Run:
    """One finished training run."""

    algo: str
    seed: int
    dir: Path
    scalars: dict[str, np.ndarray]
    checkpoints: list[dict] = field(default_factory=list)
    """fig7: [{"episodes": n, "metrics": evaluate's metrics}] along training."""

    @property
    def policy(self) -> Path:
        return self.dir / "policy.pt"


@dataclass
class Context:
    """What a figure trains and evaluates with: output folder, budget, seeds, log; runs and
    evaluations cached."""

    out: Path
    budget: Budget
    seeds: tuple[int, ...]
    log: Callable[[str], None]
    _evals: dict = field(default_factory=dict)
    code_version: str = field(default_factory=checkpoint.code_version)
    trained: int = 0
    """Runs trained by this context (not found in out/runs/)."""

    def scenario(self, patch: dict | None = None, tag: str = "", base: str = BASE) -> Scenario:
        data = {"base": base, **(patch or {})}
        if tag:
            data["name"] = f"{base}+{tag}"
        return scenario_mod.from_dict(data, source=f"experiment scenario {tag or base}")

    def sweep_scenario(self, sweep: "Sweep", value) -> Scenario:
        """The scenario of one point of a sweep that patches the scenario."""
        return self.scenario(sweep.scenario(value), f"{sweep.name}={sweep.show(value)}", sweep.base)

    def run_key(
        self, scn: Scenario, algo: str, seed: int, overrides: dict | None = None, checkpoints: int = 1
    ) -> tuple[dict, Path]:
        """Everything that determines a training run, and its folder under out/runs/."""
        b = self.budget
        key = {
            "scenario": scenario_values(scn),
            "algo": algo,
            "config": _resolved_config(algo, dict(overrides or {})),
            "seed": seed,
            "episodes": b.train_episodes,
            "worlds": b.worlds,
            "checkpoints": checkpoints,
            "eval_episodes": b.eval_episodes if checkpoints > 1 else None,
            "code_version": self.code_version,
        }
        digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
        return key, self.out / "runs" / f"{algo}-s{seed}-{digest}"

    def cached(
        self, scn: Scenario, algo: str, seed: int, overrides: dict | None = None, checkpoints: int = 1
    ) -> Run | None:
        """The finished run of these settings under out/runs/, or None."""
        key, run_dir = self.run_key(scn, algo, seed, overrides, checkpoints)
        record = run_dir / "run.json"
        if record.is_file():
            saved = json.loads(record.read_text())
            if saved.get("key") == key:
                return Run(algo, seed, run_dir, _read_scalars(run_dir / "scalars.csv"), saved.get("checkpoints", []))
        return None

    def train(self, scn: Scenario, algo: str, seed: int, overrides: dict | None = None, checkpoints: int = 1) -> Run:
        """Train (or reuse from out/runs/) one run; with checkpoints > 1 evaluate along the way."""
        b = self.budget
        overrides = dict(overrides or {})
        run = self.cached(scn, algo, seed, overrides, checkpoints)
        if run is not None:
            return run
        key, run_dir = self.run_key(scn, algo, seed, overrides, checkpoints)
        record = run_dir / "run.json"
        if run_dir.exists():
            shutil.rmtree(run_dir)
        what = f"{algo} seed {seed} on {scn.name}" + (f" {overrides}" if overrides else "")
        self.log(f"  training {what}: {b.train_episodes} episodes")
        self.trained += 1
        t0 = time.perf_counter()
        iterations = math.ceil(b.train_episodes / b.worlds)
        marks = sorted({max(1, round(iterations * k / checkpoints)) for k in range(1, checkpoints + 1)})
        evals = []
        for i, mark in enumerate(marks):
            episodes = min(mark * b.worlds, b.train_episodes) if mark < iterations else b.train_episodes
            train(algo, scn, episodes, seed, run_dir, resume=i > 0, worlds=b.worlds, overrides=overrides or None)
            if checkpoints > 1:
                rep = evaluate(scn, str(run_dir / "policy.pt"), b.eval_episodes, EVAL_SEED_OFFSET + seed)
                evals.append({"episodes": _episodes_done(run_dir), "metrics": rep["metrics"]})
        (run_dir / "checkpoint.pt").unlink(missing_ok=True)  # replay and optimisers: not needed
        record.write_text(json.dumps({"key": key, "checkpoints": evals, "wall_s": time.perf_counter() - t0}, indent=1))
        return Run(algo, seed, run_dir, _read_scalars(run_dir / "scalars.csv"), evals)

    def eval_key(self, scn: Scenario, method: str | Run, seed: int) -> tuple:
        name = method if isinstance(method, str) else str(method.policy)
        return (json.dumps(scenario_values(scn), sort_keys=True), name, seed, self.budget.eval_episodes)

    def evaluate(self, scn: Scenario, method: str | Run, seed: int) -> dict:
        """evaluate()'s metrics for a heuristic name or a run, on the held-out worlds of `seed`."""
        key = self.eval_key(scn, method, seed)
        if key not in self._evals:
            name = SHIPPED_POLICIES.get(method, method) if isinstance(method, str) else str(method.policy)
            rep = evaluate(scn, name, self.budget.eval_episodes, EVAL_SEED_OFFSET + seed)
            self._evals[key] = rep["metrics"]
        return self._evals[key]

    def remember(self, scn: Scenario, method: str | Run, seed: int, metrics: dict) -> None:
        """Keep metrics evaluated elsewhere (a Ray worker) as if `evaluate` had computed them."""
        self._evals[self.eval_key(scn, method, seed)] = metrics

    def methods_on(self, scn: Scenario, checkpoints: int = 1):
        """Every method on one scenario: yields (method, seed, run or None, metrics)."""
        for algo in LEARNED:
            for seed in self.seeds:
                run = self.train(scn, algo, seed, checkpoints=checkpoints)
                yield algo, seed, run, self.evaluate(scn, run, seed)
        for name in EVALUATED:
            for seed in self.seeds:
                yield name, seed, None, self.evaluate(scn, name, seed)


def scenario_values(scn: Scenario) -> dict:
    values = scn.model_dump(mode="json")
    values.pop("name", None)
    values.pop("description", None)
    return values


def _resolved_config(algo: str, overrides: dict) -> dict:
    """Every setting of the run's learner, defaults included (so a default changed is a new run)."""
    return asdict(check_config(algo, overrides))


def _read_scalars(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    cols = rows[0].keys() if rows else ()
    return {c: np.array([float(r[c]) if r[c] not in ("", None) else np.nan for r in rows]) for c in cols}


def _episodes_done(run_dir: Path) -> int:
    return int(_read_scalars(run_dir / "scalars.csv")["episodes"][-1])


def final_mean(values: np.ndarray) -> float:
    """Mean of the last 10 % of a run's iterations (at least one)."""
    k = max(1, math.ceil(0.1 * len(values)))
    return float(np.nanmean(values[-k:]))
