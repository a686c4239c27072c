"""The UAVs' legs of a slot (SPEC §3, S1–S2) and the S19 detection segments along a leg.

A leg goes from the UAV's position to its goal: a point `standoff_m` short of
the target GER (inset into the subarea) when it offloads to a GER, else the
subarea centre (local processing, ς = 1, or the airship). The path detours once
around tall solids and is cut at the reach v_max·δ; the UAV flies it at the
lowest constant speed that reaches its end in the slot. With the separation
push, later UAVs stop early on their own paths so that leg ends stay D apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import geometry
from .offload import target_gers
from .view import WorldView


@dataclass
class Legs:
    """The planned legs, arrays (W, U, C) for C candidate decisions per UAV."""

    ger: np.ndarray
    """GER index of the target, −1 for the airship."""
    to_ger: np.ndarray
    """True where the target is a GER."""
    ger_xy: np.ndarray
    """(W, U, C, 2) the target GER's position (GER 0's where the target is no GER)."""
    start: np.ndarray
    """(W, U, C, 2)"""
    end: np.ndarray
    """(W, U, C, 2)"""
    path: np.ndarray
    """(W, U, C, 4, 2) horizontal polyline actually flown (cut at the reach)."""
    distance: np.ndarray
    speed: np.ndarray
    pushed: np.ndarray
    """True where the separation push stopped the UAV early."""


def plan_legs(
    view: WorldView, areas: np.ndarray, target: np.ndarray, local_share: np.ndarray, keep_separation: bool = False
) -> Legs:
    """Each decision's leg: path, length and speed (S1, §3).

    areas (W, U); target and local_share (W, U, C). keep_separation stops UAVs
    early where leg ends would come within D of each other (only meaningful
    for C = 1).
    """
    scn = view.scenario
    uav = scn.uav
    w_count, u_count = areas.shape
    wi = np.arange(w_count)[:, None, None]
    ger_idx, to_ger = target_gers(view, areas, target)
    ger_xy = view.ger_xy[wi, np.maximum(ger_idx, 0)]
    start = np.broadcast_to(view.uav_xy[:, :, None, :], target.shape + (2,))
    away = start - ger_xy
    dist = np.linalg.norm(away, axis=-1, keepdims=True)
    standoff = ger_xy + away / np.maximum(dist, 1e-9) * uav.standoff_m
    standoff = np.where(dist > uav.standoff_m, standoff, start)
    lo, hi = view.grid.bounds()
    inset = np.minimum(uav.min_separation_m / 2, view.grid.cell_size / 4)
    cell_lo, cell_hi = lo[areas][:, :, None, :] + inset, hi[areas][:, :, None, :] - inset
    # Local processing (ς = 1) and the airship send the leg to the subarea centre.
    offloads = local_share < 1.0
    goal = np.where(
        (to_ger & offloads)[..., None], np.clip(standoff, cell_lo, cell_hi), view.grid.centres()[areas][:, :, None, :]
    )

    # -- the path around tall solids, cut at the reach v_max·δ (S1) ----------------
    c = target.shape[2]
    flat = lambda a: a.reshape((w_count, u_count * c) + a.shape[3:])  # noqa: E731
    tall = view.obstacle_height > uav.altitude_m
    inflated = view.obstacle_radius + uav.obstacle_clearance_m
    path = geometry.plan_path(
        flat(start),
        flat(goal),
        view.obstacle_xy[:, None],
        inflated[:, None],
        tall[:, None],
        zone=(scn.zone.width_m, scn.zone.height_m),
    ).reshape(target.shape + (4, 2))
    cum = geometry.path_lengths(path)
    reach = uav.v_max * scn.episode.slot_s
    distance = np.minimum(cum[..., -1], reach)
    pushed = np.zeros(target.shape, dtype=bool)
    if keep_separation:
        distance, pushed = _keep_separation(path, cum, distance, uav.min_separation_m)
    end = geometry.point_at(path, cum, distance[..., None])[..., 0, :]
    path = _cut_path(path, cum, distance, end)
    speed = distance / scn.episode.slot_s  # lowest constant speed reaching the end
    return Legs(ger_idx, to_ger, ger_xy, start, end, path, distance, speed, pushed)


def segment_centres(path: np.ndarray, distance, segments: int) -> np.ndarray:
    """S19: the centres of the m equal segments of each flown leg, (…, m, 2).

    path (…, V, 2) the polyline flown, distance (…) its length (a scalar for one
    leg), segments m. The detection energy is costed at these points.
    """
    m = segments
    s = (np.arange(1, m + 1) - 0.5) / m * np.asarray(distance)[..., None]
    return geometry.point_at(path, geometry.path_lengths(path), s)


def _keep_separation(path, cum, distance, min_sep: float, samples: int = 64):
    """Keep leg ends at least D apart (§3, all pairs) by stopping later UAVs earlier.

    path (W, U, 1, 4, 2), cum (W, U, 1, 4), distance (W, U, 1). UAV u, in order,
    stops at the farthest point of its own path (sampled every 1/64 of the leg)
    that is D from the ends already fixed for UAVs 0…u−1, so the leg stays on
    its planned, solid-free path within the reach, and its energy is costed on
    the shortened leg. Goals lie D/2 inside distinct cells, so only legs that end
    en route can meet. Returns the new distances and which UAVs were stopped early;
    a UAV whose whole leg is within D of another end (an edge case) stays at its start.
    """
    distance = distance.copy()
    pushed = np.zeros(distance.shape, dtype=bool)
    w_count, u_count = distance.shape[:2]
    if u_count < 2 or min_sep <= 0:
        return distance, pushed
    ends = geometry.point_at(path, cum, distance[..., None])[..., 0, :]  # (W, U, 1, 2)
    frac = 1.0 - np.arange(samples + 1) / samples  # 1 → 0: farthest first
    for u in range(1, u_count):
        gap = np.linalg.norm(ends[:, u : u + 1, 0] - ends[:, :u, 0], axis=-1)  # (W, u)
        rows = np.nonzero((gap < min_sep).any(axis=-1))[0]
        if rows.size == 0:
            continue
        s = distance[rows, u, 0][:, None] * frac  # (R, K)
        pts = geometry.point_at(path[rows, u, 0], cum[rows, u, 0], s)  # (R, K, 2)
        clear = (np.linalg.norm(pts[:, :, None] - ends[rows, None, :u, 0], axis=-1) >= min_sep).all(axis=-1)  # (R, K)
        k = np.where(clear.any(axis=-1), np.argmax(clear, axis=-1), samples)
        distance[rows, u, 0] = s[np.arange(rows.size), k]
        ends[rows, u, 0] = pts[np.arange(rows.size), k]
        pushed[rows, u, 0] = True
    return distance, pushed


def _cut_path(path, cum, distance, end):
    """The flown part of each polyline: vertices past the reach collapse onto the end."""
    beyond = cum > distance[..., None] + 1e-6
    out = np.where(beyond[..., None], end[..., None, :], path)
    out[..., -1, :] = end
    return out
