"""The paper's §VI experiments (SPEC §12): `rescue-ctl experiment fig5 … fig10`.

Each figure trains and evaluates for real and writes `figN.png`, `figN.csv`
(one row per seed, seeds and evaluation seeds recorded) and `figN.md` (the
table, mean and 95 % interval). Intervals are Student-t over seeds (each seed
contributes the mean over its evaluation episodes); with a single seed the
interval falls back to the one over that seed's evaluation episodes, and the
table says which. Every figure puts the heuristics and the oracle (SPEC §11)
beside HG-MADDPG, MADDPG and MAPPO.

Training seed s trains on the worlds of seed s; evaluation runs on the
held-out worlds of seed `EVAL_SEED_OFFSET + s`, the same episodes for every
method. Training runs are kept under `out/runs/` keyed by everything that
determines them (scenario values, algorithm, resolved learner config, seed,
episodes, worlds, checkpoints, code version), so figures that need the same
run (fig5's base runs, fig6's default points, fig8/fig9's sweeps) train it
once per output folder.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from policies import checkpoint
from sitl.model import scenario as scenario_mod
from sitl.model.scenario import Scenario

from .evaluate import evaluate, interval
from .train import train

EXPERIMENTS = ("fig5", "fig6", "fig7", "fig8", "fig9", "fig10")
LEARNED = ("hg-maddpg", "maddpg", "mappo")
HEURISTICS = ("local", "random", "nearest", "greedy", "oracle")
METHODS = LEARNED + HEURISTICS
LABELS = {"hg-maddpg": "HG-MADDPG", "maddpg": "MADDPG", "mappo": "MAPPO", "local": "local",
          "random": "random", "nearest": "nearest", "greedy": "greedy", "oracle": "oracle"}
COLOURS = {"hg-maddpg": "tab:red", "maddpg": "tab:blue", "mappo": "tab:green",
           "local": "tab:gray", "random": "tab:olive", "nearest": "tab:cyan",
           "greedy": "tab:purple", "oracle": "black"}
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


QUICK = Budget(train_episodes=64, eval_episodes=16, worlds=16, checkpoints=4, quick=True,
               default_seeds=2)
FULL = Budget(train_episodes=2000, eval_episodes=200, worlds=16, checkpoints=10, quick=False,
              default_seeds=3)


@dataclass(frozen=True)
class Sweep:
    """One panel's parameter: full and quick values, and what a value changes."""

    name: str
    label: str
    values: tuple
    quick_values: tuple
    scenario: Callable[[object], dict] | None = None
    """Patch of the `paper-fig9` scenario for a value."""
    learner: Callable[[object], dict] | None = None
    """Learner overrides (HG-MADDPG) for a value."""
    show: Callable[[object], str] = str

    def points(self, quick: bool) -> tuple:
        return self.quick_values if quick else self.values


GER_COMPUTE = Sweep(
    "ger_compute_max", "GER compute upper bound max f_j^max (10^12 cycles/s)",
    (2.5e12, 5e12, 7.5e12, 10e12), (5e12, 10e12),
    scenario=lambda v: {"ger": {"compute_hz": [0.0, float(v)]}}, show=lambda v: f"{v / 1e12:g}")
GER_COUNT = Sweep(
    "ger_count", "number of GERs J", (75, 150, 225, 300), (75, 150),
    scenario=lambda v: {"ger": {"count": int(v)}})
DATA_SIZE = Sweep(
    "data_max", "task data size upper bound (GB; low end 12.5 GB)",
    (25e9, 50e9, 75e9, 100e9, 125e9), (50e9, 125e9),
    scenario=lambda v: {"tasks": {"data_bytes": [12.5e9, float(v)]}}, show=lambda v: f"{v / 1e9:g}")
LATENCY_WEIGHT = Sweep(
    "latency_weight", "latency weight V", (0.1, 0.5, 1.0, 5.0, 10.0), (0.5, 5.0),
    scenario=lambda v: {"episode": {"latency_weight": float(v)}}, show=lambda v: f"{v:g}")
DIFFUSION_STEPS = Sweep(
    "diffusion_steps", "denoising steps T", (1, 3, 5, 7, 10), (1, 5),
    learner=lambda v: {"diffusion_steps": int(v)})
BATCH = Sweep("batch", "mini-batch size", (128, 256, 300, 512), (128, 512),
              learner=lambda v: {"batch": int(v)})
LEARNING_RATE = Sweep(
    "lr", "learning rate (actor and critic)", (1e-2, 1e-4, 1e-6), (1e-2, 1e-4),
    learner=lambda v: {"lr_actor": float(v), "lr_critic": float(v)}, show=lambda v: f"{v:g}")

PANELS = {
    "fig6": (DIFFUSION_STEPS, BATCH, LEARNING_RATE),
    "fig7": (LATENCY_WEIGHT, GER_COMPUTE, DATA_SIZE),
    "fig8": (GER_COMPUTE, GER_COUNT, DATA_SIZE),
    "fig9": (GER_COMPUTE, GER_COUNT, DATA_SIZE),
}


def run_experiment(fig: str, out: Path, quick: bool = False, seeds: int | None = None,
                   log: Callable[[str], None] = print, budget: Budget | None = None,
                   policy: str = "greedy") -> list[Path]:
    """Run one experiment of SPEC §12 and write `figN.png`, `figN.csv`, `figN.md` under `out`.

    `seeds` training seeds 0…seeds−1 (default 2 quick, 3 full); `budget`
    replaces the quick/full budget (tests shrink it); `policy` is fig10's
    policy (a heuristic name, a shipped learned name or a checkpoint path).
    Returns the written paths.
    """
    if fig not in EXPERIMENTS:
        raise ValueError(f"experiment {fig!r}: expected one of {', '.join(EXPERIMENTS)}")
    budget = budget or (QUICK if quick else FULL)
    n_seeds = budget.default_seeds if seeds is None else int(seeds)
    if n_seeds < 1:
        raise ValueError(f"seeds = {seeds}: must be ≥ 1")
    if not budget.quick and n_seeds < 3:
        log(f"{fig}: {n_seeds} seed(s); SPEC §12 asks for at least 3")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ctx = _Context(out, budget, tuple(range(n_seeds)), log)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small nets: one thread is fastest, and shares a busy machine
    start = time.perf_counter()
    try:
        if fig == "fig10":
            paths = _fig10(ctx, policy)
        else:
            paths = {"fig5": _fig5, "fig6": _fig6, "fig7": _fig7, "fig8": _fig8,
                     "fig9": _fig9}[fig](ctx)
    finally:
        torch.set_num_threads(threads)
    log(f"{fig}: done in {time.perf_counter() - start:.1f} s → {', '.join(str(p) for p in paths)}")
    return paths


# -- runs and evaluations ------------------------------------------------------------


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
class _Context:
    out: Path
    budget: Budget
    seeds: tuple[int, ...]
    log: Callable[[str], None]
    _evals: dict = field(default_factory=dict)
    code_version: str = field(default_factory=checkpoint.code_version)

    def scenario(self, patch: dict | None = None, tag: str = "") -> Scenario:
        data = {"base": BASE, **(patch or {})}
        if tag:
            data["name"] = f"{BASE}+{tag}"
        return scenario_mod.from_dict(data, source=f"experiment scenario {tag or BASE}")

    def train(self, scn: Scenario, algo: str, seed: int, overrides: dict | None = None,
              checkpoints: int = 1) -> Run:
        """Train (or reuse from out/runs/) one run; with checkpoints > 1 evaluate along the way."""
        b = self.budget
        overrides = dict(overrides or {})
        key = {"scenario": _scenario_values(scn), "algo": algo,
               "config": _resolved_config(algo, overrides), "seed": seed,
               "episodes": b.train_episodes, "worlds": b.worlds, "checkpoints": checkpoints,
               "eval_episodes": b.eval_episodes if checkpoints > 1 else None,
               "code_version": self.code_version}
        digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
        run_dir = self.out / "runs" / f"{algo}-s{seed}-{digest}"
        record = run_dir / "run.json"
        if record.is_file():
            saved = json.loads(record.read_text())
            if saved.get("key") == key:
                return Run(algo, seed, run_dir, _read_scalars(run_dir / "scalars.csv"),
                           saved.get("checkpoints", []))
        if run_dir.exists():
            shutil.rmtree(run_dir)
        what = f"{algo} seed {seed} on {scn.name}" + (f" {overrides}" if overrides else "")
        self.log(f"  training {what}: {b.train_episodes} episodes")
        t0 = time.perf_counter()
        iterations = math.ceil(b.train_episodes / b.worlds)
        marks = sorted({max(1, round(iterations * k / checkpoints)) for k in range(1, checkpoints + 1)})
        evals = []
        for i, mark in enumerate(marks):
            episodes = min(mark * b.worlds, b.train_episodes) if mark < iterations else b.train_episodes
            train(algo, scn, episodes, seed, run_dir, resume=i > 0, worlds=b.worlds,
                  overrides=overrides or None)
            if checkpoints > 1:
                rep = evaluate(scn, str(run_dir / "policy.pt"), b.eval_episodes,
                               EVAL_SEED_OFFSET + seed)
                evals.append({"episodes": _episodes_done(run_dir), "metrics": rep["metrics"]})
        (run_dir / "checkpoint.pt").unlink(missing_ok=True)  # replay and optimisers: not needed
        record.write_text(json.dumps({"key": key, "checkpoints": evals,
                                      "wall_s": time.perf_counter() - t0}, indent=1))
        return Run(algo, seed, run_dir, _read_scalars(run_dir / "scalars.csv"), evals)

    def evaluate(self, scn: Scenario, method: str | Run, seed: int) -> dict:
        """evaluate()'s metrics for a heuristic name or a run, on the held-out worlds of `seed`."""
        name = method if isinstance(method, str) else str(method.policy)
        key = (json.dumps(_scenario_values(scn), sort_keys=True), name, seed,
               self.budget.eval_episodes)
        if key not in self._evals:
            rep = evaluate(scn, name, self.budget.eval_episodes, EVAL_SEED_OFFSET + seed)
            self._evals[key] = rep["metrics"]
        return self._evals[key]

    def methods_on(self, scn: Scenario, checkpoints: int = 1):
        """Every method on one scenario: yields (method, seed, run or None, metrics)."""
        for algo in LEARNED:
            for seed in self.seeds:
                run = self.train(scn, algo, seed, checkpoints=checkpoints)
                yield algo, seed, run, self.evaluate(scn, run, seed)
        for name in HEURISTICS:
            for seed in self.seeds:
                yield name, seed, None, self.evaluate(scn, name, seed)


def _scenario_values(scn: Scenario) -> dict:
    values = scn.model_dump(mode="json")
    values.pop("name", None)
    values.pop("description", None)
    return values


def _resolved_config(algo: str, overrides: dict) -> dict:
    if algo == "mappo":
        from policies.mappo import MAPPOConfig

        return asdict(MAPPOConfig(**overrides))
    from policies.maddpg import MADDPGConfig

    return asdict(MADDPGConfig(algo=algo, **overrides))


def _read_scalars(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    cols = rows[0].keys() if rows else ()
    return {c: np.array([float(r[c]) if r[c] not in ("", None) else np.nan for r in rows])
            for c in cols}


def _episodes_done(run_dir: Path) -> int:
    return int(_read_scalars(run_dir / "scalars.csv")["episodes"][-1])


def _final(values: np.ndarray) -> float:
    """Mean of the last 10 % of a run's iterations (at least one)."""
    k = max(1, math.ceil(0.1 * len(values)))
    return float(np.nanmean(values[-k:]))


# -- statistics ------------------------------------------------------------------------


def _over_seeds(per_seed: Sequence[dict]) -> dict:
    """Mean and 95 % interval over seeds of per-seed metrics {"mean", "ci95", "n"}.

    With one seed: that seed's interval over its evaluation episodes.
    """
    means = [m["mean"] for m in per_seed if m["mean"] is not None and np.isfinite(m["mean"])]
    if len(means) >= 2:
        iv = interval(np.array(means))
        return {"mean": iv["mean"], "lo": iv["ci95"][0], "hi": iv["ci95"][1], "n": len(means),
                "over": "seeds"}
    if len(means) == 1:
        m = next(m for m in per_seed if m["mean"] is not None and np.isfinite(m["mean"]))
        return {"mean": m["mean"], "lo": m["ci95"][0], "hi": m["ci95"][1], "n": m["n"],
                "over": "episodes"}
    return {"mean": None, "lo": None, "hi": None, "n": 0, "over": "none"}


def _values_over_seeds(values: Sequence[float]) -> dict:
    """Mean and Student-t 95 % interval of one number per seed (none with one seed)."""
    x = np.array([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"mean": None, "lo": None, "hi": None, "n": 0, "over": "none"}
    if x.size == 1:
        return {"mean": float(x[0]), "lo": None, "hi": None, "n": 1, "over": "one seed"}
    iv = interval(x)
    return {"mean": iv["mean"], "lo": iv["ci95"][0], "hi": iv["ci95"][1], "n": int(x.size),
            "over": "seeds"}


def _curve(runs: Sequence[Run], column: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """episodes, mean, lo, hi of a scalar over seeds, per iteration (band NaN with one seed)."""
    episodes = runs[0].scalars["episodes"]
    n = min(len(r.scalars[column]) for r in runs)
    y = np.stack([r.scalars[column][:n] for r in runs])
    mean = np.nanmean(y, axis=0)
    lo, hi = np.full(n, np.nan), np.full(n, np.nan)
    if len(runs) >= 2:
        for j in range(n):
            iv = interval(y[:, j])
            if iv["n"] >= 2:
                lo[j], hi[j] = iv["ci95"]
    return episodes[:n], mean, lo, hi


def _smooth(y: np.ndarray) -> np.ndarray:
    """Trailing moving average over max(1, n // 20) iterations (for the plots only)."""
    w = max(1, len(y) // 20)
    if w == 1:
        return y
    c = np.cumsum(np.insert(np.nan_to_num(y), 0, 0.0))
    out = np.empty_like(y)
    for i in range(len(y)):
        a = max(0, i + 1 - w)
        out[i] = (c[i + 1] - c[a]) / (i + 1 - a)
    return out


def _reward_of(metrics: dict, scn: Scenario) -> dict:
    """Episode reward from evaluate's P3 cost: −p3_cost·I/U, the same sum train.py logs."""
    m = metrics["p3_cost"]
    k = -scn.episode.slots / scn.uav.count
    lo, hi = m["ci95"]
    return {"mean": m["mean"] * k, "ci95": [hi * k, lo * k], "n": m["n"]}


# -- output helpers -----------------------------------------------------------------------


def _num(x) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return ""
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{float(x):.6g}"


def _ci(s: dict, scale: float = 1.0, digits: int = 4, bounds: tuple[float, float] | None = None) -> str:
    """"mean [lo, hi]"; `bounds` clips the interval to a quantity's range (a rate to [0, 1])."""
    if s.get("mean") is None:
        return "–"
    m = s["mean"] * scale
    if s.get("lo") is None or s.get("hi") is None:
        return f"{m:.{digits}g}"
    lo, hi = s["lo"], s["hi"]
    if bounds is not None:
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
    return f"{m:.{digits}g} [{lo * scale:.{digits}g}, {hi * scale:.{digits}g}]"


def _write_csv(path: Path, columns: Sequence[str], rows: Sequence[dict]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([_num(r.get(c)) if not isinstance(r.get(c), str) else r[c] for c in columns])
    return path


def _md_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _md_header(ctx: _Context, title: str, what: str) -> list[str]:
    b = ctx.budget
    seeds = ", ".join(str(s) for s in ctx.seeds)
    evals = ", ".join(str(EVAL_SEED_OFFSET + s) for s in ctx.seeds)
    over = ("Student-t over seeds" if len(ctx.seeds) >= 2 else
            "one seed: Student-t over that seed's evaluation episodes")
    return [f"# {title}", "", what, "",
            f"- mode: {'quick' if b.quick else 'full'}; training seeds {seeds}; evaluation seeds "
            f"{evals} (held-out worlds)",
            f"- {b.train_episodes} training episodes per run ({b.worlds} worlds per iteration); "
            f"{b.eval_episodes} evaluation episodes per (setting, method, seed)",
            f"- 95 % intervals: {over}", ""]


def _write_md(path: Path, lines: Sequence[str]) -> Path:
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path


def _figure(rows: int, cols: int, size: tuple[float, float], **kw):
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    return fig, fig.subplots(rows, cols, squeeze=False, **kw)


def _save_png(fig, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110, format="png")
    return path


def _band(ax, x, mean, lo, hi, colour, label, smooth=True, **kw):
    f = _smooth if smooth else (lambda v: v)
    ax.plot(x, f(mean), color=colour, label=label, **kw)
    if np.isfinite(lo).any():
        ax.fill_between(x, f(lo), f(hi), color=colour, alpha=0.2, linewidth=0)


def _errorbars(ax, xs, stats: Sequence[dict], colour, label, offset=0.0, **kw):
    x = np.asarray(xs, dtype=float) + offset
    m = np.array([s["mean"] if s["mean"] is not None else np.nan for s in stats], dtype=float)
    lo = np.array([s["lo"] if s.get("lo") is not None else np.nan for s in stats], dtype=float)
    hi = np.array([s["hi"] if s.get("hi") is not None else np.nan for s in stats], dtype=float)
    err = np.stack([np.where(np.isfinite(lo), m - lo, 0.0), np.where(np.isfinite(hi), hi - m, 0.0)])
    ax.errorbar(x, m, yerr=err, color=colour, label=label, capsize=3, marker="o", markersize=4, **kw)


def _methods_vs_setting(ax, points, stats: dict, sweep, ylabel: str, title: str, spread: float):
    """One panel: every method's mean and interval against the swept setting."""
    xs = np.arange(len(points))
    for j, m in enumerate(METHODS):
        _errorbars(ax, xs, stats[m], COLOURS[m], LABELS[m], offset=(j - len(METHODS) / 2) * spread,
                   linestyle="-" if m in LEARNED else ":")
    ax.set_xticks(xs, [sweep.show(v) for v in points])
    ax.set_xlabel(sweep.label)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)


# -- fig5: convergence -------------------------------------------------------------------


def _fig5(ctx: _Context) -> list[Path]:
    scn = ctx.scenario()
    ctx.log(f"fig5: episode reward vs episode on {BASE}, seeds {list(ctx.seeds)}")
    rows, finals = [], {}
    fig, axes = _figure(1, 1, (8, 5))
    ax = axes[0, 0]
    for algo in LEARNED:
        runs = [ctx.train(scn, algo, s) for s in ctx.seeds]
        per_seed_eval, per_seed_final = [], []
        for run in runs:
            sc = run.scalars
            for ep, r in zip(sc["episodes"], sc["charts/episode_reward"]):
                rows.append({"method": algo, "seed": run.seed, "kind": "train", "episode": int(ep),
                             "reward": r})
            rep = _reward_of(ctx.evaluate(scn, run, run.seed), scn)
            per_seed_eval.append(rep)
            per_seed_final.append(_final(sc["charts/episode_reward"]))
            rows.append({"method": algo, "seed": run.seed, "eval_seed": EVAL_SEED_OFFSET + run.seed,
                         "kind": "eval", "episode": int(sc["episodes"][-1]), "reward": rep["mean"],
                         "ci95_lo": rep["ci95"][0], "ci95_hi": rep["ci95"][1], "n": rep["n"]})
        x, m, lo, hi = _curve(runs, "charts/episode_reward")
        _band(ax, x, m, lo, hi, COLOURS[algo], f"{LABELS[algo]} (training)")
        finals[algo] = (_values_over_seeds(per_seed_final), _over_seeds(per_seed_eval))
        ev = finals[algo][1]
        _errorbars(ax, [x[-1]], [ev], COLOURS[algo], None, offset=0.01 * x[-1], linestyle="none")
    for name in HEURISTICS:
        per_seed = []
        for s in ctx.seeds:
            rep = _reward_of(ctx.evaluate(scn, name, s), scn)
            per_seed.append(rep)
            rows.append({"method": name, "seed": s, "eval_seed": EVAL_SEED_OFFSET + s, "kind": "eval",
                         "reward": rep["mean"], "ci95_lo": rep["ci95"][0], "ci95_hi": rep["ci95"][1],
                         "n": rep["n"]})
        finals[name] = (None, _over_seeds(per_seed))
        ax.axhline(finals[name][1]["mean"], color=COLOURS[name], linestyle="--", linewidth=1,
                   label=f"{LABELS[name]} (evaluated)")
    ax.set_yscale("symlog", linthresh=10)
    ax.set_xlabel("training episode")
    ax.set_ylabel("episode reward  −Σ_i mean_u (V·T_u + Q_u y_u)")
    ax.set_title(f"Fig. 5: convergence on {BASE} (markers at the end: evaluated policy)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    out = ctx.out
    paths = [_save_png(fig, out / "fig5.png"),
             _write_csv(out / "fig5.csv", ("method", "seed", "eval_seed", "kind", "episode", "reward",
                                           "ci95_lo", "ci95_hi", "n"), rows)]
    table = [[LABELS[m], _ci(tr) if tr else "–", _ci(ev)] for m, (tr, ev) in finals.items()]
    md = _md_header(ctx, "Fig. 5 — episode reward vs training episode",
                    "Training curve: `charts/episode_reward` of `scalars.csv` (mean over the "
                    "iteration's worlds of Σ over slots of the mean-over-UAVs reward S23, with "
                    "exploration); the plot smooths it over n/20 iterations. *Final training "
                    "reward*: mean over the last 10 % of iterations. *Evaluated reward*: the "
                    "deterministic policy on the held-out episodes, −p3_cost·I/U (the same sum). "
                    "Heuristics and the oracle: evaluated reward, drawn as dashed lines.")
    md += [_md_table(["method", "final training reward", "evaluated reward"], table)]
    paths.append(_write_md(out / "fig5.md", md))
    return paths


# -- fig6: hyper-parameters ------------------------------------------------------------------


def _fig6(ctx: _Context) -> list[Path]:
    quick = ctx.budget.quick
    scn = ctx.scenario()
    ctx.log(f"fig6: HG-MADDPG reward vs denoising steps, batch, learning rate; seeds {list(ctx.seeds)}")
    rows, tables = [], []
    sweeps = PANELS["fig6"]
    fig, axes = _figure(1, 3, (15, 4.5))
    refs = {}
    for name in HEURISTICS:
        per_seed = []
        for s in ctx.seeds:
            rep = _reward_of(ctx.evaluate(scn, name, s), scn)
            per_seed.append(rep)
            rows.append({"panel": "reference", "parameter": "", "setting": "", "method": name,
                         "seed": s, "eval_seed": EVAL_SEED_OFFSET + s, "eval_reward": rep["mean"],
                         "eval_reward_lo": rep["ci95"][0], "eval_reward_hi": rep["ci95"][1],
                         "n": rep["n"]})
        refs[name] = _over_seeds(per_seed)
    for p, (sweep, ax) in enumerate(zip(sweeps, axes[0])):
        panel = "abc"[p]
        points = sweep.points(quick)
        evals, trains, table = [], [], []
        for v in points:
            per_eval, per_final = [], []
            for s in ctx.seeds:
                run = ctx.train(scn, "hg-maddpg", s, sweep.learner(v))
                rep = _reward_of(ctx.evaluate(scn, run, s), scn)
                fin = _final(run.scalars["charts/episode_reward"])
                per_eval.append(rep)
                per_final.append(fin)
                rows.append({"panel": panel, "parameter": sweep.name, "setting": sweep.show(v),
                             "method": "hg-maddpg", "seed": s, "eval_seed": EVAL_SEED_OFFSET + s,
                             "train_episodes": int(run.scalars["episodes"][-1]),
                             "final_train_reward": fin, "eval_reward": rep["mean"],
                             "eval_reward_lo": rep["ci95"][0], "eval_reward_hi": rep["ci95"][1],
                             "n": rep["n"]})
            evals.append(_over_seeds(per_eval))
            trains.append(_values_over_seeds(per_final))
            table.append([sweep.show(v), _ci(trains[-1]), _ci(evals[-1])])
        xs = np.arange(len(points))
        _errorbars(ax, xs, evals, COLOURS["hg-maddpg"], "HG-MADDPG evaluated")
        _errorbars(ax, xs, trains, "tab:orange", "HG-MADDPG final training", offset=0.08,
                   linestyle=":", markerfacecolor="none")
        for name in HEURISTICS:
            ax.axhline(refs[name]["mean"], color=COLOURS[name], linestyle="--", linewidth=1,
                       label=LABELS[name])
        ax.set_xticks(xs, [sweep.show(v) for v in points])
        ax.set_xlabel(sweep.label)
        ax.set_ylabel("episode reward")
        ax.set_yscale("symlog", linthresh=10)
        ax.set_title(f"({panel}) reward vs {sweep.label}")
        ax.grid(alpha=0.3)
        tables.append((panel, sweep, table))
    axes[0, 0].legend(fontsize=7)
    out = ctx.out
    paths = [_save_png(fig, out / "fig6.png"),
             _write_csv(out / "fig6.csv", ("panel", "parameter", "setting", "method", "seed",
                                           "eval_seed", "train_episodes", "final_train_reward",
                                           "eval_reward", "eval_reward_lo", "eval_reward_hi", "n"),
                        rows)]
    md = _md_header(ctx, "Fig. 6 — HG-MADDPG reward vs denoising steps, batch size, learning rate",
                    f"Each panel varies one setting of HG-MADDPG on {BASE}, the others at their "
                    "defaults (T = 5, batch 512, learning rates 10⁻⁴); the learning-rate sweep sets "
                    "actor and critic rates together. Rewards as in Fig. 5: final training reward "
                    "(last 10 % of iterations) and evaluated reward (−p3_cost·I/U, deterministic "
                    "policy, held-out episodes).")
    for panel, sweep, table in tables:
        md += [f"## ({panel}) {sweep.label}", "",
               _md_table([sweep.name, "final training reward", "evaluated reward"], table), ""]
    md += ["## References (evaluated on the same episodes)", "",
           _md_table(["method", "evaluated reward"], [[LABELS[n], _ci(refs[n])] for n in HEURISTICS])]
    paths.append(_write_md(out / "fig6.md", md))
    return paths


# -- fig7: queuing energy ---------------------------------------------------------------------


def _fig7(ctx: _Context) -> list[Path]:
    quick = ctx.budget.quick
    k = max(2, ctx.budget.checkpoints)
    ctx.log(f"fig7: queuing energy vs episode (V, GER compute, data size); {k} checkpoints per run")
    rows, tables = [], []
    fig, axes = _figure(2, 3, (15, 8))
    for p, sweep in enumerate(PANELS["fig7"]):
        panel = "abc"[p]
        points = sweep.points(quick)
        top, bottom = axes[0, p], axes[1, p]
        colours = _setting_colours(len(points))
        qrate = {m: [] for m in METHODS}
        table = []
        for i, v in enumerate(points):
            scn = ctx.scenario(sweep.scenario(v), f"{sweep.name}={sweep.show(v)}")
            per_method: dict[str, dict] = {}
            for algo in LEARNED:
                runs = [ctx.train(scn, algo, s, checkpoints=k) for s in ctx.seeds]
                eps = np.array([c["episodes"] for c in runs[0].checkpoints])
                energy = np.array([[c["metrics"]["energy_wh"]["mean"] for c in r.checkpoints]
                                   for r in runs])
                if energy.shape[1] < 2:
                    raise ValueError(f"fig7 needs ≥ 2 training iterations per run, got "
                                     f"{ctx.budget.train_episodes} episodes / {ctx.budget.worlds} worlds")
                delta = np.diff(energy, axis=1)  # SPEC §12: change of per-slot energy
                for r, e_row, d_row in zip(runs, energy, np.pad(delta, ((0, 0), (1, 0)),
                                                                 constant_values=np.nan)):
                    for c, e, d in zip(r.checkpoints, e_row, d_row):
                        mt = c["metrics"]
                        rows.append(_fig7_row(panel, sweep, v, algo, r.seed, c["episodes"], mt, d))
                last = [r.checkpoints[-1]["metrics"] for r in runs]
                per_method[algo] = {
                    "queue": _over_seeds([m["final_queue_wh"] for m in last]),
                    "rate": _over_seeds([m["queue_rate_wh"] for m in last]),
                    "energy": _over_seeds([m["energy_wh"] for m in last]),
                    "mean_abs_delta": _values_over_seeds(np.nanmean(np.abs(delta), axis=1)),
                    "last_delta": _values_over_seeds(delta[:, -1]),
                }
                if algo == "hg-maddpg":
                    mean = delta.mean(axis=0)
                    lo, hi = np.full_like(mean, np.nan), np.full_like(mean, np.nan)
                    if len(runs) >= 2:
                        for j in range(delta.shape[1]):
                            lo[j], hi[j] = interval(delta[:, j])["ci95"]
                    _band(top, eps[1:], mean, lo, hi, colours[i], f"{sweep.name} = {sweep.show(v)}",
                          smooth=False, marker="o", markersize=3)
            for name in HEURISTICS:
                per_seed = [ctx.evaluate(scn, name, s) for s in ctx.seeds]
                for s, mt in zip(ctx.seeds, per_seed):
                    rows.append(_fig7_row(panel, sweep, v, name, s, None, mt, None))
                per_method[name] = {"queue": _over_seeds([m["final_queue_wh"] for m in per_seed]),
                                    "rate": _over_seeds([m["queue_rate_wh"] for m in per_seed]),
                                    "energy": _over_seeds([m["energy_wh"] for m in per_seed])}
            for m in METHODS:
                qrate[m].append(per_method[m]["rate"])
                pm = per_method[m]
                table.append([sweep.show(v), LABELS[m], _ci(pm["queue"]), _ci(pm["rate"]),
                              _ci(pm["energy"]),
                              _ci(pm["mean_abs_delta"]) if "mean_abs_delta" in pm else "–",
                              _ci(pm["last_delta"]) if "last_delta" in pm else "–"])
        top.axhline(0.0, color="gray", linewidth=0.8)
        top.set_xlabel("training episode")
        top.set_ylabel("queuing energy ΔE (Wh per UAV per slot)")
        top.set_title(f"({panel}) HG-MADDPG queuing energy vs episode, by {sweep.name}", fontsize=9)
        top.legend(fontsize=7)
        top.grid(alpha=0.3)
        _methods_vs_setting(bottom, points, qrate, sweep, "Q/T at the end of an episode (Wh per slot)",
                            f"({panel}) final queue rate Q/T after training", spread=0.04)
        tables.append((panel, sweep, table))
    axes[1, 0].legend(fontsize=7, ncol=2)
    out = ctx.out
    cols = ("panel", "parameter", "setting", "method", "seed", "eval_seed", "episode", "energy_wh",
            "energy_wh_lo", "energy_wh_hi", "queuing_energy_wh", "final_queue_wh",
            "final_queue_wh_lo", "final_queue_wh_hi", "queue_rate_wh", "queue_rate_wh_lo",
            "queue_rate_wh_hi", "n")
    paths = [_save_png(fig, out / "fig7.png"), _write_csv(out / "fig7.csv", cols, rows)]
    md = _md_header(
        ctx, "Fig. 7 — queuing energy under V, GER compute and data size",
        f"Each learned run is trained in {k} chunks (exact resume); after each chunk the "
        "deterministic policy is evaluated on the held-out episodes. *Queuing energy* ΔE "
        "(SPEC §12: the mean change of a UAV's per-slot energy between consecutive episodes) "
        "is measured here between consecutive evaluations: ΔE_k = E_k − E_(k−1), E the mean "
        "energy per UAV per slot (Wh); the training loop logs no per-episode energy, so "
        "evaluations stand in for episodes. The table adds the final mean energy queue Q, "
        "Q/T (mean-rate stability: Q/T → 0) and the energy per slot from the last evaluation; "
        "heuristics and the oracle do not learn, so they have Q, Q/T and energy only.")
    for panel, sweep, table in tables:
        md += [f"## ({panel}) {sweep.label}", "",
               _md_table([sweep.name, "method", "final Q (Wh)", "Q/T (Wh/slot)", "energy (Wh/slot)",
                          "mean abs ΔE", "last ΔE"], table), ""]
    paths.append(_write_md(out / "fig7.md", md))
    return paths


def _fig7_row(panel, sweep, v, method, seed, episode, mt, delta) -> dict:
    row = {"panel": panel, "parameter": sweep.name, "setting": sweep.show(v), "method": method,
           "seed": seed, "eval_seed": EVAL_SEED_OFFSET + seed, "episode": episode,
           "queuing_energy_wh": delta, "n": mt["energy_wh"]["n"]}
    for key in ("energy_wh", "final_queue_wh", "queue_rate_wh"):
        row[key] = mt[key]["mean"]
        row[f"{key}_lo"], row[f"{key}_hi"] = mt[key]["ci95"]
    return row


def _setting_colours(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.0, 0.85, n)]


# -- fig8: latency vs episode ------------------------------------------------------------------


def _fig8(ctx: _Context) -> list[Path]:
    quick = ctx.budget.quick
    ctx.log("fig8: task latency vs episode (GER compute, GER count, data size)")
    rows, tables = [], []
    fig, axes = _figure(len(LEARNED), 3, (15, 10), sharex=True)
    for p, sweep in enumerate(PANELS["fig8"]):
        panel = "abc"[p]
        points = sweep.points(quick)
        colours = _setting_colours(len(points))
        table = []
        for i, v in enumerate(points):
            scn = ctx.scenario(sweep.scenario(v), f"{sweep.name}={sweep.show(v)}")
            oracle = None
            for method, seed, run, mt in ctx.methods_on(scn):
                base = {"panel": panel, "parameter": sweep.name, "setting": sweep.show(v),
                        "method": method, "seed": seed, "eval_seed": EVAL_SEED_OFFSET + seed}
                if run is not None:
                    sc = run.scalars
                    for ep, lat, ok in zip(sc["episodes"], sc["charts/latency_s"],
                                           sc["charts/completion_rate"]):
                        rows.append({**base, "eval_seed": None, "kind": "train", "episode": int(ep),
                                     "latency_s": lat, "completion_rate": ok})
                rows.append({**base, "kind": "eval", "latency_s": mt["latency_s"]["mean"],
                             "latency_s_lo": mt["latency_s"]["ci95"][0],
                             "latency_s_hi": mt["latency_s"]["ci95"][1],
                             "completion_rate": mt["completion_rate"]["mean"],
                             "n": mt["latency_s"]["n"]})
            per = _group_eval(ctx, scn)
            oracle = per["oracle"]["latency"]
            for r, algo in enumerate(LEARNED):
                runs = [ctx.train(scn, algo, s) for s in ctx.seeds]
                x, m, lo, hi = _curve(runs, "charts/latency_s")
                ax = axes[r, p]
                _band(ax, x, m, lo, hi, colours[i], f"{sweep.name} = {sweep.show(v)}")
                if oracle["mean"] is not None:
                    ax.axhline(oracle["mean"], color=colours[i], linestyle=":", linewidth=1)
                lat = np.stack([rr.scalars["charts/latency_s"] for rr in runs])
                half = lat[:, lat.shape[1] // 2:]
                table.append([sweep.show(v), LABELS[algo],
                              _ci(_values_over_seeds([_final(rr.scalars["charts/latency_s"])
                                                      for rr in runs])),
                              f"{np.nanmin(half):.4g} – {np.nanmax(half):.4g}",
                              _ci(per[algo]["latency"]), _ci(per[algo]["completion"], 100, 3, (0.0, 1.0))])
            for name in HEURISTICS:
                table.append([sweep.show(v), LABELS[name], "–", "–", _ci(per[name]["latency"]),
                              _ci(per[name]["completion"], 100, 3, (0.0, 1.0))])
        for r, algo in enumerate(LEARNED):
            ax = axes[r, p]
            ax.set_title(f"({panel}) {LABELS[algo]}: latency vs episode, by {sweep.name}", fontsize=9)
            ax.set_ylabel("latency of successful tasks (s)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
            if r == len(LEARNED) - 1:
                ax.set_xlabel("training episode")
        tables.append((panel, sweep, table))
    out = ctx.out
    cols = ("panel", "parameter", "setting", "method", "seed", "eval_seed", "kind", "episode",
            "latency_s", "latency_s_lo", "latency_s_hi", "completion_rate", "n")
    paths = [_save_png(fig, out / "fig8.png"), _write_csv(out / "fig8.csv", cols, rows)]
    md = _md_header(
        ctx, "Fig. 8 — task latency vs training episode under GER compute, GER count, data size",
        "Curves: `charts/latency_s` of `scalars.csv` (mean latency of the iteration's successful "
        "tasks, with exploration), mean over seeds; dotted lines: the oracle's evaluated latency "
        "in the same setting. Table: final training latency (last 10 % of iterations), the band "
        "(min – max over the second half of training, all seeds), and the evaluated latency "
        "(deterministic policy, held-out episodes) with the completion rate, for every method.")
    for panel, sweep, table in tables:
        md += [f"## ({panel}) {sweep.label}", "",
               _md_table([sweep.name, "method", "final training latency (s)",
                          "band, 2nd half (s)", "evaluated latency (s)", "completion (%)"], table), ""]
    paths.append(_write_md(out / "fig8.md", md))
    return paths


def _group_eval(ctx: _Context, scn: Scenario) -> dict:
    """Per method: latency and completion over seeds on one scenario (runs and evals cached)."""
    per = {}
    for method in METHODS:
        mts = [ctx.evaluate(scn, ctx.train(scn, method, s) if method in LEARNED else method, s)
               for s in ctx.seeds]
        per[method] = {"latency": _over_seeds([m["latency_s"] for m in mts]),
                       "completion": _over_seeds([m["completion_rate"] for m in mts]),
                       "per_seed": [m["latency_s"]["mean"] for m in mts]}
    return per


# -- fig9: latency vs settings -------------------------------------------------------------------


def _fig9(ctx: _Context) -> list[Path]:
    quick = ctx.budget.quick
    ctx.log(f"fig9: latency vs GER compute, GER count, data size on {BASE}; seeds {list(ctx.seeds)}")
    rows, tables = [], []
    # per distinct scenario (the base setting recurs in every panel): per-seed relative differences
    rel: dict[str, dict[str, list]] = {"maddpg": {}, "mappo": {}}
    fig, axes = _figure(1, 3, (16, 5))
    for p, sweep in enumerate(PANELS["fig9"]):
        panel = "abc"[p]
        points = sweep.points(quick)
        stats = {m: [] for m in METHODS}
        table = []
        for v in points:
            scn = ctx.scenario(sweep.scenario(v), f"{sweep.name}={sweep.show(v)}")
            for method, seed, run, mt in ctx.methods_on(scn):
                row = {"panel": panel, "parameter": sweep.name, "setting": sweep.show(v),
                       "method": method, "seed": seed, "eval_seed": EVAL_SEED_OFFSET + seed,
                       "train_episodes": int(run.scalars["episodes"][-1]) if run else None,
                       "n": mt["latency_s"]["n"]}
                for key in ("latency_s", "completion_rate", "energy_wh", "p3_cost"):
                    row[key] = mt[key]["mean"]
                    row[f"{key}_lo"], row[f"{key}_hi"] = mt[key]["ci95"]
                rows.append(row)
            per = _group_eval(ctx, scn)
            for m in METHODS:
                stats[m].append(per[m]["latency"])
            for other in rel:
                rel[other][json.dumps(_scenario_values(scn), sort_keys=True)] = [_relative(o, h) for o, h in
                                            zip(per[other]["per_seed"], per["hg-maddpg"]["per_seed"])]
            table.append([sweep.show(v)] + [f"{_ci(per[m]['latency'])} ({_ci(per[m]['completion'], 100, 3, (0.0, 1.0))} %)"
                                            for m in METHODS])
        _methods_vs_setting(axes[0, p], points, stats, sweep, "latency of successful tasks (s)",
                            f"({panel}) latency vs {sweep.label}", spread=0.03)
        tables.append((panel, sweep, table))
    axes[0, 0].legend(fontsize=7, ncol=2)
    summary = []
    for other, per_setting in rel.items():
        arr = np.array(list(per_setting.values()), dtype=float)  # (settings, seeds)
        with np.errstate(all="ignore"):
            per_seed = np.nanmean(arr, axis=0) if arr.size else np.array([])
        s = _values_over_seeds(list(per_seed))
        summary.append([f"HG-MADDPG vs {LABELS[other]}", _ci(s, 1, 3), f"{PAPER_CLAIM[other]:.2f}",
                        str(arr.shape[0])])
    out = ctx.out
    cols = ["panel", "parameter", "setting", "method", "seed", "eval_seed", "train_episodes"]
    for key in ("latency_s", "completion_rate", "energy_wh", "p3_cost"):
        cols += [key, f"{key}_lo", f"{key}_hi"]
    cols.append("n")
    paths = [_save_png(fig, out / "fig9.png"), _write_csv(out / "fig9.csv", cols, rows)]
    md = _md_header(
        ctx, "Fig. 9 — task latency vs GER compute, number of GERs, data size (3 UAVs, V = 0.5)",
        f"Base scenario {BASE}. Each learned method is trained per setting (the GER count changes "
        "the observation size) and evaluated deterministically on held-out episodes. Latency: "
        "evaluate's `latency_s`, the mean latency of tasks that met the deadline; the completion "
        "rate is beside it in brackets (its interval clipped to [0, 100] %), since a method "
        "that fails hard tasks has a lower latency over the rest.")
    for panel, sweep, table in tables:
        md += [f"## ({panel}) {sweep.label}", "",
               "Latency (s), mean [95 % interval], completion rate in brackets.", "",
               _md_table([sweep.name] + [LABELS[m] for m in METHODS], table), ""]
    md += ["## Relative latency difference", "",
           "(L_other − L_HG-MADDPG) / L_other in %, per seed averaged over the distinct settings of "
           "the three panels (the base setting, which recurs in every panel, counts once), then "
           "mean and interval over seeds (positive: HG-MADDPG lower).", "",
           _md_table(["comparison", "measured (%)", "paper claims (%)", "settings"], summary)]
    paths.append(_write_md(out / "fig9.md", md))
    return paths


def _relative(other: float | None, ours: float | None) -> float:
    if other is None or ours is None or not np.isfinite(other) or not np.isfinite(ours) or other == 0:
        return float("nan")
    return 100.0 * (other - ours) / other


# -- fig10: trajectories and GER map ---------------------------------------------------------------


def _fig10(ctx: _Context, policy_name: str) -> list[Path]:
    from .baselines import make_policy
    from .env import RescueEnv
    from .learned import LEARNED as SHIPPED_NAMES
    from .learned import load_policy

    scn = scenario_mod.load("fig10")
    seed = 0
    ctx.log(f"fig10: trajectories of {scn.uav.count} UAVs over {scn.episode.slots} slots, "
            f"policy {policy_name}, world 0 of seed {seed}")
    env = RescueEnv(scn, 1, seed)
    if policy_name in HEURISTICS:
        policy = make_policy(policy_name, seed, 0)
    elif policy_name in SHIPPED_NAMES or Path(policy_name).suffix == ".pt":
        policy = load_policy(policy_name, scn, seed)
    else:
        raise ValueError(f"fig10 policy {policy_name!r}: a heuristic ({', '.join(HEURISTICS)}), "
                         f"a shipped policy ({', '.join(SHIPPED_NAMES)}) or a checkpoint path")
    world = env.world
    k_max = scn.k_max
    rows, paths_xy = [], []
    for slot in range(scn.episode.slots):
        areas = env.areas[0].copy()
        r = env.step(policy(env.context()))
        o = r.outcome
        paths_xy.append(o.path[0])  # (U, 4, 2)
        for u in range(scn.uav.count):
            served = ("airship" if o.airship[0, u] else
                      f"GER {int(o.ger[0, u])}" if o.ger[0, u] >= 0 else "local")
            rows.append({"uav": u, "slot": slot, "area": int(areas[u]), "target": int(o.target[0, u]),
                         "served_by": served, "ger": int(o.ger[0, u]),
                         "local_share": float(o.local_share[0, u]),
                         "start_x": float(o.start_xy[0, u, 0]), "start_y": float(o.start_xy[0, u, 1]),
                         "end_x": float(o.end_xy[0, u, 0]), "end_y": float(o.end_xy[0, u, 1]),
                         "distance_m": float(o.distance[0, u]), "latency_s": float(o.latency[0, u]),
                         "success": int(bool(o.success[0, u])), "energy_wh": float(o.energy_wh[0, u]),
                         "queue_wh": float(r.queue_wh[0, u]),
                         "path": ";".join(f"{x:.1f}:{y:.1f}" for x, y in o.path[0, u])})
    paths_xy = np.stack(paths_xy, axis=1)  # (U, I, 4, 2)

    grid = world.grid
    lo, hi = grid.bounds()
    obs_xy, obs_r, obs_h = world.obstacle_xy[0], world.obstacle_radius[0], world.obstacle_height[0]
    ger_xy, ger_f = world.ger_xy[0], world.ger_fmax[0]
    altitude = scn.uav.altitude_m
    tall = obs_h > altitude
    uav_colours = ["tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown",
                   "tab:pink", "tab:olive", "tab:cyan", "black"]

    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    fig = Figure(figsize=(20, 6.5), layout="constrained")
    ax_a = fig.add_subplot(1, 3, 1)
    ax_b = fig.add_subplot(1, 3, 2, projection="3d")
    ax_c = fig.add_subplot(1, 3, 3)
    km = 1e-3
    from matplotlib import colormaps

    cells = colormaps["tab20"]
    for b in range(grid.count):
        ax_a.add_patch(Rectangle(lo[b] * km, *((hi[b] - lo[b]) * km), facecolor=cells(b % 20),
                                 alpha=0.35, edgecolor="white"))
        cx, cy = (lo[b] + hi[b]) / 2 * km
        ax_a.text(cx, cy, str(b), ha="center", va="center", fontsize=8, color="dimgray")
    ax_a.scatter(ger_xy[:, 0] * km, ger_xy[:, 1] * km, s=4, color="black", label="GER")
    for (x, y), rad, t in zip(obs_xy, obs_r, tall):
        ax_a.add_patch(Circle((x * km, y * km), max(rad, 250.0) * km,
                              color="firebrick" if t else "gray", alpha=0.8))
    for u in range(scn.uav.count):
        c = uav_colours[u % len(uav_colours)]
        line = paths_xy[u].reshape(-1, 2) * km
        ax_a.plot(line[:, 0], line[:, 1], color=c, linewidth=1.8, label=f"UAV {u}")
        ends = paths_xy[u, :, -1] * km
        ax_a.scatter(ends[:, 0], ends[:, 1], color=c, s=18, zorder=3)
        for i, (x, y) in enumerate(ends):
            ax_a.annotate(str(i + 1), (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax_a.scatter(*paths_xy[u, 0, 0] * km, marker="^", color=c, s=50, zorder=3)
    ax_a.set_xlim(0, scn.zone.width_m * km)
    ax_a.set_ylim(0, scn.zone.height_m * km)
    ax_a.set_aspect("equal")
    ax_a.set_xlabel("east (km)")
    ax_a.set_ylabel("north (km)")
    ax_a.set_title(f"(a) {grid.count} subareas and 2-D trajectories ({policy_name}); "
                   "numbers: slot ends; red: risk sources taller than H", fontsize=8)
    ax_a.legend(fontsize=7, loc="upper right")

    theta = np.linspace(0, 2 * np.pi, 24)
    zs = np.array([0.0, 1.0])
    for (x, y), rad, h, t in zip(obs_xy, obs_r, obs_h, tall):
        xx = x * km + rad * km * np.cos(theta)[None, :]
        yy = y * km + rad * km * np.sin(theta)[None, :]
        zz = (zs * h)[:, None] * np.ones_like(theta)[None, :]
        ax_b.plot_surface(np.repeat(xx, 2, 0), np.repeat(yy, 2, 0), zz,
                          color="firebrick" if t else "gray", alpha=0.6, linewidth=0)
    for u in range(scn.uav.count):
        c = uav_colours[u % len(uav_colours)]
        line = paths_xy[u].reshape(-1, 2) * km
        ax_b.plot(line[:, 0], line[:, 1], np.full(len(line), altitude), color=c, linewidth=1.8,
                  label=f"UAV {u}")
        ends = paths_xy[u, :, -1] * km
        ax_b.scatter(ends[:, 0], ends[:, 1], np.full(len(ends), altitude), color=c, s=12)
    ax_b.scatter(ger_xy[:, 0] * km, ger_xy[:, 1] * km, np.full(len(ger_xy), scn.ger.height_m),
                 s=3, color="black")
    ax_b.set_xlim(0, scn.zone.width_m * km)
    ax_b.set_ylim(0, scn.zone.height_m * km)
    ax_b.set_zlim(0, max(float(obs_h.max(initial=0.0)), altitude) * 1.2)
    ax_b.set_box_aspect((1, 1, 0.4))
    ax_b.set_xlabel("east (km)")
    ax_b.set_ylabel("north (km)")
    ax_b.set_zlabel("height (m)")
    ax_b.set_title(f"(b) 3-D trajectories at H = {altitude:g} m; cylinders: risk sources "
                   "(red: taller than H, flown around)", fontsize=8)

    used = {int(r["ger"]) for r in rows if r["ger"] >= 0}
    sc = ax_c.scatter(ger_xy[:, 0] * km, ger_xy[:, 1] * km, c=ger_f / 1e12, cmap="viridis", s=28,
                      vmin=scn.ger.compute_hz[0] / 1e12, vmax=scn.ger.compute_hz[1] / 1e12)
    if used:
        idx = np.array(sorted(used))
        ax_c.scatter(ger_xy[idx, 0] * km, ger_xy[idx, 1] * km, facecolors="none", edgecolors="red",
                     s=90, linewidths=1.2, label="served a task")
        ax_c.legend(fontsize=7, loc="upper right")
    for b in range(grid.count):
        ax_c.add_patch(Rectangle(lo[b] * km, *((hi[b] - lo[b]) * km), fill=False, edgecolor="gray",
                                 linewidth=0.6))
    fig.colorbar(sc, ax=ax_c, label="f_j^max (10^12 cycles/s)")
    ax_c.set_xlim(0, scn.zone.width_m * km)
    ax_c.set_ylim(0, scn.zone.height_m * km)
    ax_c.set_aspect("equal")
    ax_c.set_xlabel("east (km)")
    ax_c.set_ylabel("north (km)")
    ax_c.set_title(f"(c) GER compute map: {scn.ger.count} GERs coloured by f_j^max", fontsize=8)

    out = ctx.out
    cols = ("uav", "slot", "area", "target", "served_by", "ger", "local_share", "start_x", "start_y",
            "end_x", "end_y", "distance_m", "latency_s", "success", "energy_wh", "queue_wh", "path")
    written = [_save_png(fig, out / "fig10.png"), _write_csv(out / "fig10.csv", cols, rows)]
    per_cell = np.bincount(grid.cell_of(ger_xy), weights=ger_f, minlength=grid.count) / np.maximum(
        np.bincount(grid.cell_of(ger_xy), minlength=grid.count), 1)
    md = [f"# Fig. 10 — exploration and GER compute ({scn.name}, policy {policy_name})", "",
          f"One world (world 0 of seed {seed}), {scn.uav.count} UAVs, {grid.count} subareas "
          f"({grid.cols}×{grid.rows}), {scn.episode.slots} slots of {scn.episode.slot_s:g} s, "
          f"{scn.obstacles.count} risk sources ({int(tall.sum())} taller than H = {altitude:g} m), "
          f"{scn.ger.count} GERs (K_max = {k_max}). Areas from the Hungarian selection (S24); "
          "targets and shares from the policy; legs from the world's path planner.", "",
          _md_table(["UAV", "slot", "subarea", "served by", "ς", "distance (km)", "latency (s)",
                     "met deadline", "energy (Wh)", "queue after (Wh)"],
                    [[r["uav"], r["slot"] + 1, r["area"], r["served_by"], f"{r['local_share']:.2f}",
                      f"{r['distance_m'] / 1e3:.2f}", f"{r['latency_s']:.1f}",
                      "yes" if r["success"] else "no", f"{r['energy_wh']:.2f}", f"{r['queue_wh']:.2f}"]
                     for r in rows]), "",
          "## GER compute per subarea (mean f_j^max, 10^12 cycles/s)", "",
          _md_table(["subarea"] + [str(b) for b in range(grid.count)],
                    [["mean f_j^max"] + [f"{f / 1e12:.2f}" for f in per_cell]])]
    written.append(_write_md(out / "fig10.md", md))
    return written
