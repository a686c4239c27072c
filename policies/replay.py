"""Proportional prioritised experience replay by |TD error| (Schaul et al. 2016; paper §V-C3).

One row per joint transition of all U agents: P(i) = p_i^α / Σ p^α with
p_i = |δ_i| + ε (δ_i the agents' mean TD error), importance weights
w_i = (N·P(i))^−β / max w, β annealed toward 1.
"""

from __future__ import annotations

import numpy as np
import torch


class PrioritizedReplay:
    def __init__(
        self, capacity: int, shapes: dict[str, tuple[int, ...]], alpha: float = 0.6, eps: float = 1e-3, seed: int = 0
    ):
        self.capacity, self.alpha, self.eps = capacity, alpha, eps
        self.data = {k: np.zeros((capacity,) + s, dtype=np.float32) for k, s in shapes.items()}
        self.priority = np.zeros(capacity, dtype=np.float64)
        self.size = 0
        self.cursor = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, **batch: np.ndarray) -> None:
        """Store n transitions (each field (n, …)) at the maximum priority seen so far."""
        n = len(next(iter(batch.values())))
        idx = (self.cursor + np.arange(n)) % self.capacity
        for k, v in batch.items():
            self.data[k][idx] = v
        top = self.priority[: self.size].max() if self.size else 1.0
        self.priority[idx] = top
        self.cursor = (self.cursor + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch: int, beta: float) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
        """Indices, the fields, and normalised importance weights of `batch` draws."""
        p = self.priority[: self.size] ** self.alpha
        prob = p / p.sum()
        idx = self.rng.choice(self.size, size=batch, p=prob)
        weight = (self.size * prob[idx]) ** (-beta)
        weight /= weight.max()
        return idx, {k: v[idx] for k, v in self.data.items()}, weight.astype(np.float32)

    def update(self, idx: np.ndarray, td_error: np.ndarray) -> None:
        self.priority[idx] = np.abs(td_error) + self.eps

    def state_dict(self) -> dict:
        """Tensors and plain values only, so checkpoints load with weights_only=True."""
        return {
            "data": {k: torch.from_numpy(v[: self.size].copy()) for k, v in self.data.items()},
            "priority": torch.from_numpy(self.priority[: self.size].copy()),
            "cursor": self.cursor,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        n = len(state["priority"])
        for k, v in state["data"].items():
            self.data[k][:n] = v.numpy()
        self.priority[:n] = state["priority"].numpy()
        self.size, self.cursor = n, int(state["cursor"])
        self.rng.bit_generator.state = state["rng"]
