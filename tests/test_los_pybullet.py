"""Cross-check the numpy cylinder line-of-sight test against pybullet ray casting.

`sitl.model.geometry.segment_hits_cylinders` / `line_of_sight` decide whether a
3-D segment passes through a solid vertical cylinder standing on z = 0. Here the
same scenes are built in a pybullet DIRECT world (one static GEOM_CYLINDER body
per risk source) and every segment is cast with `rayTestBatch`; a ray is blocked
when the returned objectUniqueId is not -1.

Bullet's cylinder is an implicit convex shape cast with a GJK-style algorithm and
a small tolerance, so rays that only graze a surface may legitimately disagree.
Those are excluded by an honest robustness margin computed here, independently
of the code under test: a segment–cylinder pair is *robust* when the segment
either misses the cylinder grown by DELTA (radius + DELTA, z in [-DELTA, h + DELTA])
or enters the cylinder shrunk by DELTA (radius - DELTA, z in [DELTA, h - DELTA]).
A segment is compared only when all its pairs are robust; the number excluded
is asserted to be a small fraction.

Segments whose ends lie inside a (grown) cylinder are not generated: Bullet does
not report consistent hits for rays that start inside a convex shape, and a
link end inside a solid is outside what the line-of-sight test models.
"""

from __future__ import annotations

import numpy as np
import pytest

p = pytest.importorskip("pybullet")
from hypothesis import HealthCheck, assume, event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from sitl.model.geometry import line_of_sight, segment_hits_cylinders  # noqa: E402

DELTA = 0.5  # m: grazing tolerance
TIGHT = 0.01  # m: a tighter one, checked too
SIDE = 2000.0  # m: scene square
N_CYL = 20
N_SEG = 2000
Z_MIN, Z_MAX = 0.5, 600.0
R_MIN, R_MAX = 30.0, 150.0
H_MIN, H_MAX = 20.0, 150.0
# pybullet refuses batches over MAX_RAY_INTERSECTION_BATCH_SIZE (16384) rays, and a
# batch of exactly 16384 silently comes back with 16383 results: stay one below.
BATCH = getattr(p, "MAX_RAY_INTERSECTION_BATCH_SIZE", 16384) - 1


# -- pybullet side ------------------------------------------------------------


@pytest.fixture(scope="module")
def bullet():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(physicsClientId=cid)


def build_scene(cid: int, centre: np.ndarray, radius: np.ndarray, height: np.ndarray) -> list[int]:
    """Replace the world with one static cylinder body per risk source; returns body ids."""
    p.resetSimulation(physicsClientId=cid)
    ids = []
    for (x, y), r, h in zip(centre, radius, height):
        shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=float(r), height=float(h), physicsClientId=cid)
        ids.append(
            p.createMultiBody(
                baseMass=0,
                baseCollisionShapeIndex=shape,
                basePosition=[float(x), float(y), float(h) / 2.0],  # centred on its position
                physicsClientId=cid,
            )
        )
    return ids


def bullet_cast(cid: int, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """objectUniqueId of the first body each ray p0→p1 meets (-1: none), (N,).

    One rayTestBatch call when N fits pybullet's batch limit, else chunks of it.
    """
    out = np.empty(len(p0), dtype=np.int64)
    for s in range(0, len(p0), BATCH):
        res = p.rayTestBatch(p0[s : s + BATCH].tolist(), p1[s : s + BATCH].tolist(), physicsClientId=cid)
        assert len(res) == len(p0[s : s + BATCH]), "pybullet dropped rays from the batch"
        out[s : s + BATCH] = [r[0] for r in res]
    return out


# -- independent reference: slab ∩ disc parameter intervals -------------------


def solid_hits(p0, p1, centre, radius, z_lo, z_hi) -> np.ndarray:
    """Does segment p0→p1 (N, 3) meet the solid {|xy - c| ≤ r, z_lo ≤ z ≤ z_hi}? → (N, Z).

    Written independently of the code under test: the segment's parameter range
    [0, 1] is clipped by the z slab and by the disc (via the closest approach of
    the horizontal projection to the axis); it meets the solid iff what is left
    is non-empty.
    """
    p0 = np.asarray(p0, float)[:, None, :]
    d = np.asarray(p1, float)[:, None, :] - p0
    lo = np.zeros(np.broadcast_shapes(p0.shape[:1] + (1,), np.shape(radius)))
    hi = np.ones_like(lo)
    # z slab
    z0, dz = p0[..., 2], d[..., 2]
    flat = dz == 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (z_lo - z0) / dz
        tb = (z_hi - z0) / dz
    in_slab = (z0 >= z_lo) & (z0 <= z_hi)
    lo = np.maximum(lo, np.where(flat, np.where(in_slab, -np.inf, np.inf), np.minimum(ta, tb)))
    hi = np.minimum(hi, np.where(flat, np.where(in_slab, np.inf, -np.inf), np.maximum(ta, tb)))
    # disc
    f = p0[..., :2] - centre
    dxy = d[..., :2]
    dd = np.sum(dxy * dxy, axis=-1)
    still = dd == 0.0
    safe = np.where(still, 1.0, dd)
    t_star = -np.sum(f * dxy, axis=-1) / safe
    closest = f + t_star[..., None] * dxy
    miss2 = radius**2 - np.sum(closest * closest, axis=-1)  # ≥ 0 where the line meets the disc
    half = np.sqrt(np.maximum(miss2, 0.0) / safe)
    in_disc = np.sum(f * f, axis=-1) <= radius**2
    lo = np.maximum(
        lo, np.where(still, np.where(in_disc, -np.inf, np.inf), np.where(miss2 >= 0, t_star - half, np.inf))
    )
    hi = np.minimum(
        hi, np.where(still, np.where(in_disc, np.inf, -np.inf), np.where(miss2 >= 0, t_star + half, -np.inf))
    )
    return lo <= hi


def robustness(p0, p1, centre, radius, height, delta=DELTA):
    """(outer, inner), each (N, Z): hits on the cylinders grown / shrunk by delta."""
    outer = solid_hits(p0, p1, centre, radius + delta, -delta, height + delta)
    inner = solid_hits(p0, p1, centre, radius - delta, delta, height - delta)
    return outer, inner


def inside_any(pt, centre, radius, height, delta=DELTA) -> np.ndarray:
    """Is each point (N, 3) inside some cylinder grown by delta? → (N,)."""
    r2 = np.sum((pt[:, None, :2] - centre) ** 2, axis=-1)
    return ((r2 <= (radius + delta) ** 2) & (pt[:, None, 2] <= height + delta)).any(axis=-1)


# -- scene and segment generation ---------------------------------------------


def make_scene(rng: np.random.Generator):
    centre = rng.uniform(0.0, SIDE, (N_CYL, 2))
    radius = rng.uniform(R_MIN, R_MAX, N_CYL)
    height = rng.uniform(H_MIN, H_MAX, N_CYL)
    return centre, radius, height


def _aimed(rng, n, centre, radius, height, surface: bool):
    """Segments drawn through a target point inside a cylinder, or near its skin."""
    k = rng.integers(0, len(radius), n)
    c, r, h = centre[k], radius[k], height[k]
    theta = rng.uniform(0.0, 2 * np.pi, n)
    if surface:
        # within ±8 m of the side wall, or of the top cap
        on_top = rng.random(n) < 0.5
        rho = np.where(on_top, r * np.sqrt(rng.random(n)), r + rng.uniform(-8, 8, n))
        zt = np.where(on_top, h + rng.uniform(-8, 8, n), rng.uniform(Z_MIN, h))
    else:
        rho = r * np.sqrt(rng.random(n))
        zt = rng.uniform(Z_MIN, h)
    target = np.concatenate([c + rho[:, None] * np.stack([np.cos(theta), np.sin(theta)], -1), zt[:, None]], axis=-1)
    start = np.concatenate([rng.uniform(0.0, SIDE, (n, 2)), rng.uniform(Z_MIN, Z_MAX, (n, 1))], -1)
    if surface:  # skim: nearly level through the target
        start[:, 2] = np.clip(zt + rng.uniform(-20, 20, n), Z_MIN, Z_MAX)
    else:  # mostly low starts, so the line really goes through the solid
        start[:, 2] = np.clip(zt + rng.exponential(60.0, n) * rng.choice([-1, 1], n), Z_MIN, Z_MAX)
    s = rng.uniform(0.1, 1.5, n)
    end = target + s[:, None] * (target - start)
    end[:, 2] = np.clip(end[:, 2], Z_MIN, Z_MAX)
    return start, end


def make_segments(rng, centre, radius, height, n=N_SEG):
    """n segments, about 40 % uniform, 45 % aimed through solids, 15 % skimming skins.

    Segments with an end inside a grown cylinder are redrawn. Returns p0, p1 (n, 3)
    and each segment's group (n,): 0 uniform, 1 aimed, 2 skimming.
    """
    got0, got1, grp = [], [], []
    have = 0
    while have < n:
        m = 2 * n
        nu, na = int(0.40 * m), int(0.45 * m)
        ns = m - nu - na
        u0 = np.concatenate([rng.uniform(0, SIDE, (nu, 2)), rng.uniform(Z_MIN, Z_MAX, (nu, 1))], -1)
        u1 = np.concatenate([rng.uniform(0, SIDE, (nu, 2)), rng.uniform(Z_MIN, Z_MAX, (nu, 1))], -1)
        a0, a1 = _aimed(rng, na, centre, radius, height, surface=False)
        s0, s1 = _aimed(rng, ns, centre, radius, height, surface=True)
        q0 = np.concatenate([u0, a0, s0])
        q1 = np.concatenate([u1, a1, s1])
        g = np.repeat([0, 1, 2], [nu, na, ns])
        keep = ~inside_any(q0, centre, radius, height) & ~inside_any(q1, centre, radius, height)
        perm = rng.permutation(int(keep.sum()))
        got0.append(q0[keep][perm])
        got1.append(q1[keep][perm])
        grp.append(g[keep][perm])
        have += int(keep.sum())
    return np.concatenate(got0)[:n], np.concatenate(got1)[:n], np.concatenate(grp)[:n]


# -- tests --------------------------------------------------------------------


def test_reference_agrees_with_known_cases():
    """Sanity of the reference itself on hand-worked segments (cylinder r 100, h 50 at 0)."""
    c, r, h = np.zeros((1, 2)), np.array([100.0]), np.array([50.0])
    p0 = np.array(
        [[-500, 0, 10], [-500, 0, 60], [0, 0, 200], [0, 150, 200], [-500, -500, 10], [-500, 0, 10], [-300, 0, 100]],
        float,
    )
    p1 = np.array(
        [[500, 0, 10], [500, 0, 60], [0, 0, 60], [0, 150, 1], [500, 500, 10], [-200, 0, 10], [300, 0, 0.5]], float
    )
    want = np.array([True, False, False, False, True, False, True])
    np.testing.assert_array_equal(solid_hits(p0, p1, c, r, 0.0, h)[:, 0], want)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_numpy_los_matches_pybullet_raycast(bullet, seed):
    rng = np.random.default_rng(20240 + seed)
    centre, radius, height = make_scene(rng)
    ids = build_scene(bullet, centre, radius, height)
    p0, p1, group = make_segments(rng, centre, radius, height)
    assert len(p0) <= BATCH  # so the scene is cast with one rayTestBatch call
    first_body = bullet_cast(bullet, p0, p1)
    bullet_blocked = first_body != -1

    pair_numpy = segment_hits_cylinders(p0, p1, centre, radius, height)  # (N, Z)
    numpy_clear = line_of_sight(p0, p1, centre, radius, height)  # (N,)
    np.testing.assert_array_equal(numpy_clear, ~pair_numpy.any(axis=-1))

    outer, inner = robustness(p0, p1, centre, radius, height)
    robust = ~(outer & ~inner).any(axis=-1)  # no pair within DELTA of grazing
    n, n_rob = len(p0), int(robust.sum())
    excluded = n - n_rob
    skim = group == 2
    excl_other = int((~robust & ~skim).sum())
    truth_blocked = inner.any(axis=-1)  # = outer.any(-1) on robust segments

    ref_pairs_ok = (pair_numpy == inner)[robust].all(axis=-1)
    agree = (~numpy_clear == bullet_blocked)[robust]
    hits = int(truth_blocked[robust].sum())
    misses = n_rob - hits
    # On agreeing hits the body pybullet reports must be one the numpy test says is hit.
    body_index = {b: i for i, b in enumerate(ids)}
    both = robust & bullet_blocked & ~numpy_clear
    same_body = np.array([pair_numpy[j, body_index[first_body[j]]] for j in np.flatnonzero(both)])

    # A much tighter margin: Bullet's cylinder is in fact exact to well below DELTA.
    o_t, i_t = robustness(p0, p1, centre, radius, height, delta=TIGHT)
    robust_t = ~(o_t & ~i_t).any(axis=-1)
    agree_t = (~numpy_clear == bullet_blocked)[robust_t]

    print(
        f"\nseed {seed}: {n} segments, excluded {excluded} ({100 * excluded / n:.2f} %) as grazing "
        f"within {DELTA} m ({excluded - excl_other} of {int(skim.sum())} skimming, {excl_other} of "
        f"{int((~skim).sum())} others); {hits} hits / {misses} misses; numpy vs pybullet agree "
        f"{int(agree.sum())}/{n_rob} ({100 * agree.mean():.3f} %); numpy vs reference per pair "
        f"{int(ref_pairs_ok.sum())}/{n_rob}; all-segment raw agreement "
        f"{100 * np.mean(~numpy_clear == bullet_blocked):.2f} %; at {TIGHT} m margin "
        f"excluded {n - int(robust_t.sum())}, agree {int(agree_t.sum())}/{int(robust_t.sum())}"
    )

    assert excluded <= 0.03 * n, f"{excluded} of {n} segments excluded as grazing"
    assert excl_other <= 0.02 * n, f"{excl_other} non-skimming segments excluded as grazing"
    assert hits >= 0.25 * n_rob and misses >= 0.25 * n_rob, (hits, misses)
    bad = np.flatnonzero(robust & (~numpy_clear != bullet_blocked))
    detail = [
        (p0[j].tolist(), p1[j].tolist(), "numpy_blocked", bool(~numpy_clear[j]), "bullet_body", int(first_body[j]))
        for j in bad[:5]
    ]
    assert ref_pairs_ok.all(), "numpy disagrees with the interval reference on robust pairs"
    assert agree.mean() >= 0.999, f"disagreements on robust segments, e.g. {detail}"
    assert agree_t.mean() >= 0.999, f"agreement at the {TIGHT} m margin {agree_t.mean()}"
    assert same_body.all(), "pybullet's first body is not one numpy reports as hit"


@st.composite
def single_case(draw):
    """One cylinder and one segment, drawn relative to it so that hits are common."""
    f = st.floats
    cx, cy = draw(f(-1000, 1000)), draw(f(-1000, 1000))
    r, h = draw(f(R_MIN, R_MAX)), draw(f(H_MIN, H_MAX))
    dist, ang = draw(f(0.0, 1500.0)), draw(f(0.0, 2 * np.pi))
    p0 = np.array([cx + dist * np.cos(ang), cy + dist * np.sin(ang), draw(f(Z_MIN, Z_MAX))])
    if draw(st.integers(0, 3)) > 0:  # mostly aimed through a point inside or near the cylinder
        rho, th = draw(f(0.0, 1.2)) * r, draw(f(0.0, 2 * np.pi))
        zt = max(draw(f(0.0, 1.3)) * h, Z_MIN)
        target = np.array([cx + rho * np.cos(th), cy + rho * np.sin(th), zt])
        if draw(st.booleans()):  # start low, near the target's height
            p0[2] = min(max(zt + draw(f(-50.0, 50.0)), Z_MIN), Z_MAX)
        # extend beyond the target, keeping the far end's z in range (so the line stays straight)
        s_max = 2.0
        if p0[2] > zt:
            s_max = min(s_max, (zt - Z_MIN) / (p0[2] - zt))
        elif p0[2] < zt:
            s_max = min(s_max, (Z_MAX - zt) / (zt - p0[2]))
        p1 = target + draw(f(0.05, 1.0)) * s_max * (target - p0)
    else:
        dist, ang = draw(f(0.0, 1500.0)), draw(f(0.0, 2 * np.pi))
        p1 = np.array([cx + dist * np.cos(ang), cy + dist * np.sin(ang), draw(f(Z_MIN, Z_MAX))])
    return np.array([[cx, cy]]), np.array([r]), np.array([h]), p0[None], p1[None]


@settings(max_examples=150, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(single_case())
def test_single_cylinder_segment_matches_pybullet(bullet, case):
    centre, radius, height, p0, p1 = case
    assume(not inside_any(p0, centre, radius, height)[0])
    assume(not inside_any(p1, centre, radius, height)[0])
    outer, inner = robustness(p0, p1, centre, radius, height)
    assume(outer[0, 0] == inner[0, 0])  # not within DELTA of grazing
    build_scene(bullet, centre, radius, height)
    bullet_blocked = bullet_cast(bullet, p0, p1)[0] != -1
    numpy_blocked = bool(segment_hits_cylinders(p0, p1, centre, radius, height)[0, 0])
    event("blocked" if numpy_blocked else "clear")
    assert numpy_blocked == bool(inner[0, 0])
    assert numpy_blocked == bullet_blocked, (p0, p1, centre, radius, height)


def test_chunked_cast_over_batch_limit(bullet):
    """More rays than one rayTestBatch takes: bullet_cast splits them and loses none."""
    rng = np.random.default_rng(7)
    centre, radius, height = make_scene(rng)
    build_scene(bullet, centre, radius, height)
    p0, p1, _ = make_segments(rng, centre, radius, height, n=BATCH + 3000)
    blocked = bullet_cast(bullet, p0, p1) != -1
    outer, inner = robustness(p0, p1, centre, radius, height)
    robust = ~(outer & ~inner).any(axis=-1)
    numpy_blocked = ~line_of_sight(p0, p1, centre, radius, height)
    assert (blocked == numpy_blocked)[robust].mean() >= 0.999
    # the tail chunk lines up with the head: recasting it alone gives the same answer
    np.testing.assert_array_equal(bullet_cast(bullet, p0[BATCH:], p1[BATCH:]) != -1, blocked[BATCH:])
