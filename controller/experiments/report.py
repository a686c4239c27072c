"""Statistics over seeds and the writers of the figures' CSV, markdown and PNG files."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from controller.learning.evaluate import interval
from sitl.model.scenario import Scenario

from .runs import COLOURS, EVAL_SEED_OFFSET, LABELS, LEARNED, METHODS, Context, Run

# -- statistics ------------------------------------------------------------------------


def over_seeds(per_seed: Sequence[dict]) -> dict:
    """Mean and 95 % interval over seeds of per-seed metrics {"mean", "ci95", "n"}.

    With one seed: that seed's interval over its evaluation episodes.
    """
    means = [m["mean"] for m in per_seed if m["mean"] is not None and np.isfinite(m["mean"])]
    if len(means) >= 2:
        iv = interval(np.array(means))
        return {"mean": iv["mean"], "lo": iv["ci95"][0], "hi": iv["ci95"][1], "n": len(means), "over": "seeds"}
    if len(means) == 1:
        m = next(m for m in per_seed if m["mean"] is not None and np.isfinite(m["mean"]))
        return {"mean": m["mean"], "lo": m["ci95"][0], "hi": m["ci95"][1], "n": m["n"], "over": "episodes"}
    return {"mean": None, "lo": None, "hi": None, "n": 0, "over": "none"}


def values_over_seeds(values: Sequence[float]) -> dict:
    """Mean and Student-t 95 % interval of one number per seed (none with one seed)."""
    x = np.array([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"mean": None, "lo": None, "hi": None, "n": 0, "over": "none"}
    if x.size == 1:
        return {"mean": float(x[0]), "lo": None, "hi": None, "n": 1, "over": "one seed"}
    iv = interval(x)
    return {"mean": iv["mean"], "lo": iv["ci95"][0], "hi": iv["ci95"][1], "n": int(x.size), "over": "seeds"}


def seed_curve(runs: Sequence[Run], column: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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


def reward_of(metrics: dict, scn: Scenario) -> dict:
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


def fmt_ci(s: dict, scale: float = 1.0, digits: int = 4, bounds: tuple[float, float] | None = None) -> str:
    """ "mean [lo, hi]"; `bounds` clips the interval to a quantity's range (a rate to [0, 1])."""
    if s.get("mean") is None:
        return "–"
    m = s["mean"] * scale
    if s.get("lo") is None or s.get("hi") is None:
        return f"{m:.{digits}g}"
    lo, hi = s["lo"], s["hi"]
    if bounds is not None:
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
    return f"{m:.{digits}g} [{lo * scale:.{digits}g}, {hi * scale:.{digits}g}]"


def write_csv(path: Path, columns: Sequence[str], rows: Sequence[dict]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([_num(r.get(c)) if not isinstance(r.get(c), str) else r[c] for c in columns])
    return path


def md_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def md_header(ctx: Context, title: str, what: str) -> list[str]:
    b = ctx.budget
    seeds = ", ".join(str(s) for s in ctx.seeds)
    evals = ", ".join(str(EVAL_SEED_OFFSET + s) for s in ctx.seeds)
    over = "Student-t over seeds" if len(ctx.seeds) >= 2 else "one seed: Student-t over that seed's evaluation episodes"
    lines = [
        f"# {title}",
        "",
        what,
        "",
        f"- mode: {'quick' if b.quick else 'full'}; training seeds {seeds}; evaluation seeds {evals} (held-out worlds)",
        f"- {b.train_episodes} training episodes per run ({b.worlds} worlds per iteration); "
        f"{b.eval_episodes} evaluation episodes per (setting, method, seed)",
        f"- 95 % intervals: {over}",
        f"- {LABELS['shipped']}: the shipped checkpoint `policies/checkpoints/hg-maddpg.pt` evaluated as it "
        "is (its recipe, not this budget, trained it; docs/learning.md)",
    ]
    if b.quick:
        lines.append(QUICK_NOTE.format(episodes=b.train_episodes))
    return lines + [""]


QUICK_NOTE = (
    "- quick: the learners here are short runs ({episodes} training episodes), not trained to "
    "convergence; their figures say little about the methods"
)
"""What `--quick` says about its learners, in every table and in its log."""


def write_md(path: Path, lines: Sequence[str]) -> Path:
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path


def new_figure(rows: int, cols: int, size: tuple[float, float], **kw):
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    return fig, fig.subplots(rows, cols, squeeze=False, **kw)


def save_png(fig, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110, format="png")
    return path


def band(ax, x, mean, lo, hi, colour, label, smooth=True, **kw):
    f = _smooth if smooth else (lambda v: v)
    ax.plot(x, f(mean), color=colour, label=label, **kw)
    if np.isfinite(lo).any():
        ax.fill_between(x, f(lo), f(hi), color=colour, alpha=0.2, linewidth=0)


def errorbars(ax, xs, stats: Sequence[dict], colour, label, offset=0.0, **kw):
    x = np.asarray(xs, dtype=float) + offset
    m = np.array([s["mean"] if s["mean"] is not None else np.nan for s in stats], dtype=float)
    lo = np.array([s["lo"] if s.get("lo") is not None else np.nan for s in stats], dtype=float)
    hi = np.array([s["hi"] if s.get("hi") is not None else np.nan for s in stats], dtype=float)
    err = np.stack([np.where(np.isfinite(lo), m - lo, 0.0), np.where(np.isfinite(hi), hi - m, 0.0)])
    ax.errorbar(x, m, yerr=err, color=colour, label=label, capsize=3, marker="o", markersize=4, **kw)


def methods_vs_setting(ax, points, stats: dict, sweep, ylabel: str, title: str, spread: float):
    """One panel: every method's mean and interval against the swept setting."""
    xs = np.arange(len(points))
    for j, m in enumerate(METHODS):
        errorbars(
            ax,
            xs,
            stats[m],
            COLOURS[m],
            LABELS[m],
            offset=(j - len(METHODS) / 2) * spread,
            linestyle="-" if m in LEARNED else ":",
        )
    ax.set_xticks(xs, [sweep.show(v) for v in points])
    ax.set_xlabel(sweep.label)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)


def setting_colours(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.0, 0.85, n)]
