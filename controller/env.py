"""The vectorised MDP of SPEC §9: the world driven by the controller's pipeline.

Per slot: area selection (S24) → observation (S25) → policy → decoding (S26) →
the world executes the slot (§3–§6) → energy queues (S20) and rewards (S23).
The same pipeline serves evaluation, training and (through `WorldView`) the
live controller.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitl.model.scenario import Scenario
from sitl.model.world import SlotOutcome, World

from . import queues as q
from .areas import select_areas
from .baselines import SlotContext
from .observation import Decision, action_size, build_observation, decode_action, observation_size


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

    def _begin_slot(self) -> tuple[np.ndarray, np.ndarray]:
        self.view = self.world.view()
        self.areas = select_areas(self.view)
        self.obs, self.mask = build_observation(self.view, self.areas, self.queues.q)
        return self.obs, self.mask

    def context(self) -> SlotContext:
        return SlotContext(self.view, self.areas, self.obs, self.mask, self.queues.q.copy(), self.world)

    def step_action(self, action: np.ndarray) -> StepResult:
        """Step with raw actor outputs x₀ (W, U, K + 2), decoded by S26."""
        return self.step(decode_action(action, self.mask))

    def step(self, decision: Decision) -> StepResult:
        scn = self.scenario
        queue_before = self.queues.q.copy()
        outcome = self.world.step(self.areas, decision.target, decision.local_share)
        y = self.queues.update(outcome.energy_wh)
        v = scn.episode.latency_weight
        cost = q.slot_cost(v, outcome.latency, queue_before, y)
        done = self.world.done
        if done:
            self.view = self.world.view()
            self.obs, self.mask = build_observation(self.view, self.areas, self.queues.q)
        else:
            self._begin_slot()
        return StepResult(self.obs, self.mask, -cost, cost, self.queues.q.copy(), outcome, done)
