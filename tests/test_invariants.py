"""Invariants of the slot model and the pipeline, checked with hypothesis.

Queues ≥ 0; shares in [0, 1]; at most one UAV per GER per slot; every subarea
visited once per episode when U·I ≥ B; no negative energy; legs never pass
through a solid taller than H and never leave the zone; the oracle's slot cost ≤ every other policy's
on the same realised slot.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.decision.env import RescueEnv
from controller.policy.baselines import POLICIES, make_policy
from sitl.model import geometry
from sitl.model.scenario import from_dict, load

SETTINGS = settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def scenarios(draw):
    """Presets and variations: both latency and LoS modes, tight budgets so queues grow."""
    base = draw(st.sampled_from(["tiny", "default", "paper-fig9"]))
    over: dict = {"base": base, "episode": {}, "channel": {}, "uav": {}}
    over["episode"]["latency_mode"] = draw(st.sampled_from(["sum", "parallel"]))
    over["episode"]["latency_weight"] = draw(st.sampled_from([0.1, 0.5, 2.0, 10.0]))
    over["channel"]["los"] = draw(st.sampled_from(["probabilistic", "geometric"]))
    over["uav"]["energy_budget_wh"] = draw(st.sampled_from([5.0, 20.0, 40.0]))
    if draw(st.integers(0, 4)) == 0:
        over["obstacles"] = {"count": 0}  # an open zone is a valid scenario too
    return from_dict(over, "hypothesis")


def _rollout(scn, policy_name: str, seed: int, worlds: int = 4):
    env = RescueEnv(scn, worlds, seed)
    policy = make_policy(policy_name, seed)
    steps = []
    while True:
        ctx = env.context()
        decision = policy(ctx)
        steps.append((ctx, decision, env.step(decision)))
        if steps[-1][2].done:
            return env, steps


@SETTINGS
@given(
    scn=scenarios(), seed=st.integers(0, 2**31 - 1), policy=st.sampled_from(["random", "nearest", "greedy", "oracle"])
)
def test_slot_invariants(scn, seed, policy):
    env, steps = _rollout(scn, policy, seed)
    u, b, i = scn.uav.count, scn.subareas.count, scn.episode.slots
    visits = np.zeros((env.num_worlds, b), dtype=int)
    for ctx, decision, r in steps:
        o = r.outcome
        assert (r.queue_wh >= 0).all()
        assert ((o.local_share >= 0) & (o.local_share <= 1)).all()
        for term in (o.e_tran, o.e_comp, o.e_prop, o.e_dete):
            assert (term >= 0).all()
        # One UAV per GER per slot (constraint c).
        for w in range(env.num_worlds):
            served = o.ger[w][o.ger[w] >= 0]
            assert served.size == np.unique(served).size
            # A served GER belongs to the UAV's own subarea.
            for uav, g in enumerate(o.ger[w]):
                if g >= 0:
                    assert g in ctx.view.cell_gers[o.area[w, uav]]
        # Distinct subareas per slot.
        assert all(np.unique(row).size == u for row in o.area)
        np.add.at(visits, (np.arange(env.num_worlds)[:, None], o.area), 1)
        # Legs never enter a solid taller than H, and stay within reach.
        tall = ctx.view.obstacle_height > scn.uav.altitude_m
        for k in range(o.path.shape[-2] - 1):
            hit, _, _ = geometry.circle_entry(
                o.path[:, :, None, k],
                o.path[:, :, None, k + 1],
                ctx.view.obstacle_xy[:, None],
                ctx.view.obstacle_radius[:, None],
            )
            assert not (hit & tall[:, None]).any()
        assert (o.distance <= scn.uav.v_max * scn.episode.slot_s + 1e-6).all()
        # Every leg stays inside the rescue zone.
        assert (o.path >= 0).all()
        assert (o.path <= [scn.zone.width_m, scn.zone.height_m]).all()
        # Minimum separation between all pairs at the leg ends.
        gap = np.linalg.norm(o.end_xy[:, :, None] - o.end_xy[:, None], axis=-1)
        off_diag = ~np.eye(u, dtype=bool)
        assert (gap[:, off_diag] >= scn.uav.min_separation_m * 0.999).all()
    if u * i >= b:
        assert (visits >= 1).all()
        if u * i == b:
            assert (visits == 1).all()


@SETTINGS
@given(scn=scenarios(), seed=st.integers(0, 2**31 - 1), warmup=st.integers(0, 2))
def test_oracle_is_a_lower_bound_on_the_realised_slot(scn, seed, warmup):
    """From one state and one realised channel, no policy beats the oracle's slot cost."""
    warmup = min(warmup, scn.episode.slots - 1)
    env = RescueEnv(scn, 4, seed)
    rand = make_policy("random", seed)
    for _ in range(warmup):  # reach a state with non-zero queues
        env.step(rand(env.context()))
    results = {}
    for name in POLICIES:
        trial = copy.deepcopy(env)
        r = trial.step(make_policy(name, seed + 1)(trial.context()))
        results[name] = (r.cost.sum(axis=1), r.outcome.separation_pushed.any(axis=1))
    oracle_cost, oracle_pushed = results["oracle"]
    for name, (cost, pushed) in results.items():
        keep = ~(pushed | oracle_pushed)  # the oracle does not model the separation push
        slack = 1e-9 * np.maximum(1.0, np.abs(cost))
        assert (oracle_cost[keep] <= cost[keep] + slack[keep]).all(), name


def test_every_subarea_once_with_the_default_preset():
    """U·I = B = 15: each of the 15 subareas is visited exactly once in every episode."""
    scn = load("default")
    env, steps = _rollout(scn, "greedy", seed=3, worlds=16)
    visits = np.zeros((16, scn.subareas.count), dtype=int)
    for _, _, r in steps:
        np.add.at(visits, (np.arange(16)[:, None], r.outcome.area), 1)
    assert (visits == 1).all()


def test_separation_stops_the_later_uav_on_its_own_path():
    """Two legs ending at the same point: UAV 1 stops D short of UAV 0's end, on its path."""
    from sitl.model.legs import _keep_separation

    # UAV 0: (0,0) → (1000,0); UAV 1: (1000,-1000) → (1000,0), both 1000 m long.
    path = np.array(
        [[[[0, 0], [0, 0], [0, 0], [1000, 0]]], [[[1000, -1000], [1000, -1000], [1000, -1000], [1000, 0]]]], float
    )[None]
    cum = geometry.path_lengths(path)
    distance = np.full((1, 2, 1), 1000.0)
    new, pushed = _keep_separation(path, cum, distance, 100.0, samples=1000)
    assert new[0, 0, 0] == 1000.0 and not pushed[0, 0, 0]
    assert pushed[0, 1, 0]
    # The farthest sample of UAV 1's path at least 100 m from (1000, 0): 900 m along it.
    assert new[0, 1, 0] == pytest.approx(900.0)
    end = geometry.point_at(path, cum, new[..., None])[0, :, 0, 0]
    assert np.linalg.norm(end[1] - end[0]) >= 100.0


def test_a_stopped_uav_is_costed_on_its_shorter_leg():
    """Two legs that run out of reach at the same point (the first northbound from the south
    edge, the second southbound from the north): with the separation rule the second UAV
    stops ≥ D short, flies less and is charged less propulsion energy."""
    from sitl.model.world import ChannelDraws, evaluate_slot

    scn = from_dict(
        {"base": "tiny", "uav": {"start_xy": [[25000.0, 100.0], [25050.0, 36100.0]]}, "obstacles": {"count": 0}}, "test"
    )
    view = RescueEnv(scn, 1, seed=0).world.view()
    areas = np.array([[4, 1]])  # centres (25000, 37500) and (25000, 12500): both out of reach
    target = np.full((1, 2, 1), scn.k_max)  # the airship: legs go to the cell centres
    share = np.ones((1, 2, 1))
    draws = ChannelDraws.mean((1, 2, 1), scn)
    free = evaluate_slot(view, areas, target, share, draws, keep_separation=False)
    kept = evaluate_slot(view, areas, target, share, draws, keep_separation=True)
    gap = lambda o: np.linalg.norm(o.end_xy[0, 0, 0] - o.end_xy[0, 1, 0])  # noqa: E731
    assert gap(free) < scn.uav.min_separation_m  # the situation the rule exists for
    assert kept.separation_pushed[0, 1, 0] and not kept.separation_pushed[0, 0, 0]
    assert gap(kept) >= scn.uav.min_separation_m
    assert kept.distance[0, 1, 0] < free.distance[0, 1, 0]
    assert kept.e_prop[0, 1, 0] < free.e_prop[0, 1, 0]
    on_leg = geometry.segment_distance(kept.end_xy[0, 1, 0], np.array([25050.0, 36100.0]), np.array([25000.0, 12500.0]))
    assert on_leg < 1e-6  # stopped on its own leg, not pushed sideways


def test_planned_legs_are_the_legs_the_slot_model_flies():
    """`plan_legs` (the live controller's legs) gives the path and speed `evaluate_slot` executes."""
    from sitl.model.legs import plan_legs
    from sitl.model.world import ChannelDraws, evaluate_slot

    scn = load("default")
    env = RescueEnv(scn, 3, seed=2)
    d = make_policy("random", 2)(env.context())
    target, share = d.target[..., None], np.clip(d.local_share, 0, 1)[..., None]
    legs = plan_legs(env.view, env.areas, target, share, keep_separation=True)
    out = evaluate_slot(env.view, env.areas, target, share, ChannelDraws.mean(target.shape, scn), keep_separation=True)
    assert (legs.path == out.path).all() and (legs.speed == out.speed).all()
    assert (legs.pushed == out.separation_pushed).all()


def test_segment_centres_of_one_leg_and_of_a_batch():
    """S19: m = 4 segments of a 100 m leg (0,0) → (60,0) → (60,40) have centres at 12.5, 37.5,
    62.5 and 87.5 m along it: (12.5, 0), (37.5, 0), (60, 2.5), (60, 27.5)."""
    from sitl.model.legs import segment_centres

    leg = np.array([[0.0, 0.0], [60.0, 0.0], [60.0, 40.0]])
    want = np.array([[12.5, 0.0], [37.5, 0.0], [60.0, 2.5], [60.0, 27.5]])
    np.testing.assert_allclose(segment_centres(leg, 100.0, 4), want)
    batch = segment_centres(np.stack([leg, leg]), np.array([100.0, 50.0]), 4)
    assert batch.shape == (2, 4, 2)
    np.testing.assert_array_equal(batch[0], segment_centres(leg, 100.0, 4))
    np.testing.assert_allclose(batch[1], [[6.25, 0.0], [18.75, 0.0], [31.25, 0.0], [43.75, 0.0]])


def test_airship_rule_per_task_equals_the_batched_rule():
    """§5: the airship serves its own tasks and those for a GER without compute; its bandwidth and
    compute split over n_g, the served UAVs that offload. One task at a time gives the same."""
    from sitl.model.offload import airship_fallback, airship_share, airship_users

    to_ger = np.array([True, True, False, False])
    f_ger = np.array([5e9, 0.0, 0.0, 0.0])
    share = np.array([0.2, 0.5, 0.0, 1.0])  # the last runs on board: not an airship user
    airship, fallback = airship_fallback(to_ger, f_ger)
    assert airship.tolist() == [False, True, True, True] and fallback.tolist() == [False, True, False, False]
    n_g = airship_users(airship, share < 1.0, uav_axis=0)
    assert n_g == 2
    assert airship_share(airship, n_g, 8e6, 1e6).tolist() == [1e6, 4e6, 4e6, 4e6]
    for k in range(4):
        a, f = airship_fallback(bool(to_ger[k]), float(f_ger[k]))
        assert (bool(a), bool(f)) == (airship[k], fallback[k])
        assert float(airship_share(bool(a), int(n_g), 8e6, 1e6)) == [1e6, 4e6, 4e6, 4e6][k]
    assert airship_users(np.zeros(3, bool), np.ones(3, bool), uav_axis=0) == 1  # n_g ≥ 1


def test_a_lost_uav_keeps_its_area_and_the_others_are_matched_without_it():
    """The decision path with an alive mask: S24 over the live UAVs, a placeholder for the lost one."""
    from controller.decision.areas import select_areas
    from controller.decision.slot import decide

    scn = load("default")
    env = RescueEnv(scn, 1, seed=3)
    alive = np.array([True, False, True])  # the default scenario flies 3 UAVs
    placeholder = np.full((1, scn.uav.count), 7)
    ctx, d = decide(env.view, env.queues.q, make_policy("greedy"), alive=alive, placeholder=placeholder)
    live = np.nonzero(alive)[0]
    assert (ctx.areas[0, ~alive] == 7).all()
    assert (ctx.areas[:, live] == select_areas(env.view.for_uavs(live))).all()
    assert d.target.shape == (1, scn.uav.count)
    full, _ = decide(env.view, env.queues.q, make_policy("greedy"))
    assert (full.areas == env.areas).all() and (full.obs == env.obs).all()
