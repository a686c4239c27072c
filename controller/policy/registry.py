"""Policy names and checkpoint paths → policies (the `Policy` interface), for every command.

Names are those of `controller.policy.names`; a bad name raises `PolicyNameError` (one line;
the CLI exits 2); a bad checkpoint raises `policies.checkpoint.CheckpointError`.
"""

from __future__ import annotations

from collections.abc import Callable

from controller.decision.slot import Policy
from sitl.model.scenario import Scenario

from .baselines import make_policy
from .names import HEURISTICS, check_policy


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
