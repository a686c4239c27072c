"""The vectorised MDP of SPEC §9: the world driven by the controller's decision path.

Per slot: `decision.slot_context` (area selection S24, observation S25) →
the policy → decoding (S26, inside a raw actor's policy or `step_action`) →
the world executes the slot (§3–§6) → energy queues (S20) and rewards (S23).
The same path serves evaluation, training and (through `WorldView`) the
live controller.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from sitl.model.scenario import Scenario
from sitl.model.world import SlotOutcome, World

from . import queues as q
from .observation import Decision, action_size, observation_size
from .slot import Policy, SlotContext, decode, slot_context


@dataclass
class StepResult:
    obs: np.ndarray
    """(W, U, N) next observations (of the final state when done)."""
    mask: np.ndarray
    reward: np.ndarray
    """(W, U) S23."""
    cost: np.ndarray
    """(W, U) V·T_u + Q_u y_u, the per-UAV terms of the P3 objective S22."""
    queue_wh: np.ndarray
    """(W, U) queues after the S20 update."""
    outcome: SlotOutcome
    done: bool


class RescueEnv:
    """W worlds × U agents, all stepped in one call."""

    def __init__(self, scenario: Scenario, num_worlds: int = 1, seed: int = 0, first_world: int = 0):
        self.scenario = scenario
        self.num_worlds = num_worlds
        self.world = World(scenario, num_worlds, seed, first_world)
        self.queues = q.EnergyQueues(num_worlds, scenario.uav.count, scenario.energy_budget_wh)
        self.k_max = scenario.k_max
        self.obs_size = observation_size(self.k_max)
        self.act_size = action_size(self.k_max)
        self._begin_slot()

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """New episodes in all worlds; a seed restarts every world's stream."""
        if seed is not None:
            self.world.seed(seed)
        else:
            self.world.reset()
        self.queues.reset()
        return self._begin_slot()

    def _begin_slot(self, areas: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The context of the slot about to run (given areas: the final state's observations)."""
        self.ctx = slot_context(self.world.view(), self.queues.q, areas=areas, world=self.world)
        return self.obs, self.mask

    @property
    def view(self):
        return self.ctx.view

    @property
    def areas(self) -> np.ndarray:
        return self.ctx.areas

    @property
    def obs(self) -> np.ndarray:
        return self.ctx.obs

    @property
    def mask(self) -> np.ndarray:
        return self.ctx.mask

    def context(self) -> SlotContext:
        return replace(self.ctx, queue_wh=self.queues.q.copy())

    def decide(self, policy: Policy) -> Decision:
        """The policy's decision for the slot about to run."""
        return policy(self.context())

    def step_action(self, action: np.ndarray) -> StepResult:
        """Step with raw actor outputs x₀ (W, U, K + 2), decoded by S26."""
        return self.step(decode(action, self.mask))

    def step(self, decision: Decision) -> StepResult:
        scn = self.scenario
        queue_before = self.queues.q.copy()
        outcome = self.world.step(self.areas, decision.target, decision.local_share)
        y = self.queues.update(outcome.energy_wh)
        v = scn.episode.latency_weight
        cost = q.slot_cost(v, outcome.latency, queue_before, y)
        reward = q.reward(v, outcome.latency, queue_before, y)
        self._begin_slot(self.areas if self.world.done else None)
        return StepResult(self.obs, self.mask, reward, cost, self.queues.q.copy(), outcome, self.world.done)
