"""`rescue-ctl train`: one learner trained on the vectorised environment, resumable."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from controller.policy.algorithms import BY_NAME, NAMES, check_config, names_where, parse_overrides, prose
from controller.policy.baselines import POLICIES
from sitl.model import scenario as scenario_mod

from .checks import SEED, UsageProblem, finite
from .checks import positive as _positive
from .console import err


def train(
    ctx: typer.Context,
    recipe: Optional[str] = typer.Option(
        None, help="Shipped recipe name or TOML file; given options and --set override it."
    ),
    algo: str = typer.Option("hg-maddpg", help="hg-maddpg, maddpg or mappo."),
    scenario: str = typer.Option("paper-fig9", help="Preset name or TOML file."),
    episodes: int = typer.Option(300, help="Episodes in total (W run in parallel per iteration)."),
    seed: int = typer.Option(0, help="Seeds numpy, torch and the worlds.", **SEED),
    out: Path = typer.Option(Path("runs/train"), help="Directory for checkpoint.pt, policy.pt, scalars.csv."),
    resume: bool = typer.Option(False, "--resume", help="Continue from out/checkpoint.pt."),
    worlds: int = typer.Option(16, help="Worlds stepped together (episodes per iteration)."),
    batch: int = typer.Option(0, help="Mini-batch size (0: the algorithm's default)."),
    lr: float = typer.Option(0.0, help="Learning rate for actor and critic (0: default).", callback=finite),
    diffusion_steps: int = typer.Option(0, help="T of the diffusion actor (0: default 5)."),
    threads: int = typer.Option(1, help="torch CPU threads (1 is fastest on a busy 2-core machine)."),
    bc_weight: float = typer.Option(
        -1.0,
        help="hg-maddpg: weight of the S37 denoising loss on high-value replay actions (−1: default).",
        callback=finite,
    ),
    demos: Optional[str] = typer.Option(
        None,
        help="hg-maddpg/maddpg: a heuristic (e.g. greedy) whose episodes "
        "seed the replay and a behaviour-cloning term (DDPG from demonstrations).",
    ),
    demo_episodes: int = typer.Option(200, help="Episodes of --demos to record."),
    demo_weight: float = typer.Option(1.0, help="Weight of the behaviour-cloning term on --demos.", callback=finite),
    critic_layers: int = typer.Option(0, help="hg-maddpg/maddpg: hidden layers per critic (0: SPEC's one)."),
    set_: list[str] = typer.Option(
        [],
        "--set",
        help="KEY=VALUE: any setting of the learner's config "
        "(policies/maddpg.py MADDPGConfig, policies/mappo.py MAPPOConfig); repeatable, "
        "applied after the flags above.",
    ),
) -> None:
    """Train HG-MADDPG, MADDPG or MAPPO on the vectorised environment, with resumable checkpoints."""
    import torch

    from controller.learning.recipe import apply as apply_recipe
    from controller.learning.train import train as run

    from .checks import train_out

    (algo, scenario, episodes, seed, worlds, demos, demo_episodes, demo_weight), base = apply_recipe(recipe, ctx)
    spec = _algorithm(algo)
    _positive("--episodes", episodes)
    _positive("--worlds", worlds)
    _positive("--threads", threads)
    overrides: dict = base
    if batch:
        if not spec.off_policy:
            raise UsageProblem(f"--batch applies to {_where(off_policy=True)} ({spec.label} uses whole rollouts)")
        overrides["batch"] = _positive("--batch", batch)
    if lr:
        if lr < 0:
            raise UsageProblem(f"--lr = {lr}: must be > 0")
        overrides.update({"lr_actor": lr, "lr_critic": lr})
    if diffusion_steps:
        if not spec.diffusion:
            raise UsageProblem(f"--diffusion-steps applies to {_where(diffusion=True)} only")
        overrides["diffusion_steps"] = _positive("--diffusion-steps", diffusion_steps)
    if bc_weight >= 0:
        if not spec.diffusion:
            raise UsageProblem(f"--bc-weight applies to {_where(diffusion=True)} only")
        overrides["bc_weight"] = bc_weight
    if demos is not None:
        if not spec.off_policy:
            raise UsageProblem(f"--demos applies to {_where(off_policy=True)} (off-policy learners)")
        if demos not in POLICIES or demos == "oracle":
            raise UsageProblem(
                f"--demos {demos!r}: use a heuristic ({', '.join(p for p in POLICIES if p != 'oracle')})"
            )
        _positive("--demo-episodes", demo_episodes)
        if not demo_weight >= 0:
            raise UsageProblem(f"--demo-weight = {demo_weight}: must be ≥ 0")
        overrides["demo_weight"] = demo_weight
    if critic_layers:
        if not spec.off_policy:
            raise UsageProblem(f"--critic-layers applies to {_where(off_policy=True)}")
        overrides["critic_layers"] = _positive("--critic-layers", critic_layers)
    try:
        overrides.update(parse_overrides(algo, set_))
        check_config(algo, overrides)
    except ValueError as e:
        raise UsageProblem(str(e)) from None
    if overrides.get("demo_pretrain") and demos is None:
        raise UsageProblem("--set demo_pretrain: pre-training clones demonstrations; add --demos (e.g. greedy)")
    train_out(out, resume)
    torch.set_num_threads(threads)
    scn = scenario_mod.load(scenario)
    plain = None if err.is_terminal else PlainProgress(f"{algo} on {scn.name}", episodes, resume)
    with Progress(
        TextColumn(f"{algo} on {scn.name}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("episodes {task.fields[info]}"),
        TimeElapsedColumn(),
        console=err,
        disable=plain is not None,
    ) as bar:
        task = bar.add_task("train", total=episodes, info="")

        def progress(n: int, row: dict) -> None:
            if plain is not None:
                plain.update(n, row)
            if "pretrain" in row:
                bar.update(task, info=f"pre-training {row['pretrain']} updates, demo loss {row['losses/demo']:.3g}")
                return
            info = (
                f"reward {row['charts/episode_reward']:.3g}  P3 {row['charts/p3_cost']:.4g}  "
                f"critic {row.get('losses/critic', row.get('losses/value', float('nan'))):.3g}  "
                f"{row['charts/updates_per_s']:.1f} upd/s"
            )
            bar.update(task, advance=n, info=info)

        row = run(
            algo,
            scn,
            episodes,
            seed,
            out,
            resume=resume,
            worlds=worlds,
            overrides=overrides,
            progress=progress,
            demos=demos,
            demo_episodes=demo_episodes,
        )
    if row.get("complete"):
        print(
            f"{out} already holds a complete run of {algo} on {scn.name}: {row['episodes']} episodes "
            f"(asked for {episodes}), last P3 cost {row.get('charts/p3_cost', float('nan')):.4g}; "
            "nothing trained, nothing rewritten (a larger --episodes continues it)"
        )
        return
    out_print = (
        f"trained {algo} on {scn.name}: {row.get('episodes')} episodes, "
        f"last P3 cost {row.get('charts/p3_cost', float('nan')):.4g}, "
        f"{row.get('charts/wall_s', 0):.0f} s; wrote {out}/policy.pt, checkpoint.pt, scalars.csv"
    )
    print(out_print)


class PlainProgress:
    """Progress as plain lines on stderr, where it is not a terminal (rich's bar is off there): one
    at each further tenth of the episodes, at the last one, and whenever `every_s` seconds have
    passed without a line (the demonstrations' pre-training too)."""

    def __init__(self, what: str, total: int, resume: bool = False, every_s: float = 60.0):
        self.what, self.total, self.every_s = what, total, every_s
        self.done, self.tenth = 0, 0
        self.start = self.last = time.monotonic()
        self.resume = resume  # no line before the first report: a bad checkpoint stays a one-line error

    def update(self, n: int, row: dict) -> None:
        now = time.monotonic()
        if "pretrain" in row:
            if now - self.last >= self.every_s:
                self._line(f"pre-training: {row['pretrain']} updates, demo loss {row['losses/demo']:.3g}")
            return
        self.done = int(row.get("episodes", self.done + n))  # a resumed run counts from its checkpoint
        tenth = min(10, self.done * 10 // self.total)
        if tenth > self.tenth or self.done >= self.total or now - self.last >= self.every_s:
            self.tenth = tenth
            cost = row.get("charts/p3_cost", float("nan"))
            resumed = " (resumed)" if self.resume else ""
            self._line(f"{self.done}/{self.total} episodes{resumed}, last P3 cost {cost:.4g}")

    def _line(self, text: str) -> None:
        self.last = time.monotonic()
        err.print(f"train {self.what}: {text}, {self.last - self.start:.0f} s", markup=False, highlight=False)


def _algorithm(algo: str):
    """The row of `--algo`; UsageProblem (exit 2) for a name that is not a learner."""
    if algo not in BY_NAME:
        raise UsageProblem(f"--algo '{algo}': use one of {', '.join(NAMES)}")
    return BY_NAME[algo]


def _where(**kind: bool) -> str:
    """The learners of a kind, for a flag's refusal: 'hg-maddpg and maddpg'."""
    return prose(names_where(**kind))
