"""The one decision path of a slot (SPEC §8–§9): S24 → S25 → the policy → S26.

`decide(view, queue_wh, policy)` makes a slot's decision: `slot_context`
selects the areas (S24, Hungarian; over the live UAVs only when an `alive`
mask is given, the others keeping a placeholder area) and builds the
observations (S25); the policy maps that `SlotContext` to a `Decision`.
Every policy, heuristic or learned, has the one interface `Policy`:
`policy(ctx) -> Decision`. A policy whose actor emits raw outputs x₀ decodes
them with S26 (`decode`); `ActorPolicy` wraps such an actor.

Who calls what:

- evaluation and the live controller call `decide` (through `RescueEnv.decide`
  for the slot model, which builds its context with `slot_context` at the
  start of each slot because its observations are returned by reset/step);
- training uses the same two halves with the exploring actor between them:
  `RescueEnv` builds the context with `slot_context`, the learner acts on
  `ctx.obs` with exploration (its raw x₀ go to the replay), and
  `RescueEnv.step_action` decodes them with `decode` (S26) — exactly what an
  `ActorPolicy` does in one call;
- the bench decides through `decide` too, per UAV for its loop anchor.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sitl.model.view import WorldView

from .areas import select_areas
from .observation import Decision, build_observation, decode_action


@dataclass
class SlotContext:
    """What a policy may look at for one slot. `world` is privileged (oracle only)."""

    view: WorldView
    areas: np.ndarray
    """(W, U) subareas from S24."""
    obs: np.ndarray
    """(W, U, N) S25 observations."""
    mask: np.ndarray
    """(W, U, K) valid GER slots."""
    queue_wh: np.ndarray
    """(W, U) energy queues Q_u(t_i)."""
    world: object | None = None
    """The slot model's `World` (its realised channel), for the oracle; None live."""


class Policy(Protocol):
    """Every policy: heuristics, the oracle and learned policies alike."""

    def __call__(self, ctx: SlotContext) -> Decision: ...


def select_live_areas(
    view: WorldView, alive: np.ndarray | None = None, placeholder: np.ndarray | None = None
) -> np.ndarray:
    """S24 over the UAVs still answering: (W, U) areas.

    alive (U,) bool; the UAVs not alive keep their `placeholder` area (W, U),
    0 where none is given. Without a mask every UAV takes part.
    """
    if alive is None or np.all(alive):
        return select_areas(view)
    lost = ~np.asarray(alive, dtype=bool)
    areas = np.zeros(view.uav_xy.shape[:2], dtype=np.int64)
    if placeholder is not None:
        areas[:, lost] = np.asarray(placeholder)[:, lost]
    live = np.nonzero(~lost)[0]
    if live.size:
        areas[:, live] = select_areas(view.for_uavs(live))
    return areas


def slot_context(
    view: WorldView,
    queue_wh: np.ndarray,
    *,
    areas: np.ndarray | None = None,
    alive: np.ndarray | None = None,
    placeholder: np.ndarray | None = None,
    world=None,
) -> SlotContext:
    """The first half of a decision: areas by S24 (unless given), observations by S25."""
    if areas is None:
        areas = select_live_areas(view, alive, placeholder)
    obs, mask = build_observation(view, areas, queue_wh)
    return SlotContext(view, areas, obs, mask, queue_wh.copy(), world)


def decode(action: np.ndarray, mask: np.ndarray) -> Decision:
    """The second half for raw actors: S26 maps x₀ (W, U, K + 2) to (target, ς)."""
    return decode_action(action, mask)


def decide(
    view: WorldView,
    queue_wh: np.ndarray,
    policy: Policy,
    *,
    alive: np.ndarray | None = None,
    placeholder: np.ndarray | None = None,
    areas: np.ndarray | None = None,
    world=None,
) -> tuple[SlotContext, Decision]:
    """A slot's decision: S24 → S25 → the policy (→ S26 inside a raw actor's policy)."""
    ctx = slot_context(view, queue_wh, areas=areas, alive=alive, placeholder=placeholder, world=world)
    return ctx, policy(ctx)


class ActorPolicy:
    """A policy from an actor that maps observations (W, U, N) to raw outputs x₀, decoded by S26."""

    def __init__(self, act: Callable[[np.ndarray], np.ndarray]):
        self.act = act

    def __call__(self, ctx: SlotContext) -> Decision:
        return decode(self.act(ctx.obs), ctx.mask)
