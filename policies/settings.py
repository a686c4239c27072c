"""Range checks of the learners' settings (`MADDPGConfig`, `MAPPOConfig`), run in `__post_init__`.

A config is built from user input (`train --set`, recipes, checkpoints), so every number is
checked where it enters: finite, and within the range the learner can use. A bad value raises
ValueError naming the setting (the CLI exits 2 with that line).
"""

from __future__ import annotations

import math
from dataclasses import fields


def check(config, *, positive=(), nonneg=(), unit=(), open_unit=()) -> None:
    """Every int/float field finite; `positive` > 0 (ints ≥ 1), `nonneg` ≥ 0, `unit` in [0, 1],
    `open_unit` in (0, 1]."""
    for f in fields(config):
        value = getattr(config, f.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if not math.isfinite(value):
            raise ValueError(f"{f.name} = {value}: must be a finite number")
    for names, ok, say in (
        (positive, lambda v: v > 0, "> 0"),
        (nonneg, lambda v: v >= 0, "≥ 0"),
        (unit, lambda v: 0 <= v <= 1, "in [0, 1]"),
        (open_unit, lambda v: 0 < v <= 1, "in (0, 1]"),
    ):
        for name in names:
            value = getattr(config, name)
            if not ok(value):
                say_int = "≥ 1" if say == "> 0" and isinstance(value, int) else say
                raise ValueError(f"{name} = {value}: must be {say_int}")


RENAMED = {"actor_lr": "lr_actor", "critic_lr": "lr_critic", "max_grad_norm": "grad_clip"}
"""Former names of settings → their names now. `MAPPOConfig` took `MADDPGConfig`'s names for the
settings both learners have; checkpoints written before (the shipped `mappo.pt`), recipes and
`--set` may still use the former ones."""


def current_name(name: str) -> str:
    """A setting's name now, given its name now or a former one (`RENAMED`)."""
    return RENAMED.get(name, name)


def current_names(values: dict) -> dict:
    """`values` ({setting: value}) keyed by today's names; ValueError if a former and a current
    name of one setting are both given."""
    out: dict = {}
    for key, value in values.items():
        name = current_name(key)
        if name in out:
            raise ValueError(f"{key} and {name} name one setting ({key} is its former name); give {name} alone")
        out[name] = value
    return out
