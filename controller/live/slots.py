"""A live slot as data: the decision being flown (`SlotPlan`), each slot's outcome (`SlotRecord`) and
the run's summary (`LiveSummary`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mavlink_bridge.dialect import rescue as mavlink


def offload_target(share: float, target: int, k_max: int, gers: np.ndarray) -> tuple[int, int, str]:
    """One UAV's decoded action (S26) as its offload command names it: (RESCUE_TARGET kind, GER id or
    −1, "local" | "airship" | "ger<j>"). A share of 1 is local whatever the target; a candidate index
    ≥ K_max is the airship; a smaller one is the index-th GER of the UAV's cell (`gers`, that cell's
    row of the candidate table)."""
    if share >= 1.0:
        return mavlink.RESCUE_TARGET_LOCAL, -1, "local"
    if target >= k_max:
        return mavlink.RESCUE_TARGET_AIRSHIP, -1, "airship"
    ger = int(gers[target])
    return mavlink.RESCUE_TARGET_GER, ger, f"ger{ger}"


@dataclass
class SlotPlan:
    """One slot's decision as the controller flies it: made by S24 → S25 → policy → S26 over the UAVs
    still answering, its legs planned by the slot model's geometry, then carried through starting the
    legs, awaiting the offload results and accounting for them."""

    slot: int
    areas: np.ndarray
    """(1, U) subarea of each UAV."""
    target: np.ndarray
    """(1, U) candidate index of each UAV (≥ K_max: the airship)."""
    share: np.ndarray
    """(1, U) local share ς, clipped to [0, 1]."""
    names: list
    """Per UAV: "local", "airship" or "ger<j>"."""
    flying: np.ndarray
    """Indices of the UAVs that fly this slot (alive when it was decided)."""
    legs: object
    """`sitl.model.legs.plan_legs`'s plan for the flying UAVs, in the order of `flying`."""
    k_max: int


@dataclass
class SlotRecord:
    slot: int
    areas: list
    target: list
    target_name: list
    local_share: list
    latency_s: list
    success: list
    energy_wh: list
    queue_wh: list
    alive: list
    status: list = field(default_factory=list)
    """Per UAV: "completed", "late", "failed", or "none" (no task: the UAV was lost before the slot)."""
    reason: list = field(default_factory=list)
    """Per UAV: why a task failed ("uav lost", "link lost during transfer", "rejected"), else ""."""


@dataclass
class LiveSummary:
    scenario: str
    policy: str
    seed: int
    slots: list[SlotRecord]
    lost: dict
    wall_s: float
    frames: dict
    rejected: dict = field(default_factory=dict)
    """Frames dropped per link and reason (untrusted, or offload results for no task sent)."""
    sim_speed: float = math.nan
    """Simulated seconds per wall second, as the SITL's clock (time_boot_ms) ran during the episode."""
    autopilot_speed: list = field(default_factory=list)
    """Per UAV: its autopilot's clock in simulated seconds per wall second (a PX4 may run slower)."""

    @property
    def mean_latency_s(self) -> float:
        """Over the tasks that finished (completed or late): a failed task has no latency."""
        vals = [v for s in self.slots for v in s.latency_s if v is not None]
        return float(np.mean(vals)) if vals else math.nan

    def task_counts(self) -> dict:
        counts: dict[str, int] = {}
        for s in self.slots:
            for st in s.status:
                counts[st] = counts.get(st, 0) + 1
        return counts

    def to_dict(self) -> dict:
        return {
            "scenario": self.scenario,
            "policy": self.policy,
            "seed": self.seed,
            "slots": [vars(s) for s in self.slots],
            "lost": self.lost,
            "mean_latency_s": self.mean_latency_s,
            "tasks": self.task_counts(),
            "wall_s": self.wall_s,
            "sim_speed": self.sim_speed,
            "autopilot_speed": self.autopilot_speed,
            "frames": self.frames,
            "rejected": self.rejected,
        }
