"""`sitl.scene.BulletScene`: pybullet ray casting agrees with `sitl.model` line of sight.

Worlds of the `default` preset (50 km zone, 40 risk sources, 75 GERs) are built
as pybullet scenes, and several thousand UAV links per world (tx at the UAV
altitude, rx at GER height or at the airship) are judged by both
`BulletScene.line_of_sight` and `sitl.model.geometry.line_of_sight`. Most links
are aimed through or past a solid, so both answers occur in numbers.

As in tests/test_los_pybullet.py, links that graze a surface may legitimately
differ (Bullet's convex cast has a tolerance). They are excluded by a margin
computed here independently of both implementations: a link is *robust* when,
for every solid, it either misses the solid grown by DELTA or meets the solid
shrunk by DELTA. The reference clips the segment to the solid's z slab and then
compares the clipped part's horizontal distance to the axis with the radius (the
model solves a quadratic for the disc entry instead). Every robust link must
agree, and only a small share may be excluded.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

p = pytest.importorskip("pybullet")

from sitl.model import scenario  # noqa: E402
from sitl.model.geometry import line_of_sight  # noqa: E402
from sitl.model.world import World  # noqa: E402
from sitl.scene import RAY_BATCH, BulletScene  # noqa: E402

DELTA = 0.5  # m: grazing tolerance
TIGHT = 0.01  # m: a tighter one, checked too
GROUPS = {  # links per world and group
    "uniform": 1200,  # tx anywhere, rx a random GER or the airship
    "near_ger": 1200,  # tx within a few km of the GER it sends to
    "through_solid": 1500,  # aimed down through a point inside a solid
    "behind_solid": 1200,  # tx behind a tall solid, rx the airship
    "skimming": 600,  # aimed within 3 m of a wall or a top
    "end_inside": 300,  # tx inside a tall solid
}


# -- independent reference ----------------------------------------------------


def meets_solid(p0, p1, centre, radius, z_lo, z_hi) -> np.ndarray:
    """Does p0→p1 (N, 3) meet the solid {|xy − c| ≤ r, z_lo ≤ z ≤ z_hi}? → (N, Z).

    Clip the segment to the slab z_lo ≤ z ≤ z_hi, then the clipped piece meets
    the solid iff its horizontal distance to the axis is at most r.
    """
    p0, p1 = np.asarray(p0, float)[:, None, :], np.asarray(p1, float)[:, None, :]
    z_lo = np.broadcast_to(z_lo, np.shape(radius))
    z_hi = np.broadcast_to(z_hi, np.shape(radius))
    z0, dz = p0[..., 2], p1[..., 2] - p0[..., 2]
    level = np.abs(dz) < 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (z_lo - z0) / dz, (z_hi - z0) / dz
    lo = np.where(level, 0.0, np.maximum(np.minimum(ta, tb), 0.0))
    hi = np.where(level, 1.0, np.minimum(np.maximum(ta, tb), 1.0))
    in_slab = np.where(level, (z0 >= z_lo) & (z0 <= z_hi), lo <= hi)
    d = p1[..., :2] - p0[..., :2]
    q0 = p0[..., :2] + lo[..., None] * d - centre
    q1 = p0[..., :2] + hi[..., None] * d - centre
    e = q1 - q0
    ee = np.sum(e * e, axis=-1)
    s = np.clip(-np.sum(q0 * e, axis=-1) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    closest = q0 + s[..., None] * e
    return in_slab & (np.sum(closest * closest, axis=-1) <= radius**2)


def robustness(tx, rx, centre, radius, height, delta=DELTA):
    """(outer, inner), each (N, Z): meets the solid grown / shrunk by delta."""
    outer = meets_solid(tx, rx, centre, radius + delta, -delta, height + delta)
    inner = meets_solid(tx, rx, centre, radius - delta, delta, height - delta)
    return outer, inner


def test_reference_on_hand_worked_cases():
    """Cylinder r 100, h 50 at the origin."""
    c, r, h = np.zeros((1, 2)), np.array([100.0]), np.array([50.0])
    cases = [  # p0, p1, meets
        ([-500, 0, 10], [500, 0, 10], True),  # straight through, level
        ([-500, 0, 60], [500, 0, 60], False),  # level above the top
        ([0, 0, 200], [0, 0, 60], False),  # vertical, stops above
        ([0, 0, 200], [0, 0, 49], True),  # vertical, ends inside
        ([0, 150, 200], [0, 150, 1], False),  # vertical beside the wall
        ([-500, -500, 10], [500, 500, 10], True),  # diagonal through the axis
        ([-500, 0, 10], [-200, 0, 10], False),  # stops short
        ([-300, 0, 100], [300, 0, 0.5], True),  # descends into it
        ([-300, 0, 100], [-90, 0, 60], False),  # descends, ends over it but above
        ([0, 0, 10], [500, 0, 10], True),  # starts inside
        ([-500, 99, 10], [500, 99, 10], True),  # chord 1 m inside the wall
        ([-500, 101, 10], [500, 101, 10], False),  # 1 m outside
    ]
    p0, p1, want = (np.array([x[i] for x in cases], float) for i in range(3))
    np.testing.assert_array_equal(meets_solid(p0, p1, c, r, 0.0, h)[:, 0], want.astype(bool))


# -- links --------------------------------------------------------------------


def _unit(theta):
    return np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def _inside_grown(pt, centre, radius, height, delta=DELTA):
    r2 = np.sum((pt[:, None, :2] - centre) ** 2, axis=-1)
    return ((r2 <= (radius + delta) ** 2) & (pt[:, None, 2] <= height + delta)).any(axis=-1)


def make_links(world: World, index: int, rng: np.random.Generator):
    """tx, rx (N, 3) and each link's group name (N,) for world `index`."""
    scn = world.scenario
    c, r, h = world.obstacle_xy[index], world.obstacle_radius[index], world.obstacle_height[index]
    ger = world.ger_xy[index]
    alt, g_h = scn.uav.altitude_m, scn.ger.height_m
    airship = np.asarray(scn.airship_xyz, float)
    size = np.array([scn.zone.width_m, scn.zone.height_m])
    tall = np.flatnonzero(h > alt + 2 * DELTA)

    def at(xy, z):
        return np.concatenate([xy, np.full((len(xy), 1), z)], axis=-1)

    def ger_or_airship(n):
        rx = at(ger[rng.integers(0, len(ger), n)], g_h)
        rx[rng.random(n) < 0.5] = airship
        return rx

    def around(xy, lo, hi):
        """Points at a distance U[lo, hi) from xy (n, 2) on random bearings."""
        n = len(xy)
        return xy + rng.uniform(lo, hi, n)[:, None] * _unit(rng.uniform(0, 2 * np.pi, n))

    def down_through(n, rho_of, zt_of):
        """tx at the UAV altitude, the line down to GER height through a target by a solid."""
        k = rng.integers(0, len(r), n)
        target_xy = c[k] + rho_of(r[k])[:, None] * _unit(rng.uniform(0, 2 * np.pi, n))
        zt = zt_of(h[k])
        tx_xy = around(target_xy, r[k] + 20.0, 3000.0)
        s = (alt - g_h) / (alt - zt)  # where z reaches g_h beyond the target, ≥ 1
        rx_xy = tx_xy + s[:, None] * (target_xy - tx_xy)
        return at(tx_xy, alt), at(rx_xy, g_h)

    def behind(n, lateral_of):
        """tx behind a tall solid as seen from the airship, rx the airship."""
        k = tall[rng.integers(0, len(tall), n)]
        away = c[k] - airship[:2]
        away /= np.linalg.norm(away, axis=-1, keepdims=True)
        side = np.stack([-away[:, 1], away[:, 0]], axis=-1)
        dist = r[k] + rng.uniform(2.0, 3000.0, n)
        tx_xy = c[k] + dist[:, None] * away + lateral_of(r[k])[:, None] * side
        return at(tx_xy, alt), np.broadcast_to(airship, (n, 3)).copy()

    def skimming(n):
        n1 = n // 3
        wall0, wall1 = down_through(
            n1, lambda rk: rk + rng.uniform(-3, 3, len(rk)), lambda hk: rng.uniform(g_h, np.minimum(hk, alt) - 1.0)
        )
        top0, top1 = down_through(
            n1,
            lambda rk: rk * np.sqrt(rng.random(len(rk))),
            lambda hk: np.minimum(hk + rng.uniform(-3, 3, len(hk)), alt - 1.0),
        )
        side0, side1 = behind(n - 2 * n1, lambda rk: rng.choice([-1, 1], len(rk)) * (rk + rng.uniform(-3, 3, len(rk))))
        return np.concatenate([wall0, top0, side0]), np.concatenate([wall1, top1, side1])

    def near_ger(n):
        j = rng.integers(0, len(ger), n)
        return at(around(ger[j], 50.0, 4000.0), alt), at(ger[j], g_h)

    def end_inside(n):
        k = tall[rng.integers(0, len(tall), n)]
        rho = r[k] * np.sqrt(rng.random(n))  # uniform over the disc
        return at(c[k] + rho[:, None] * _unit(rng.uniform(0, 2 * np.pi, n)), alt), ger_or_airship(n)

    draw = {
        "uniform": lambda n: (at(rng.uniform(0, 1, (n, 2)) * size, alt), ger_or_airship(n)),
        "near_ger": near_ger,
        "through_solid": lambda n: down_through(
            n, lambda rk: rk * np.sqrt(rng.random(len(rk))), lambda hk: rng.uniform(g_h, np.minimum(hk, alt) - 1.0)
        ),
        "behind_solid": lambda n: behind(n, lambda rk: rng.uniform(-1.3, 1.3, len(rk)) * rk),
        "skimming": skimming,
        "end_inside": end_inside,
    }
    tx_all, rx_all, names = [], [], []
    for name, want in GROUPS.items():
        have = 0
        while have < want:
            tx, rx = draw[name](2 * want)
            keep = ((tx[:, :2] >= 0) & (tx[:, :2] <= size) & (rx[:, :2] >= 0) & (rx[:, :2] <= size)).all(axis=-1)
            keep &= ~_inside_grown(rx, c, r, h)
            if name != "end_inside":
                keep &= ~_inside_grown(tx, c, r, h)
            tx, rx = tx[keep][: want - have], rx[keep][: want - have]
            tx_all.append(tx)
            rx_all.append(rx)
            names += [name] * len(tx)
            have += len(tx)
    return np.concatenate(tx_all), np.concatenate(rx_all), np.array(names)


# -- agreement ----------------------------------------------------------------


@pytest.mark.parametrize("seed, index", [(0, 0), (1, 1), (2, 0)])
def test_bullet_los_matches_model(seed, index):
    world = World(scenario.load("default"), num_worlds=2, seed=seed)
    c, r, h = world.obstacle_xy[index], world.obstacle_radius[index], world.obstacle_height[index]
    tx, rx, group = make_links(world, index, np.random.default_rng(100 + seed))
    with BulletScene(world, index) as scene:
        t0 = time.perf_counter()
        bullet = scene.line_of_sight(tx, rx)
        cast_s = time.perf_counter() - t0
    model = line_of_sight(tx, rx, c, r, h)

    outer, inner = robustness(tx, rx, c, r, h)
    robust = ~(outer & ~inner).any(axis=-1)
    truth_clear = ~inner.any(axis=-1)
    n, n_rob = len(tx), int(robust.sum())
    skim = group == "skimming"
    excluded, excl_other = n - n_rob, int((~robust & ~skim).sum())
    blocked = int((robust & ~truth_clear).sum())
    per_group = {
        g: (int((robust & (group == g) & ~truth_clear).sum()), int((robust & (group == g) & truth_clear).sum()))
        for g in GROUPS
    }
    excl_by_group = {g: int((~robust & (group == g)).sum()) for g in GROUPS}
    # Bullet's cylinder is in fact exact to far below DELTA: check a 1 cm margin too.
    o_t, i_t = robustness(tx, rx, c, r, h, delta=TIGHT)
    robust_t = ~(o_t & ~i_t).any(axis=-1)
    agree_t = (bullet == model)[robust_t]
    bad = np.flatnonzero(robust & (bullet != model))
    print(
        f"\nseed {seed} world {index}: {n} links, {excluded} excluded as grazing within "
        f"{DELTA} m ({excluded - excl_other} of {int(skim.sum())} skimming, {excl_other} "
        f"others); robust {n_rob}: {blocked} blocked / {n_rob - blocked} clear; "
        f"disagreements {bad.size}; raw agreement on all links "
        f"{100 * np.mean(bullet == model):.3f} %; blocked/clear per group {per_group}, "
        f"excluded per group {excl_by_group}; at {TIGHT} m margin excluded "
        f"{n - int(robust_t.sum())}, agree {int(agree_t.sum())}/{int(robust_t.sum())}; "
        f"cast {cast_s * 1e3:.0f} ms"
    )

    assert excluded <= 0.03 * n, f"{excluded} of {n} links excluded as grazing"
    assert excl_other <= 0.01 * n, f"{excl_other} links not aimed at a skin excluded"
    assert blocked >= 0.3 * n_rob and n_rob - blocked >= 0.3 * n_rob, (blocked, n_rob)
    for g in ("through_solid", "end_inside"):  # blocked by construction
        assert per_group[g][0] >= 0.97 * GROUPS[g] and per_group[g][1] == 0, (g, per_group[g])
    for g in ("behind_solid", "skimming"):  # either way
        assert min(per_group[g]) >= 0.1 * GROUPS[g], (g, per_group[g])
    for g in ("uniform", "near_ger"):  # mostly clear, as most real links are
        assert per_group[g][1] >= 0.9 * GROUPS[g], (g, per_group[g])
    np.testing.assert_array_equal(
        model[robust], truth_clear[robust], "sitl.model disagrees with the reference on robust links"
    )
    assert agree_t.mean() >= 0.999, f"agreement at the {TIGHT} m margin {agree_t.mean()}"
    assert bad.size == 0, [(tx[j].tolist(), rx[j].tolist(), group[j], bool(model[j])) for j in bad[:5]]


# -- the scene's other bodies ---------------------------------------------------


@pytest.fixture(scope="module")
def world():
    return World(scenario.load("default"), num_worlds=1, seed=0)


def test_uav_ger_airship_bodies_do_not_block(world):
    scn = world.scenario
    c, r, h = world.obstacle_xy[0], world.obstacle_radius[0], world.obstacle_height[0]
    alt, g_h = scn.uav.altitude_m, scn.ger.height_m
    airship = np.asarray(scn.airship_xyz, float)
    ger = np.concatenate([world.ger_xy[0], np.full((len(world.ger_xy[0]), 1), g_h)], axis=-1)
    # UAV 0 300 m from GER 0, on a bearing where no solid is in the way (to GER or airship).
    bearings = _unit(np.linspace(0, 2 * np.pi, 72, endpoint=False))
    cand = np.concatenate([ger[0, :2] + 300.0 * bearings, np.full((72, 1), alt)], axis=-1)
    free = ~(
        meets_solid(cand, np.broadcast_to(ger[0], cand.shape), c, r + 5, -5, h + 5).any(-1)
        | meets_solid(cand, np.broadcast_to(airship, cand.shape), c, r + 5, -5, h + 5).any(-1)
    )
    assert free.any()
    uav0 = cand[np.argmax(free)]
    uav1 = (uav0 + ger[0]) / 2  # UAV 1 straddles the UAV 0 → GER 0 link
    far = world.uav_xy[0, 2]
    with BulletScene(world) as scene:
        scene.set_uav_positions(np.array([uav0, uav1, [far[0], far[1], alt]]))
        np.testing.assert_allclose(scene.uav_positions()[:2], [uav0, uav1])
        beyond_airship = airship + [0.0, 0.0, 200.0]  # through the airship's hull
        tx = np.array([uav0, uav0, uav0, uav1])
        rx = np.array([ger[0], airship, beyond_airship, ger[0]])
        assert scene.line_of_sight(tx, rx).all()
        # The bodies are there: a ray that sees every group stops at UAV 1 and at the GER box.
        cid = scene.client
        first = p.rayTest(uav0.tolist(), ger[0].tolist(), physicsClientId=cid)[0][0]
        assert first == scene.uav_ids[1]
        down = p.rayTest((ger[0] + [0, 0, 10]).tolist(), (ger[0] - [0, 0, 0.1]).tolist(), physicsClientId=cid)[0][0]
        assert down == scene.ger_ids[0]
        assert (
            p.rayTest((airship - [0, 0, 100]).tolist(), beyond_airship.tolist(), physicsClientId=cid)[0][0]
            == scene.airship_id
        )
        # …while a risk source in the way does block, even behind UAV 1 (which a ray
        # seeing every body would stop at first).
        k = int(np.argmax(h))
        solid = np.array([c[k, 0], c[k, 1], h[k] / 2])
        start = solid + [r[k] + 200.0, 0.0, 0.0]
        end = solid - [r[k] + 200.0, 0.0, 0.0]
        scene.set_uav_positions(np.array([uav0, start - [100.0, 0, 0], [far[0], far[1], alt]]))
        first = p.rayTest(start.tolist(), end.tolist(), physicsClientId=cid)[0][0]
        assert first == scene.uav_ids[1]
        assert not scene.line_of_sight(start[None], end[None])[0]


def test_chunks_over_the_batch_limit(world):
    rng = np.random.default_rng(5)
    tx, rx, _ = make_links(world, 0, rng)
    reps = -(-(RAY_BATCH + 500) // len(tx))
    tx, rx = np.tile(tx, (reps, 1)), np.tile(rx, (reps, 1))  # > one batch of forward rays
    with BulletScene(world) as scene:
        whole = scene.line_of_sight(tx, rx)
        scene.ray_batch = 997
        np.testing.assert_array_equal(scene.line_of_sight(tx, rx), whole)
        np.testing.assert_array_equal(scene.line_of_sight(tx[-300:], rx[-300:]), whole[-300:])
        # any leading shape
        shaped = scene.line_of_sight(tx[:600].reshape(2, 300, 3), rx[:600].reshape(2, 300, 3))
        np.testing.assert_array_equal(shaped, whole[:600].reshape(2, 300))


def test_bad_input_and_lifetime(world):
    with pytest.raises(IndexError):
        BulletScene(world, index=1)
    scene = BulletScene(world)
    with pytest.raises(ValueError):
        scene.line_of_sight(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError):
        scene.line_of_sight(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError):
        scene.set_uav_positions(np.zeros((2, 3)))
    cid = scene.client
    scene.close()
    scene.close()
    assert not p.isConnected(physicsClientId=cid)
    with BulletScene(world) as other:
        assert p.isConnected(physicsClientId=other.client)
    assert not p.isConnected(physicsClientId=other.client)
