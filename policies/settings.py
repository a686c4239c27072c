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
    for names, ok, say in ((positive, lambda v: v > 0, "> 0"), (nonneg, lambda v: v >= 0, "≥ 0"),
                           (unit, lambda v: 0 <= v <= 1, "in [0, 1]"),
                           (open_unit, lambda v: 0 < v <= 1, "in (0, 1]")):
        for name in names:
            value = getattr(config, name)
            if not ok(value):
                say_int = "≥ 1" if say == "> 0" and isinstance(value, int) else say
                raise ValueError(f"{name} = {value}: must be {say_int}")
