"""PettingZoo `ParallelEnv` of the full MDP (SPEC §9) for one world.

A thin wrapper of `RescueEnv(scenario, num_worlds=1)`: agents "uav_0" …
"uav_{U-1}"; each observes the S25 vector and acts with the continuous x₀ of
S26 (K_max GER scores, one airship score, the local share), decoded by
`RescueEnv.step_action`. Rewards are S23 per agent. An episode is the
scenario's I slots: every agent terminates together after the I-th step (no
truncation) and `agents` becomes [].

Seeding: `reset(seed=s)` restarts the world's random stream, so equal seeds
give identical episodes. `reset()` without a seed draws the next episode of
the current stream, except the first reset after construction, which starts
the stream from the constructor's `seed` (so `RescuePZEnv(seed=s).reset()`
equals `reset(seed=s)`).

Infos: after `reset`, each agent's info holds `ger_mask` (K_max,) bool,
the valid GER slots of the slot now observed (not PettingZoo's `action_mask`,
which masks the sampling of a discrete action space: this one is a Box), and
`next_area`, the subarea
assigned for it. After `step`, each agent's info describes the slot just
executed: `latency` (s), `energy_wh` (E^tota), `success` (latency ≤ τ),
`target` (k < K_max a GER slot, K_max the airship), `local_share` (ς), `area`
(subarea), `queue_wh` (Q_u(t_i) before the S20 update), `energy_deviation_wh`
(y_u = E^tota − Ē_u), `queue_next_wh` (Q_u(t_{i+1})), `cost`
(V·T_u + Q_u y_u, so reward = −cost); and, for the returned observation,
`ger_mask` and `next_area` (−1 once the episode is over).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from controller.decision.env import RescueEnv
from controller.decision.observation import GER_FEATURES, OWN_FEATURES
from sitl.model.scenario import Scenario, load


def observation_bounds(k_max: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature (low, high) of the S25 vector, finite only where provable.

    Provable from `build_observation` and the world: the UAV compute, power,
    bandwidth, task size and intensity are ratios to the top of their ranges
    (or to the largest compute), so lie in [0, 1]; the battery is clamped to
    [0, e_max] and energies are non-negative; a GER's available compute
    f_j^max·a_j with a_j ∈ [0, 1] is at most the top of its range; the validity
    flag is 0/1 (padded GER slots are all zeros). The queue is ≥ 0 and
    unbounded above. Leg ends are clipped into the zone, but the bounds here
    are kept loose: the absolute and relative positions are left unbounded.
    """
    own_lo = {
        "x": -np.inf,
        "y": -np.inf,
        "compute": 0.0,
        "tx_power": 0.0,
        "bandwidth": 0.0,
        "centre_dx": -np.inf,
        "centre_dy": -np.inf,
        "data": 0.0,
        "intensity": 0.0,
        "queue": 0.0,
        "battery": 0.0,
    }
    own_hi = {
        "x": np.inf,
        "y": np.inf,
        "compute": 1.0,
        "tx_power": 1.0,
        "bandwidth": 1.0,
        "centre_dx": np.inf,
        "centre_dy": np.inf,
        "data": 1.0,
        "intensity": 1.0,
        "queue": np.inf,
        "battery": 1.0,
    }
    ger_lo = {"dx": -np.inf, "dy": -np.inf, "compute": 0.0, "valid": 0.0}
    ger_hi = {"dx": np.inf, "dy": np.inf, "compute": 1.0, "valid": 1.0}
    low = [own_lo[f] for f in OWN_FEATURES] + [ger_lo[f] for f in GER_FEATURES] * k_max
    high = [own_hi[f] for f in OWN_FEATURES] + [ger_hi[f] for f in GER_FEATURES] * k_max
    return np.array(low, dtype=np.float32), np.array(high, dtype=np.float32)


class RescuePZEnv(ParallelEnv):
    """The MDP of SPEC §9 for one world, as a PettingZoo parallel environment."""

    metadata = {"name": "rescue_v0", "render_modes": []}

    def __init__(self, scenario: Scenario | str = "default", seed: int = 0, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} not supported (none are)")
        self.render_mode = None
        self.scenario = scenario if isinstance(scenario, Scenario) else load(scenario)
        self.base_seed = seed
        self.env = RescueEnv(self.scenario, num_worlds=1, seed=seed)
        self._first_reset = True
        self.k_max = self.env.k_max
        self.slots = self.scenario.episode.slots
        self.possible_agents = [f"uav_{u}" for u in range(self.scenario.uav.count)]
        self.agents: list[str] = []
        low, high = observation_bounds(self.k_max)
        assert low.shape == (self.env.obs_size,)
        self.observation_spaces = {a: spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents}
        self.action_spaces = {
            a: spaces.Box(-1.0, 1.0, (self.env.act_size,), dtype=np.float32) for a in self.possible_agents
        }
        u = len(self.possible_agents)
        self.state_space = spaces.Box(np.tile(low, u), np.tile(high, u), dtype=np.float32)
        self.num_steps = 0

    # -- spaces ---------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    # -- episode --------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is None and self._first_reset:
            seed = self.base_seed
        self._first_reset = False
        if seed is not None:
            for i, a in enumerate(self.possible_agents):
                self.action_spaces[a].seed(seed + i)
        self.env.reset(seed=seed)
        self.agents = self.possible_agents[:]
        self.num_steps = 0
        obs = self._observations()
        infos = {
            a: {"ger_mask": self.env.mask[0, u].copy(), "next_area": int(self.env.areas[0, u])}
            for u, a in enumerate(self.possible_agents)
        }
        return obs, infos

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("episode is over (or not started); call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for {', '.join(missing)}")
        x = np.empty((1, len(self.possible_agents), self.env.act_size))
        for u, a in enumerate(self.possible_agents):
            act = np.asarray(actions[a], dtype=float)
            if act.shape != (self.env.act_size,):
                raise ValueError(f"action of {a} has shape {act.shape}, expected ({self.env.act_size},)")
            x[0, u] = act
        queue_before = self.env.queues.q[0].copy()
        res = self.env.step_action(x)
        self.num_steps += 1
        out = res.outcome
        y = out.energy_wh[0] - self.scenario.energy_budget_wh
        obs = self._observations()
        rewards = {a: float(res.reward[0, u]) for u, a in enumerate(self.possible_agents)}
        terminations = dict.fromkeys(self.possible_agents, bool(res.done))
        truncations = dict.fromkeys(self.possible_agents, False)
        infos = {}
        for u, a in enumerate(self.possible_agents):
            infos[a] = {
                "latency": float(out.latency[0, u]),
                "energy_wh": float(out.energy_wh[0, u]),
                "success": bool(out.success[0, u]),
                "target": int(out.target[0, u]),
                "local_share": float(out.local_share[0, u]),
                "area": int(out.area[0, u]),
                "queue_wh": float(queue_before[u]),
                "energy_deviation_wh": float(y[u]),
                "queue_next_wh": float(res.queue_wh[0, u]),
                "cost": float(res.cost[0, u]),
                "ger_mask": res.mask[0, u].copy(),
                "next_area": -1 if res.done else int(self.env.areas[0, u]),
            }
        if res.done:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _observations(self) -> dict[str, np.ndarray]:
        return {a: self.env.obs[0, u].copy() for u, a in enumerate(self.possible_agents)}

    def state(self) -> np.ndarray:
        """Global state: the agents' observations concatenated in agent order."""
        return self.env.obs[0].reshape(-1).astype(np.float32, copy=True)

    def render(self) -> None:
        return None

    def close(self) -> None:
        pass


def parallel_env(scenario: Scenario | str = "default", seed: int = 0) -> RescuePZEnv:
    """PettingZoo-style constructor."""
    return RescuePZEnv(scenario, seed=seed)
