"""Hungarian area selection (SPEC §8, S24; paper Algorithm 2)."""

from __future__ import annotations

import numpy as np

from sitl.model.view import WorldView

# Added to the cost of visited subareas when fewer unvisited ones remain than
# UAVs: larger than any achievable sum of normalised costs (≤ 5 per UAV).
_REVISIT_PENALTY = 1e6


def _minmax(term: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Min–max normalise a term over each world's candidate entries (deviation in S24).

    term and candidates broadcast to (W, U, B); a term may keep size-1 axes
    (a per-subarea or a per-UAV term), which keeps the work small.
    """
    axes = (-2, -1)
    low = np.where(candidates, term, np.inf).min(axis=axes, keepdims=True)
    top = np.where(candidates, term, -np.inf).max(axis=axes, keepdims=True)
    span = top - low
    return np.where(span > 0, (term - low) / np.where(span > 0, span, 1.0), 0.0)


def area_costs(view: WorldView) -> np.ndarray:
    """S24: c_{u,b} = ‖L_u − L_b‖ + D_b + C_b − e_u^rem − f_b, each term min–max normalised.

    Returns (W, U, B); visited subareas carry a penalty that keeps them last.
    The candidate matrix is the unvisited columns (all columns once fewer
    unvisited subareas remain than UAVs).
    """
    u = view.uav_xy.shape[1]
    unvisited = ~view.visited
    enough = unvisited.sum(axis=1) >= u
    columns = np.where(enough[:, None], unvisited, True)[:, None, :]  # (W, 1, B)
    centres = view.grid.centres()
    dx = view.uav_xy[:, :, None, 0] - centres[:, 0]
    dy = view.uav_xy[:, :, None, 1] - centres[:, 1]
    rows = np.ones((1, u, 1), dtype=bool)
    # The three per-subarea terms (D_b, C_b, −f_b) normalised in one stacked call.
    per_subarea = np.stack([view.subarea_data_bits, view.subarea_intensity, -view.subarea_mean_compute()])[
        :, :, None, :
    ]  # (3, W, 1, B)
    cost = (
        _minmax(np.sqrt(dx * dx + dy * dy), columns)
        + _minmax(per_subarea, columns[None]).sum(axis=0)
        + _minmax(-view.battery_wh[:, :, None], rows)
    )
    # Visited columns lie outside the normalisation span while enough unvisited
    # remain, so their normalised terms are unbounded: clip them to the span.
    visited = view.visited[:, None, :]
    return np.where(visited, _REVISIT_PENALTY + np.clip(cost, 0.0, 5.0), cost)


def select_areas(view: WorldView) -> np.ndarray:
    """Match the U UAVs to U distinct subareas at least total cost: (W, U) subarea index.

    Rectangular assignment (U ≤ B) by scipy's linear_sum_assignment, one solve
    per world. With U·I ≥ B every subarea is visited once per episode.
    """
    cost = area_costs(view)
    # With U ≤ B every row is assigned and row indices come back sorted, so
    # the column indices are the areas of UAVs 0…U−1 in order.
    from scipy.optimize import linear_sum_assignment  # imported on first use: the CLI starts without scipy

    return np.array([linear_sum_assignment(c)[1] for c in cost], dtype=np.int64)
