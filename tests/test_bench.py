"""The bench's per-UAV anchor does the same work as the batched step (so its ratio is fair)."""

from __future__ import annotations

import copy

import numpy as np

from controller.bench.figures import _uav_loop_runner
from controller.decision.env import RescueEnv
from sitl.model.scenario import load


def test_uav_loop_anchor_matches_the_batched_world():
    scn = load("paper-fig9")
    env = RescueEnv(scn, 1, seed=4)
    twin = copy.deepcopy(env)
    # Same random actions for both: the anchor draws (1, 1, A) per UAV in UAV order.
    rng_a, rng_b = np.random.default_rng(9), np.random.default_rng(9)
    _uav_loop_runner(env, rng_a)()
    twin.reset()
    pushed = False
    for _ in range(scn.episode.slots):
        actions = np.concatenate([rng_b.uniform(-1, 1, (1, 1, twin.act_size)) for _ in range(scn.uav.count)], axis=1)
        pushed |= bool(twin.step_action(actions).outcome.separation_pushed.any())
    assert not pushed  # the anchor skips the push; this seed never needs one
    assert env.world.done and twin.world.done
    np.testing.assert_allclose(env.world.uav_xy, twin.world.uav_xy)
    np.testing.assert_allclose(env.world.energy_used_wh, twin.world.energy_used_wh)
    np.testing.assert_allclose(env.queues.q, twin.queues.q)
    assert (env.world.visited == twin.world.visited).all()
