"""Heuristic baselines and the per-slot oracle (SPEC §11).

Every policy maps a `SlotContext` to a `Decision` (target candidate, ς) per
world and UAV (the `Policy` interface of `controller.decision.slot`). `greedy` and `oracle` share one exact minimiser of the slot
objective S22; they differ only in the channel they assume: the mean channel
(no fading knowledge) for `greedy`, the realised draws for `oracle`.
"""

from __future__ import annotations

import numpy as np

from controller.decision import queues
from controller.decision.observation import Decision, candidate_mask
from controller.decision.slot import SlotContext
from sitl.model import latency
from sitl.model.world import ChannelDraws, evaluate_slot


def local_policy(ctx: SlotContext) -> Decision:
    """Everything on board (ς = 1); the leg goes to the subarea centre."""
    w, u = ctx.areas.shape
    return Decision(np.full((w, u), ctx.mask.shape[-1]), np.ones((w, u)))


class RandomPolicy:
    """A uniformly random valid target and a uniform ς ∈ [0, 1].

    World w draws from its own stream SeedSequence(seed, spawn_key=(first_world + w, 1)),
    so a world's decisions do not depend on how many worlds run beside it.
    """

    def __init__(self, seed: int = 0, first_world: int = 0):
        self.seed, self.first_world = seed, first_world
        self._rngs: list[np.random.Generator] = []

    def __call__(self, ctx: SlotContext) -> Decision:
        valid = candidate_mask(ctx.mask)
        w, u, c = valid.shape
        if len(self._rngs) != w:
            self._rngs = [
                np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(self.first_world + i, 1)))
                for i in range(w)
            ]
        draws = np.stack([rng.random(u * (c + 1)) for rng in self._rngs]).reshape(w, u, c + 1)
        scores = np.where(valid, draws[..., :c], -1.0)
        return Decision(np.argmax(scores, axis=-1), draws[..., c])


def nearest_policy(ctx: SlotContext) -> Decision:
    """Full offload (ς = 0) to the nearest GER of the subarea; the airship if it has none."""
    view = ctx.view
    gers, mask = view.area_gers(ctx.areas)
    w_idx = np.arange(view.num_worlds)[:, None, None]
    d = np.linalg.norm(view.ger_xy[w_idx, np.maximum(gers, 0)] - view.uav_xy[:, :, None], axis=-1)
    d = np.where(mask, d, np.inf)
    target = np.where(mask.any(axis=-1), np.argmin(d, axis=-1), mask.shape[-1])
    return Decision(target, np.zeros(ctx.areas.shape))


def greedy_policy(ctx: SlotContext) -> Decision:
    """Minimum expected S22 cost using the mean channel (no fading knowledge)."""
    return minimise_slot_cost(ctx, realised=False)


def oracle_policy(ctx: SlotContext) -> Decision:
    """The exact per-slot minimiser of S22 given the realised channel (full information)."""
    if ctx.world is None:
        raise ValueError("the oracle needs the world's realised channel")
    return minimise_slot_cost(ctx, realised=True)


# -- the exact slot minimiser ------------------------------------------------------


# An offloading decision's largest share: ς = 1 means local processing, whose
# leg goes to the subarea centre (§3), so "almost all on board but still at the
# GER" is ς = 1 − 10⁻⁹, which closes the offloading options' interval in effect.
_MAX_OFFLOAD_SHARE = 1.0 - 1e-9


def _share_points(t_local_full, t_remote_full, tau, cap: float):
    """Candidate ς ≤ cap where a piecewise-linear slot cost can be minimal, and their feasibility.

    With a fixed target and leg, T^UAV = ς·a and T^GER = (1 − ς)·b (S10–S13 are
    linear in ς), energy is linear in ς (S16–S17), so the cost is linear (sum
    mode) or convex piecewise linear with one kink at ς* = b / (a + b)
    (parallel mode). Constraint (d), T^UAV ≤ τ and T^GER ≤ τ, keeps ς in
    [1 − τ/b, τ/a] ∩ [0, cap]. A linear or convex piecewise-linear function on
    an interval attains its minimum at an end of the interval or at a kink, so
    the minimum over these five points is the exact minimum over ς.
    """
    a, b = np.broadcast_arrays(t_local_full, t_remote_full)
    with np.errstate(divide="ignore", invalid="ignore"):
        hi = np.clip(np.where(a > 0, tau / a, np.inf), 0.0, cap)
        lo = np.clip(np.where(b > 0, 1.0 - tau / b, -np.inf), 0.0, cap)
        kink = np.clip(np.where(a + b > 0, b / (a + b), 0.0), 0.0, cap)
    zeros, top = np.zeros_like(a), np.full_like(a, cap)
    pts = np.stack([zeros, top, hi, lo, kink], axis=-1)
    feasible = (pts >= lo[..., None] - 1e-12) & (pts <= hi[..., None] + 1e-12)
    # No feasible ς: the task misses its deadline anyway; minimise over [0, cap].
    feasible |= ~feasible.any(axis=-1, keepdims=True)
    return pts, feasible


def _cost_at(share, a, b, e_local, e_remote, e_fixed, queue, scn):
    """S22 per UAV at ς for the linear forms above: V·T_u + Q_u·y_u (energy in Wh)."""
    t = latency.completion_time(share * a, (1.0 - share) * b, scn.episode.latency_mode)
    e = share * e_local + (1.0 - share) * e_remote + e_fixed
    y = queues.energy_deviation(e, scn.energy_budget_wh)
    return queues.slot_cost(scn.episode.latency_weight, t, queue, y)


def _best_offload(a, b, e_local, e_remote, e_fixed, queue, scn):
    """Minimum over offloading shares ς ∈ [0, 1 − 10⁻⁹] of the slot cost: (cost, ς)."""
    pts, feasible = _share_points(a, b, scn.tasks.deadline_s, _MAX_OFFLOAD_SHARE)
    ex = lambda x: x[..., None]  # noqa: E731
    cost = _cost_at(pts, ex(a), ex(b), ex(e_local), ex(e_remote), ex(e_fixed), ex(queue), scn)
    cost = np.where(feasible, cost, np.inf)
    k = np.argmin(cost, axis=-1)[..., None]
    return np.take_along_axis(cost, k, -1)[..., 0], np.take_along_axis(pts, k, -1)[..., 0]


def minimise_slot_cost(ctx: SlotContext, realised: bool) -> Decision:
    """Exact minimiser of Σ_u (V·T_u + Q_u y_u) over targets and ς for all UAVs jointly.

    The UAVs are coupled only through the airship, whose bandwidth and compute
    are shared equally by its n_g users (different UAVs sit in different
    subareas, so GERs are never shared: constraint (c) holds by construction).
    With n users an airship task takes n times its single-user remote time and
    transmit energy. For each n = 0…U the best set of n users is the n UAVs with
    the smallest (best airship cost with n users − best cost without the
    airship); taking the best n gives the exact joint minimum. The minimum
    separation push (§3) is applied after the decision and is not modelled.
    """
    view, scn = ctx.view, ctx.view.scenario
    w, u = ctx.areas.shape
    k = ctx.mask.shape[-1]
    valid = candidate_mask(ctx.mask)  # (W, U, K + 1)
    cands = np.where(valid, np.arange(k + 1), k)
    target = np.concatenate([cands, cands], axis=-1)
    share = np.concatenate([np.zeros((w, u, k + 1)), np.ones((w, u, k + 1))], axis=-1)
    if realised:
        draws = ctx.world.realised_draws().gather(target)
    else:
        draws = ChannelDraws.mean(target.shape, scn)
    out = evaluate_slot(
        view, ctx.areas, target, share, draws, airship_users=np.ones((w, target.shape[-1]), dtype=np.int64)
    )
    full_off = slice(0, k + 1)  # ς = 0 at each candidate: its leg and link
    full_on = slice(k + 1, 2 * (k + 1))  # ς = 1: local, the leg to the subarea centre
    a = out.t_local[..., full_on]  # D C / f_u
    b1 = out.t_remote[..., full_off]  # one airship user
    e_local = out.e_comp[..., full_on] / 3600.0
    e_remote1 = out.e_tran[..., full_off] / 3600.0
    e_leg = (out.e_prop + out.e_dete)[..., full_off] / 3600.0
    e_centre = (out.e_prop + out.e_dete)[..., full_on] / 3600.0
    is_air = out.airship[..., full_off]
    q = ctx.queue_wh[:, :, None]

    # Options without the airship: offloading to a GER of the subarea, or local
    # processing (ς = 1, the same leg whatever the target: candidate K).
    c_ger, s_ger = _best_offload(a, b1, e_local, e_remote1, e_leg, q, scn)
    c_loc = _cost_at(1.0, a, b1, e_local, e_remote1, e_centre, q, scn)[..., k:]
    c_plain = np.concatenate([np.where(valid & ~is_air, c_ger, np.inf)[..., :k], c_loc], axis=-1)
    s_plain = np.concatenate([s_ger[..., :k], np.ones((w, u, 1))], axis=-1)
    best_plain = np.argmin(c_plain, axis=-1)
    n_plain = np.take_along_axis(c_plain, best_plain[..., None], -1)[..., 0]  # (W, U)

    # Airship options (selected, or a GER without compute) for n = 1…U users.
    n = np.arange(1, u + 1)[:, None, None, None]  # (U, 1, 1, 1) over (W, U, K + 1)
    c_air, s_air = _best_offload(a, n * b1, e_local, n * e_remote1, e_leg, q, scn)
    c_air = np.where(valid & is_air, c_air, np.inf)  # (n, W, U, K + 1)
    best_air = np.argmin(c_air, axis=-1)
    a_cost = np.take_along_axis(c_air, best_air[..., None], -1)[..., 0]  # (n, W, U)

    gain = a_cost - n_plain[None]  # (n, W, U)
    order = np.argsort(gain, axis=-1)
    sorted_gain = np.take_along_axis(gain, order, -1)
    take = np.arange(u)[None, None, :] < np.arange(1, u + 1)[:, None, None]  # first n of U
    total = np.where(take, sorted_gain, 0.0).sum(axis=-1)  # (n, W), excluding Σ n_plain
    total = np.concatenate([np.zeros((1, w)), total], axis=0)  # n = 0 first
    best_n = np.argmin(np.where(np.isfinite(total), total, np.inf), axis=0)  # (W,)

    rank = np.argsort(order, axis=-1)  # position of each UAV in the sorted gains
    ni = np.maximum(best_n - 1, 0)
    wi = np.arange(w)
    user = (rank[ni, wi] < best_n[:, None]) & (best_n[:, None] > 0)  # (W, U)
    air_target = best_air[ni, wi]
    air_share = np.take_along_axis(s_air[ni, wi], air_target[..., None], -1)[..., 0]
    plain_share = np.take_along_axis(s_plain, best_plain[..., None], -1)[..., 0]
    target_out = np.where(user, air_target, best_plain)
    share_out = np.where(user, air_share, plain_share)
    return Decision(cands[wi[:, None], np.arange(u)[None], target_out], share_out)


POLICIES = ("local", "random", "nearest", "greedy", "oracle")


def make_policy(name: str, seed: int = 0, first_world: int = 0):
    """A heuristic or the oracle by name (learned policies come from `policies/`).

    `first_world` is the index of the first world the policy will act in (for
    the random policy's per-world streams).
    """
    table = {
        "local": lambda: local_policy,
        "random": lambda: RandomPolicy(seed, first_world),
        "nearest": lambda: nearest_policy,
        "greedy": lambda: greedy_policy,
        "oracle": lambda: oracle_policy,
    }
    if name not in table:
        raise KeyError(name)
    return table[name]()
