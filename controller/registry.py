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

from sitl.model.scenario import Scenario

from .baselines import POLICIES as HEURISTICS
from .baselines import make_policy
from .decision import Policy
from .learned import LEARNED, checkpoint_path, load_policy

NAMES = HEURISTICS + LEARNED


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
    learned = load_policy(name, scenario, seed)
    return lambda first_world: learned


def resolve_policy(name: str, scenario: Scenario, seed: int = 0, first_world: int = 0) -> Policy:
    """The policy a name or checkpoint path stands for, acting from world `first_world` on."""
    return policy_factory(name, scenario, seed)(first_world)
