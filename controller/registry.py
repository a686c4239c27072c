"""Policy names and checkpoint paths → policies (the `Policy` interface), for every command.

A name is a heuristic of `controller.baselines` (`local`, `random`, `nearest`,
`greedy`, `oracle`), a shipped learned policy (`hg-maddpg`, `maddpg`,
`mappo`), or the path of a checkpoint file. A bad name raises
`PolicyNameError` (one line; the CLI exits 2); a bad checkpoint raises
`policies.checkpoint.CheckpointError`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import policies
from sitl.model.scenario import Scenario

from .baselines import POLICIES as HEURISTICS
from .baselines import make_policy
from .decision import Policy

LEARNED = ("hg-maddpg", "maddpg", "mappo")
NAMES = HEURISTICS + LEARNED
FLEET_POLICIES = "hg-maddpg or maddpg (their shipped actors serve every fleet) or a heuristic (greedy)"
"""What to name where a checkpoint cannot serve a scenario."""
SHIPPED = Path(policies.__file__).resolve().parent / "checkpoints"


def checkpoint_path(name: str) -> Path:
    return SHIPPED / f"{name}.pt" if name in LEARNED else Path(name)


class PolicyNameError(ValueError):
    """Neither a policy name nor a checkpoint file (or a shipped checkpoint is missing)."""


def check_policy(name: str, label: str = "policy") -> None:
    """Raise PolicyNameError, its message starting with `label 'name':`, unless `name` resolves."""
    if name in HEURISTICS:
        return
    if name in LEARNED:
        if not checkpoint_path(name).is_file():
            raise PolicyNameError(f"{label} {name!r}: no shipped checkpoint at {checkpoint_path(name)}; "
                                  f"train one with rescue-ctl train --algo {name}")
        return
    if not Path(name).exists():
        raise PolicyNameError(f"{label} {name!r}: not a policy name ({', '.join(NAMES)}) "
                              "nor a checkpoint file")


def policy_factory(name: str, scenario: Scenario, seed: int = 0) -> Callable[[int], Policy]:
    """first_world → the policy for a batch of worlds starting there.

    A heuristic is made per batch (the random policy's streams follow the world
    index); a learned policy is loaded once and shared by every batch.
    """
    check_policy(name)
    if name in HEURISTICS:
        return lambda first_world: make_policy(name, seed, first_world)
    from .learned import load_policy  # torch is imported with the first learned policy, not with the CLI

    learned = load_policy(name, scenario, seed)
    return lambda first_world: learned


def resolve_policy(name: str, scenario: Scenario, seed: int = 0, first_world: int = 0) -> Policy:
    """The policy a name or checkpoint path stands for, acting from world `first_world` on."""
    return policy_factory(name, scenario, seed)(first_world)
