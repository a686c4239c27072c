"""The learners, one row each: everything the controller asks of an algorithm by its name.

`ALGORITHMS` is the one list of learned algorithms (`rescue-ctl train --algo`, the shipped
checkpoints, the experiments' methods). A row says what kind of learner it is (off-policy
learners keep a replay of slots, so mini-batches, demonstrations and deeper critics apply to
them; a diffusion actor takes denoising steps and S37's denoising loss) and where its pieces
are: its config class, how a learner is built and acts (`controller.policy.learners`), and
which training iteration it runs (a function of `controller.learning.episodes`, looked up by
training). Callers ask the row and never branch on a name.

This module imports neither torch nor the learners: the command line checks names and flags
with it, and the config class (torch comes with it) is loaded when a setting is checked.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import cache
from importlib import import_module

from policies.settings import current_name, current_names


@dataclass(frozen=True)
class Algorithm:
    """One learner: its name, its kind, and references ("module:attribute") to its pieces."""

    name: str
    """The `--algo` value and the shipped checkpoint's name (`policies/checkpoints/NAME.pt`)."""
    label: str
    """How reports and figures call it."""
    off_policy: bool
    """Learns from a replay of slots (so `batch`, demonstrations and `critic_layers` apply);
    otherwise from whole on-policy rollouts."""
    diffusion: bool
    """Its actor is a denoising diffusion model (S34–S37: `diffusion_steps`, `bc_weight` apply)."""
    config: str
    """Its settings' dataclass."""
    make: str
    """(algorithm, scenario, seed, settings) → a fresh learner sized for the scenario."""
    act: str
    """(learner, SlotContext) → Decision, deterministic (evaluation and the live controller)."""
    episode: str
    """The function of `controller.learning.episodes` that runs one training iteration."""

    def config_class(self) -> type:
        """The settings' dataclass (imports the learner's module, and torch with it)."""
        return _load(self.config)

    def build_config(self, settings: dict | None = None):
        """The config of these settings (former names accepted): the one place a learner's
        settings are checked. ValueError (or TypeError for a name it does not have) if bad."""
        cls = self.config_class()
        values = current_names(dict(settings or {}))
        if "algo" in {f.name for f in fields(cls)}:  # one class serves several algorithms
            return cls(algo=self.name, **values)
        return cls(**values)

    def make_learner(self, scenario, seed: int, settings: dict | None = None):
        """A fresh learner for the scenario (U agents, S25 observations, S26 actions)."""
        return _load(self.make)(self, scenario, seed, dict(settings or {}))

    def decide(self, learner, ctx):
        """The learner's deterministic decision for one slot."""
        return _load(self.act)(learner, ctx)


ALGORITHMS = (
    Algorithm(
        "hg-maddpg",
        "HG-MADDPG",
        off_policy=True,
        diffusion=True,
        config="policies.maddpg:MADDPGConfig",
        make="controller.policy.learners:make_maddpg",
        act="controller.policy.learners:act_raw",
        episode="off_policy",
    ),
    Algorithm(
        "maddpg",
        "MADDPG",
        off_policy=True,
        diffusion=False,
        config="policies.maddpg:MADDPGConfig",
        make="controller.policy.learners:make_maddpg",
        act="controller.policy.learners:act_raw",
        episode="off_policy",
    ),
    Algorithm(
        "mappo",
        "MAPPO",
        off_policy=False,
        diffusion=False,
        config="policies.mappo:MAPPOConfig",
        make="controller.policy.learners:make_mappo",
        act="controller.policy.learners:act_heads",
        episode="on_policy",
    ),
)
BY_NAME = {a.name: a for a in ALGORITHMS}
NAMES = tuple(BY_NAME)
"""Names of the learned algorithms, in the table's order."""


def algorithm(name: str) -> Algorithm:
    """The row of `name`; ValueError if it is not a learned algorithm."""
    if name not in BY_NAME:
        raise ValueError(f"algo {name!r}")
    return BY_NAME[name]


def names_where(**kind: bool) -> tuple[str, ...]:
    """Names of the algorithms of a kind: names_where(off_policy=True) → ('hg-maddpg', 'maddpg')."""
    return tuple(a.name for a in ALGORITHMS if all(getattr(a, k) == v for k, v in kind.items()))


def prose(names: tuple[str, ...]) -> str:
    """('a', 'b', 'c') → 'a, b and c'."""
    return ", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else "".join(names)


def check_config(name: str, settings: dict | None = None):
    """`name`'s config of `settings`, built to check them (ranges, combinations); ValueError if bad."""
    return algorithm(name).build_config(settings)


def config_fields(name: str) -> dict[str, str]:
    """{setting: type name ('int', 'float', 'bool', 'str')} of a learner's config, less `algo`."""
    known = {
        f.name: f.type if isinstance(f.type, str) else f.type.__name__ for f in fields(algorithm(name).config_class())
    }
    known.pop("algo", None)
    return known


def parse_overrides(name: str, pairs: list[str]) -> dict:
    """`KEY=VALUE` strings → {setting: value} of the learner's config, typed by its fields
    (bool accepts true/false/1/0; a former name reads as today's). Unknown keys and unparsable
    values raise ValueError."""
    known = config_fields(name)
    out: dict = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = current_name(key.strip().replace("-", "_"))
        if not sep or key not in known:
            raise ValueError(
                f"--set {pair!r}: expected KEY=VALUE with KEY one of {name}'s settings: " + ", ".join(sorted(known))
            )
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


@cache
def _load(ref: str):
    module, _, attr = ref.partition(":")
    return getattr(import_module(module), attr)
