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
        """Lower and upper corners, each (B, 2)."""
        b = np.arange(self.count)
        lo = np.stack([b % self.cols, b // self.cols], axis=-1) * self.cell_size
        return lo, lo + self.cell_size

    def centres(self) -> np.ndarray:
        lo, hi = self.bounds()
        return (lo + hi) / 2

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
    d = p1 - p0
    f = p0 - centre
    a = np.einsum("...k,...k->...", d, d)
    b = 2.0 * np.einsum("...k,...k->...", f, d)
    c = np.einsum("...k,...k->...", f, f) - radius**2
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
    solid when it crosses the disc at a parameter where its height is ≤ the top;
    z is linear in t, so the lowest point of the crossing is at an end of it.
    """
    a = p0[..., None, :]
    b = p1[..., None, :]
    hit, t_in, t_out = circle_entry(a[..., :2], b[..., :2], centre, radius)
    z0, z1 = a[..., 2], b[..., 2]
    z_low = np.minimum(z0 + t_in * (z1 - z0), z0 + t_out * (z1 - z0))
    return hit & (z_low <= height) & (np.maximum(z0, z1) >= 0.0)


def line_of_sight(p0, p1, centre, radius, height) -> np.ndarray:
    """S3 geometric mode: 1 where no solid blocks p0→p1. Shapes as above → (…,)."""
    return ~segment_hits_cylinders(p0, p1, centre, radius, height).any(axis=-1)


# -- flight legs --------------------------------------------------------------


def _first_block(p0, p1, centre, radius, blocking):
    """First disc that the 2-D segment p0→p1 (…, 2) enters; (…,) index and parameter."""
    hit, t_in, _ = circle_entry(p0[..., None, :], p1[..., None, :], centre, radius)
    hit &= blocking
    t = np.where(hit, t_in, np.inf)
    first = np.argmin(t, axis=-1)
    t_first = np.take_along_axis(t, first[..., None], axis=-1)[..., 0]
    return np.isfinite(t_first), first, t_first


def plan_path(start, goal, centre, radius, blocking):
    """The leg's horizontal path from start to goal around solids taller than H (§3).

    start, goal: (N, L, 2); centre (N, 1, Z, 2), radius (N, 1, Z) already
    inflated by the clearance, blocking (N, 1, Z) the solids taller than H.
    Returns a polyline (N, L, 4, 2): straight legs repeat the start; a blocked
    leg detours once around the first solid on the side nearer the line,
    through two corners of the square that circumscribes the inflated disc.
    A path still blocked after the detour is cut just before the solid, so no
    leg ever passes through one.
    """
    hit, first, _ = _first_block(start, goal, centre, radius, blocking)
    c = np.take_along_axis(centre, first[..., None, None], axis=-2)[..., 0, :]
    r = np.take_along_axis(np.broadcast_to(radius, first.shape + radius.shape[-1:]), first[..., None], axis=-1)[..., 0]
    d = goal - start
    dn = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), _EPS)
    normal = np.stack([-dn[..., 1], dn[..., 0]], axis=-1)
    side = np.sign(np.einsum("...k,...k->...", start - c, normal))
    side = np.where(side == 0, 1.0, side)[..., None]
    half = (r * 1.05)[..., None]
    w1 = c + side * normal * half - dn * half
    w2 = c + side * normal * half + dn * half
    hit3 = hit[..., None]
    path = np.stack(
        [start, np.where(hit3, w1, start), np.where(hit3, w2, start), goal], axis=-2
    )
    # Cut any segment that still enters a blocking solid: the UAV stops there.
    for k in range(3):
        a, b = path[..., k, :], path[..., k + 1, :]
        blocked, _, t = _first_block(a, b, centre, radius, blocking)
        cut = a + np.clip(t - 1e-3, 0.0, 1.0)[..., None] * (b - a)
        stop = np.where(blocked[..., None], cut, b)
        path[..., k + 1, :] = stop
        for later in range(k + 2, 4):
            path[..., later, :] = np.where(blocked[..., None], stop, path[..., later, :])
    return path


def path_lengths(path: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each vertex of a polyline (…, P, 2) → (…, P)."""
    seg = np.linalg.norm(np.diff(path, axis=-2), axis=-1)
    return np.concatenate([np.zeros(seg.shape[:-1] + (1,)), np.cumsum(seg, axis=-1)], axis=-1)


def point_at(path: np.ndarray, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths s (…, M) along polylines (…, P, 2) with lengths cum (…, P)."""
    p = cum.shape[-1]
    k = (s[..., None] >= cum[..., None, 1:]).sum(axis=-1)  # segment index (…, M)
    k = np.minimum(k, p - 2)
    c0 = np.take_along_axis(cum, k, axis=-1)
    c1 = np.take_along_axis(cum, k + 1, axis=-1)
    frac = np.clip((s - c0) / np.maximum(c1 - c0, _EPS), 0.0, 1.0)[..., None]
    a = np.take_along_axis(path, k[..., None].repeat(2, axis=-1), axis=-2)
    b = np.take_along_axis(path, (k + 1)[..., None].repeat(2, axis=-1), axis=-2)
    return a + frac * (b - a)
