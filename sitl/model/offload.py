"""The node that serves an offloaded task and the airship's shares (SPEC §5, S9, S12).

A task goes to the GER its decision names, or to the airship when the decision
names the airship or a GER without compute (f_j(t_i) ≤ 0: the fallback). The
airship's bandwidth B_w^A and compute f_g are shared equally by its n_g users,
the UAVs that offload (ς < 1) to it in the slot. Every function works on numpy
arrays of any shape and on scalars (one task at a time).
"""

from __future__ import annotations

import numpy as np

from .view import WorldView


def target_gers(view: WorldView, areas: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GER index of each decision's target (−1 for the airship) and whether it names a GER.

    areas (W, U); target (W, U, C) candidate indices (k < K the k-th GER slot of
    the subarea, K the airship). A padded GER slot is an error (S26 masks it).
    """
    k_max = view.cell_gers.shape[1]
    ger_idx = view.cell_gers[areas[..., None], np.minimum(target, k_max - 1)]
    to_ger = (target < k_max) & (ger_idx >= 0)
    if np.any((target < k_max) & (ger_idx < 0)):
        raise ValueError("a decision selects a padded GER slot (masked in S26)")
    return np.where(to_ger, ger_idx, -1), to_ger


def ger_compute(view: WorldView, ger_idx: np.ndarray) -> np.ndarray:
    """f_j(t_i) of each target GER (W, U, C), 0 where the target is no GER."""
    wi = np.arange(view.num_worlds)[:, None, None]
    return np.where(ger_idx >= 0, view.ger_available_hz[wi, np.maximum(ger_idx, 0)], 0.0)


def airship_fallback(to_ger, ger_available_hz) -> tuple[np.ndarray, np.ndarray]:
    """§5: (airship, fallback). The airship serves where the target is no GER, or a GER
    without compute (the fallback). Scalars or arrays of one shape."""
    to_ger = np.asarray(to_ger, dtype=bool)
    fallback = to_ger & (ger_available_hz <= 0.0)
    return ~to_ger | fallback, fallback


def airship_users(airship, offloads, uav_axis: int = 1) -> np.ndarray:
    """n_g: the UAVs the airship serves that offload something (ς < 1), at least 1.

    `uav_axis` is the UAV axis of the arrays: 1 for the slot model's (W, U, C),
    0 for a flat list of one slot's tasks.
    """
    return np.maximum((np.asarray(airship, dtype=bool) & np.asarray(offloads, dtype=bool)).sum(axis=uav_axis), 1)


def airship_share(airship, n_g, airship_total: float, own):
    """S9 / S12: the airship's bandwidth or compute split equally over its n_g users; `own`
    (the U2G bandwidth B_w, or the GER's f_j) where a GER serves."""
    return np.where(airship, airship_total / n_g, own)


def served_by(view: WorldView, areas: np.ndarray, target: np.ndarray):
    """The serving node of each decision, (W, U, C) arrays: (GER index, −1 for none;
    names a GER; its f_j(t_i), 0 for none; the airship serves; fallback)."""
    ger_idx, to_ger = target_gers(view, areas, target)
    f_ger = ger_compute(view, ger_idx)
    airship, fallback = airship_fallback(to_ger, f_ger)
    return ger_idx, to_ger, f_ger, airship, fallback
