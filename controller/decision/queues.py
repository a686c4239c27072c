"""Lyapunov energy queues and the per-slot objective (SPEC §7, S20–S23)."""

from __future__ import annotations

import numpy as np


def energy_deviation(energy_wh, budget_wh):
    """y(t_i) = E^tota(t_i) − Ē_u, in Wh (S20)."""
    return energy_wh - budget_wh


def queue_update(queue_wh, deviation_wh):
    """S20: Q(t_{i+1}) = max{Q(t_i) + y(t_i), 0}."""
    return np.maximum(queue_wh + deviation_wh, 0.0)


def lyapunov(queue_wh):
    """S21: L(Q) = Q² / 2."""
    return 0.5 * queue_wh**2


def slot_cost(latency_weight, latency_s, queue_wh, deviation_wh):
    """Per-UAV term of S22: V·T_u + Q_u y_u (summed over u it is the P3 objective)."""
    return latency_weight * latency_s + queue_wh * deviation_wh


def reward(latency_weight, latency_s, queue_wh, deviation_wh):
    """S23: r_u = −(V·T_u + Q_u y_u), so that larger is better."""
    return -slot_cost(latency_weight, latency_s, queue_wh, deviation_wh)


class EnergyQueues:
    """One virtual energy queue per UAV per world, (W, U), in Wh; Q(0) = 0."""

    def __init__(self, num_worlds: int, num_uavs: int, budget_wh: float):
        self.budget_wh = budget_wh
        self.q = np.zeros((num_worlds, num_uavs))

    def reset(self) -> None:
        self.q[:] = 0.0

    def update(self, energy_wh: np.ndarray) -> np.ndarray:
        """Apply S20 with this slot's energy; returns y(t_i)."""
        y = energy_deviation(energy_wh, self.budget_wh)
        self.q = queue_update(self.q, y)
        return y
