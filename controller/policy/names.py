"""Policy names and checkpoint paths: what a name stands for, checked without loading anything.

A name is a heuristic of `controller.policy.baselines` (`local`, `random`, `nearest`,
`greedy`, `oracle`), a shipped learned policy (`hg-maddpg`, `maddpg`, `mappo`, whose
checkpoints lie in `policies/checkpoints/`), or the path of a checkpoint file. A bad name
raises `PolicyNameError` (one line; the CLI exits 2). The command line checks names with this
module alone: torch comes with `controller.policy.learned`, which reads the checkpoints.
"""

from __future__ import annotations

from pathlib import Path

import policies

from .algorithms import NAMES as LEARNED
from .baselines import POLICIES as HEURISTICS

NAMES = HEURISTICS + LEARNED
FLEET_POLICIES = "hg-maddpg or maddpg (their shipped actors serve every fleet) or a heuristic (greedy)"
"""What to name where a checkpoint cannot serve a scenario."""
CHECKPOINTS = Path(policies.__file__).resolve().parent / "checkpoints"


def checkpoint_path(name: str) -> Path:
    return CHECKPOINTS / f"{name}.pt" if name in LEARNED else Path(name)


class PolicyNameError(ValueError):
    """Neither a policy name nor a checkpoint file (or a shipped checkpoint is missing)."""


def check_policy(name: str, label: str = "policy") -> None:
    """Raise PolicyNameError, its message starting with `label 'name':`, unless `name` resolves."""
    if name in HEURISTICS:
        return
    if name in LEARNED:
        if not checkpoint_path(name).is_file():
            raise PolicyNameError(
                f"{label} {name!r}: no shipped checkpoint at {checkpoint_path(name)}; "
                f"train one with rescue-ctl train --algo {name}"
            )
        return
    if not Path(name).exists():
        raise PolicyNameError(f"{label} {name!r}: not a policy name ({', '.join(NAMES)}) nor a checkpoint file")
