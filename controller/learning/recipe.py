"""Training recipes: `rescue-ctl train --recipe NAME|FILE` (docs/learning.md, "Recipes").

A recipe is a TOML file that names everything a training run is made of: the
algorithm, scenario, episodes, seed (and optionally worlds and demonstrations)
at the top level, and the learner's settings (fields of `MADDPGConfig` or
`MAPPOConfig`) in a `[learner]` table. The shipped ones live in
`policies/recipes/NAME.toml`; `shipped-hg-maddpg` and `shipped-maddpg` are the
runs that wrote `policies/checkpoints/{hg-maddpg,maddpg}.pt`.

Precedence on the command line: the recipe, then the options given explicitly,
then `--set KEY=VALUE`.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from controller.policy.algorithms import NAMES, check_config, config_fields
from policies.settings import current_name

RUN_KEYS = {
    "algo": str,
    "scenario": str,
    "episodes": int,
    "seed": int,
    "worlds": int,
    "demos": str,
    "demo_episodes": int,
}
"""Top-level keys of a recipe and their types (each one a `rescue-ctl train` option)."""
DESCRIPTION = "description"
"""An optional top-level string saying what the recipe is for (not used by training)."""


@dataclass(frozen=True)
class Recipe:
    """A parsed recipe: the run's options and the learner's settings."""

    source: str
    run: dict
    """Values of RUN_KEYS given by the recipe; `algo` is always there."""
    learner: dict = field(default_factory=dict)
    """Settings of the learner's config class, typed by its fields."""


def shipped() -> tuple[str, ...]:
    """Names of the recipes shipped in `policies/recipes/`."""
    folder = resources.files("policies") / "recipes"
    return tuple(sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml")))


def load(name_or_path: str) -> Recipe:
    """A shipped recipe by name, or a recipe file; ValueError with one line if it is not a good one."""
    names = shipped()
    if name_or_path in names:
        source = f"recipe '{name_or_path}'"
        text = (resources.files("policies") / "recipes" / f"{name_or_path}.toml").read_text()
    else:
        path = Path(name_or_path)
        source = f"recipe '{path}'"
        if not path.is_file():
            raise ValueError(f"{source}: no such file, and not a shipped recipe ({', '.join(names)})")
        text = path.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: not valid TOML ({exc})") from None
    return parse(data, source)


def parse(data: dict, source: str) -> Recipe:
    """Check a recipe's keys and value types; the learner settings must also build its config."""
    learner = data.get("learner", {})
    if not isinstance(learner, dict):
        raise ValueError(f"{source}: learner must be a table of settings")
    unknown = sorted(set(data) - set(RUN_KEYS) - {"learner", DESCRIPTION})
    if unknown:
        raise ValueError(
            f"{source}: unknown key {unknown[0]!r}; expected " + ", ".join([*RUN_KEYS, DESCRIPTION, "[learner]"])
        )
    if not isinstance(data.get(DESCRIPTION, ""), str):
        raise ValueError(f"{source}: description must be a string")
    run = {}
    for key, kind in RUN_KEYS.items():
        if key in data:
            run[key] = _typed(data[key], kind, f"{source}: {key}")
    if run.get("algo") not in NAMES:
        raise ValueError(f"{source}: algo must be one of {', '.join(NAMES)}, got {run.get('algo')!r}")
    for key in ("episodes", "worlds", "demo_episodes"):
        if key in run and run[key] < 1:
            raise ValueError(f"{source}: {key} = {run[key]}: must be ≥ 1")
    algo = run["algo"]
    kinds = config_fields(algo)
    settings = {}
    for key, value in learner.items():
        name = current_name(key)  # a former name reads as today's
        if name not in kinds:
            raise ValueError(
                f"{source}: learner.{key}: not a setting of {algo}; expected one of " + ", ".join(sorted(kinds))
            )
        if name in settings:
            raise ValueError(f"{source}: learner.{key}: {name} is given already (under its other name)")
        settings[name] = _typed(
            value, {"int": int, "float": float, "bool": bool, "str": str}[kinds[name]], f"{source}: learner.{key}"
        )
    try:
        check_config(algo, settings)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None
    return Recipe(source, run, settings)


def _typed(value, kind: type, where: str):
    """`value` as `kind`: TOML integers pass as floats; bools are never numbers."""
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ValueError(f"{where} = {value!r}: expected {'a' if kind is not int else 'an'} {kind.__name__}")
    return value


CLI_FROM_RECIPE = ("algo", "scenario", "episodes", "seed", "worlds", "demos", "demo_episodes", "demo_weight")
"""The `train` options a recipe fills in, in the order `apply` returns them."""


def apply(name_or_path: str | None, ctx) -> tuple[tuple, dict]:
    """`train`'s options with the recipe filled in where the command line gave none, and the
    recipe's learner settings (the base that flags and `--set` change).

    `ctx` is the command's click context: its parameter sources tell options given on the
    command line from defaults. A bad recipe raises typer.BadParameter (exit 2, one line).
    """
    params = dict(ctx.params)
    if name_or_path is None:
        return tuple(params[k] for k in CLI_FROM_RECIPE), {}
    import typer

    try:
        recipe = load(name_or_path)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--recipe") from None
    given = {k for k in params if ctx.get_parameter_source(k).name in ("COMMANDLINE", "ENVIRONMENT")}
    if "algo" in given and params["algo"] != recipe.run["algo"]:  # the settings must fit that learner
        try:
            recipe = parse({**recipe.run, "algo": params["algo"], "learner": recipe.learner}, recipe.source)
        except ValueError as exc:
            raise typer.BadParameter(f"{exc} (with --algo {params['algo']})", param_hint="--recipe") from None
    filled = {**recipe.run, "demo_weight": recipe.learner.get("demo_weight", params["demo_weight"])}
    for key, value in filled.items():
        if key not in given:
            params[key] = value
    return tuple(params[k] for k in CLI_FROM_RECIPE), dict(recipe.learner)
