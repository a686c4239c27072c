"""Zone geometry: the subarea grid, risk-source cylinders, segment tests and flight legs.

Risk sources are vertical cylinders standing on the ground (SPEC §1, ours). All
functions broadcast over leading batch axes; obstacle arrays carry a trailing
obstacle axis Z that lines up with the segments' batch axes by broadcasting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_EPS = 1e-9


@dataclass(frozen=True)
class Grid:
    """The subarea partition of §1: cols × rows cells, row-major from the south-west."""

    width: float
    height: float
    cols: int
    rows: int

    @property
    def count(self) -> int:
        return self.cols * self.rows

    @property
    def cell_size(self) -> np.ndarray:
        return np.array([self.width / self.cols, self.height / self.rows])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners, each (B, 2); computed once, read-only."""
        return self._layout()[:2]

    def centres(self) -> np.ndarray:
        """Cell centres (B, 2); computed once, read-only."""
        return self._layout()[2]

    def _layout(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cached = self.__dict__.get("_layout_cache")
        if cached is None:  # the decision pipeline asks for these every slot
            b = np.arange(self.count)
            lo = np.stack([b % self.cols, b // self.cols], axis=-1) * self.cell_size
            hi = lo + self.cell_size
            cached = (lo, hi, (lo + hi) / 2)
            for a in cached:
                a.flags.writeable = False
            object.__setattr__(self, "_layout_cache", cached)  # frozen dataclass: a private cache
        return cached

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """Cell index of each point (…, 2) → (…,)."""
        ij = np.floor(xy / self.cell_size).astype(np.int64)
        col = np.clip(ij[..., 0], 0, self.cols - 1)
        row = np.clip(ij[..., 1], 0, self.rows - 1)
        return row * self.cols + col


def circle_entry(p0: np.ndarray, p1: np.ndarray, centre: np.ndarray, radius: np.ndarray):
    """Where the 2-D segment p0→p1 meets a disc.

    p0, p1: (…, 1, 2) or broadcastable to centre (…, Z, 2); radius (…, Z).
    Returns (hit, t_in, t_out): hit (…, Z) bool, and the segment parameters in
    [0, 1] of the part inside the disc (undefined where not hit).
    """
    # Component-wise: einsum/norm over a trailing axis of 2 is slow at these sizes.
    dx, dy = p1[..., 0] - p0[..., 0], p1[..., 1] - p0[..., 1]
    fx, fy = p0[..., 0] - centre[..., 0], p0[..., 1] - centre[..., 1]
    a = dx * dx + dy * dy
    b = 2.0 * (fx * dx + fy * dy)
    c = fx * fx + fy * fy - radius**2
    disc = b * b - 4.0 * a * c
    sq = np.sqrt(np.maximum(disc, 0.0))
    safe_a = np.where(a > _EPS, a, 1.0)
    t0 = np.where(a > _EPS, (-b - sq) / (2.0 * safe_a), 0.0)
    t1 = np.where(a > _EPS, (-b + sq) / (2.0 * safe_a), 1.0)
    t_in = np.maximum(t0, 0.0)
    t_out = np.minimum(t1, 1.0)
    moving = (a > _EPS) & (disc > 0.0) & (t_in < t_out)
    still = (a <= _EPS) & (c < 0.0)
    return moving | still, t_in, t_out


def segment_hits_cylinders(
    p0: np.ndarray, p1: np.ndarray, centre: np.ndarray, radius: np.ndarray, height: np.ndarray
) -> np.ndarray:
    """Geometric line of sight: does the 3-D segment p0→p1 pass through a solid?

    p0, p1: (…, 3) segment ends; centre (…, Z, 2), radius (…, Z), height (…, Z)
    cylinders standing on z = 0. Returns (…, Z) bool. The segment meets the
    solid when the part of it over the disc reaches the slab 0 ≤ z ≤ top; z is
    linear in t, so that part's lowest and highest points are at its ends.
    """
    a = p0[..., None, :]
    b = p1[..., None, :]
    hit, t_in, t_out = circle_entry(a[..., :2], b[..., :2], centre, radius)
    z0, z1 = a[..., 2], b[..., 2]
    z_in, z_out = z0 + t_in * (z1 - z0), z0 + t_out * (z1 - z0)
    return hit & (np.minimum(z_in, z_out) <= height) & (np.maximum(z_in, z_out) >= 0.0)


def line_of_sight(p0, p1, centre, radius, height) -> np.ndarray:
    """S3 geometric mode: 1 where no solid blocks p0→p1. Shapes as above → (…,)."""
    return ~segment_hits_cylinders(p0, p1, centre, radius, height).any(axis=-1)


# -- flight legs --------------------------------------------------------------


def _first_block(p0, p1, centre, radius, blocking):
    """First disc that the 2-D segment p0→p1 (…, 2) enters; (…,) index and parameter."""
    hit, t_in, _ = circle_entry(p0[..., None, :], p1[..., None, :], centre, radius)
    hit &= blocking
    t = np.where(hit, t_in, np.inf)
    if t.shape[-1] == 0:  # no risk sources at all
        none = np.zeros(t.shape[:-1])
        return none.astype(bool), none.astype(np.int64), none + np.inf
    first = np.argmin(t, axis=-1)
    t_first = np.take_along_axis(t, first[..., None], axis=-1)[..., 0]
    return np.isfinite(t_first), first, t_first


def plan_path(start, goal, centre, radius, blocking, zone=None):
    """The leg's horizontal path from start to goal around solids taller than H (§3).

    start, goal: (N, L, 2); centre (N, 1, Z, 2), radius (N, 1, Z) already
    inflated by the clearance, blocking (N, 1, Z) the solids taller than H.
    Returns a polyline (N, L, 4, 2): straight legs repeat the start; a blocked
    leg detours once around the first solid on the side nearer the line,
    through two corners of the square that circumscribes the inflated disc.
    A path still blocked after the detour is cut just before the solid, so no
    leg ever passes through one. `zone` (width, height) keeps the detour
    corners inside the rescue zone.
    """
    path = np.stack([start, start, start, goal], axis=-2)
    hit, first, _ = _first_block(start, goal, centre, radius, blocking)
    if not hit.any():
        return path
    # Only the blocked legs (a few per cent) need the detour and the re-check.
    n, leg = np.nonzero(hit)
    p0, p1 = start[n, leg], goal[n, leg]
    cen, rad, blk = centre[n, 0], radius[n, 0], blocking[n, 0]  # (H, Z, …)
    k = first[n, leg]
    c, r = cen[np.arange(n.size), k], rad[np.arange(n.size), k]
    d = p1 - p0
    dn = d / np.maximum(np.sqrt((d * d).sum(axis=-1, keepdims=True)), _EPS)
    normal = np.stack([-dn[:, 1], dn[:, 0]], axis=-1)
    side = np.sign(((p0 - c) * normal).sum(axis=-1))
    side = np.where(side == 0, 1.0, side)[:, None]
    half = (r * 1.05)[:, None]
    detour = np.stack([p0, c + (side * normal - dn) * half, c + (side * normal + dn) * half, p1], axis=1)
    if zone is not None:
        detour[:, 1:3] = np.clip(detour[:, 1:3], 0.0, np.asarray(zone, dtype=float))
    # Cut any segment that still enters a blocking solid: the UAV stops there.
    for j in range(3):
        a, b = detour[:, j], detour[:, j + 1]
        blocked, _, t = _first_block(a, b, cen, rad, blk)
        stop = np.where(blocked[:, None], a + np.clip(t - 1e-3, 0.0, 1.0)[:, None] * (b - a), b)
        detour[:, j + 1] = stop
        detour[:, j + 2 :] = np.where(blocked[:, None, None], stop[:, None], detour[:, j + 2 :])
    path[n, leg] = detour
    return path


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Horizontal distance from points p to segments a→b, all (…, 2) broadcastable → (…,)."""
    ux, uy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    vx, vy = p[..., 0] - a[..., 0], p[..., 1] - a[..., 1]
    uu = ux * ux + uy * uy
    t = np.clip((vx * ux + vy * uy) / np.where(uu > _EPS, uu, 1.0), 0.0, 1.0)
    ex, ey = vx - t * ux, vy - t * uy
    return np.sqrt(ex * ex + ey * ey)


def path_lengths(path: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each vertex of a polyline (…, P, 2) → (…, P)."""
    seg = np.linalg.norm(np.diff(path, axis=-2), axis=-1)
    return np.concatenate([np.zeros(seg.shape[:-1] + (1,)), np.cumsum(seg, axis=-1)], axis=-1)


def point_at(path: np.ndarray, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths s (…, M) along polylines (…, P, 2) with lengths cum (…, P).

    Sum of the progress made along each segment: exact for a polyline, and
    free of gathers (which are slow at these sizes).
    """
    out = np.broadcast_to(path[..., None, 0, :], s.shape + (2,)).copy()
    for k in range(path.shape[-2] - 1):
        length = np.maximum(cum[..., k + 1] - cum[..., k], _EPS)[..., None]
        frac = np.clip((s - cum[..., k, None]) / length, 0.0, 1.0)[..., None]  # (…, M, 1)
        out += frac * (path[..., None, k + 1, :] - path[..., None, k, :])
    return out
