"""Hungarian area selection (SPEC §8, S24; paper Algorithm 2)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from sitl.model.view import WorldView

# Added to the cost of visited subareas when fewer unvisited ones remain than
# UAVs: larger than any achievable sum of normalised costs (≤ 5 per UAV).
_REVISIT_PENALTY = 1e6


def _minmax(term: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Min–max normalise (W, U, B) over each world's candidate columns (deviation in S24)."""
    big = np.where(candidates, term, np.inf).min(axis=(1, 2), keepdims=True)
    top = np.where(candidates, term, -np.inf).max(axis=(1, 2), keepdims=True)
    span = top - big
    return np.where(span > 0, (term - big) / np.where(span > 0, span, 1.0), 0.0)


def area_costs(view: WorldView) -> np.ndarray:
    """S24: c_{u,b} = ‖L_u − L_b‖ + D_b + C_b − e_u^rem − f_b, each term min–max normalised.

    Returns (W, U, B); visited subareas carry a penalty that keeps them last.
    """
    w, u = view.uav_xy.shape[:2]
    b = view.grid.count
    unvisited = ~view.visited
    enough = unvisited.sum(axis=1) >= u
    candidates = np.where(enough[:, None], unvisited, True)[:, None, :].repeat(u, axis=1)
    shape = (w, u, b)
    distance = np.linalg.norm(view.uav_xy[:, :, None, :] - view.grid.centres()[None, None], axis=-1)
    terms = (
        distance,
        np.broadcast_to(view.subarea_data_bits[:, None, :], shape),
        np.broadcast_to(view.subarea_intensity[:, None, :], shape),
        -np.broadcast_to(view.battery_wh[:, :, None], shape),
        -np.broadcast_to(view.subarea_mean_compute()[:, None, :], shape),
    )
    cost = sum(_minmax(t, candidates) for t in terms)
    return cost + np.where(view.visited[:, None, :], _REVISIT_PENALTY, 0.0)


def select_areas(view: WorldView) -> np.ndarray:
    """Match the U UAVs to U distinct subareas at least total cost: (W, U) subarea index.

    Rectangular assignment (U ≤ B) by scipy's linear_sum_assignment, one solve
    per world. With U·I ≥ B every subarea is visited once per episode.
    """
    cost = area_costs(view)
    areas = np.empty(cost.shape[:2], dtype=np.int64)
    for w in range(cost.shape[0]):
        rows, cols = linear_sum_assignment(cost[w])
        areas[w, rows] = cols
    return areas
