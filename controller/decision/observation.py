"""The MDP's observation (S25) and action decoding (S26), SPEC §9."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitl.model.geometry import Grid
from sitl.model.scenario import Scenario
from sitl.model.view import WorldView

# Fixed observation layout: 11 own features, then 4 per GER slot of the subarea.
OWN_FEATURES = (
    "x",
    "y",
    "compute",
    "tx_power",
    "bandwidth",
    "centre_dx",
    "centre_dy",
    "data",
    "intensity",
    "queue",
    "battery",
)
GER_FEATURES = ("dx", "dy", "compute", "valid")


def observation_size(k_max: int) -> int:
    return len(OWN_FEATURES) + len(GER_FEATURES) * k_max


def candidate_layout() -> tuple[int, int, int]:
    """(own features, features per GER slot, index of the validity flag among them)."""
    return len(OWN_FEATURES), len(GER_FEATURES), GER_FEATURES.index("valid")


def action_size(k_max: int) -> int:
    """S26: K_max GER scores, one airship score, the local share."""
    return k_max + 2


def build_observation(view: WorldView, areas: np.ndarray, queue_wh: np.ndarray):
    """S25 with the documented extension: returns (obs (W, U, N) float32, mask (W, U, K)).

    Every feature is scaled to about [−1, 1]: positions by the zone size, relative
    positions by the cell size, compute by the largest GER compute, task size and
    intensity by their range tops, the queue by the per-slot budget Ē_u.
    """
    scn = view.scenario
    w_idx = np.arange(view.num_worlds)[:, None]
    size = np.array([scn.zone.width_m, scn.zone.height_m])
    cell = view.grid.cell_size
    f_ref = max(scn.ger.compute_hz[1], scn.uav.compute_hz)
    xy = view.uav_xy
    centre_rel = (view.grid.centres()[areas] - xy) / cell
    gers, mask = view.area_gers(areas)
    g = np.maximum(gers, 0)
    rel = (view.ger_xy[w_idx[..., None], g] - xy[:, :, None, :]) / cell
    f = view.ger_available_hz[w_idx[..., None], g] / f_ref
    u = xy.shape[1]
    own = [
        xy[..., 0] / size[0] * 2 - 1,
        xy[..., 1] / size[1] * 2 - 1,
        np.full(xy.shape[:2], scn.uav.compute_hz / f_ref),
        view.uav_tx_power_w / scn.uav.tx_power_w[1],
        view.uav_bandwidth_hz / scn.uav.bandwidth_hz[1],
        centre_rel[..., 0],
        centre_rel[..., 1],
        view.subarea_data_bits[w_idx, areas] / (scn.tasks.data_bytes[1] * 8),
        view.subarea_intensity[w_idx, areas] / scn.tasks.intensity_cycles_per_bit[1],
        np.broadcast_to(queue_wh / scn.energy_budget_wh, xy.shape[:2]),
        view.battery_wh / scn.uav.battery_wh,
    ]
    per_ger = np.stack([rel[..., 0], rel[..., 1], f, mask.astype(float)], axis=-1) * mask[..., None]
    obs = np.concatenate([np.stack(own, axis=-1), per_ger.reshape(per_ger.shape[:2] + (-1,))], axis=-1)
    assert obs.shape[1] == u
    return obs.astype(np.float32), mask


def _scales(scn: Scenario) -> dict[str, np.ndarray | float]:
    """The divisors `build_observation` uses, by feature group."""
    cols, rows = scn.grid
    return {
        "cell": Grid(scn.zone.width_m, scn.zone.height_m, cols, rows).cell_size,
        "compute": max(scn.ger.compute_hz[1], scn.uav.compute_hz),
        "tx_power": scn.uav.tx_power_w[1],
        "bandwidth": scn.uav.bandwidth_hz[1],
        "data": scn.tasks.data_bytes[1] * 8,
        "intensity": scn.tasks.intensity_cycles_per_bit[1],
    }


def observation_scale(scn: Scenario) -> np.ndarray:
    """Factors (N,) that turn this scenario's S25 observations into ones with SPEC §2's divisors
    (fixed physical units: relative positions in SPEC §2's cells, compute in its largest GER
    compute, …), for an actor that serves every scenario (ours, docs/learning.md). Positions in
    the zone, the queue over Ē_u, the battery over its capacity and the validity flags are
    ratios already and keep factor 1; on `default` and `paper-fig9` every factor is 1."""
    here, ref = _scales(scn), _scales(Scenario())
    cell = here["cell"] / ref["cell"]
    ratio = {k: here[k] / ref[k] for k in ("compute", "tx_power", "bandwidth", "data", "intensity")}
    own = {
        "compute": ratio["compute"],
        "tx_power": ratio["tx_power"],
        "bandwidth": ratio["bandwidth"],
        "centre_dx": cell[0],
        "centre_dy": cell[1],
        "data": ratio["data"],
        "intensity": ratio["intensity"],
    }
    per_ger = {"dx": cell[0], "dy": cell[1], "compute": ratio["compute"]}
    # compute's own feature is uav compute / f_ref; × f_ref / f_ref(SPEC) gives uav compute / f_ref(SPEC)
    row = [own.get(f, 1.0) for f in OWN_FEATURES] + [per_ger.get(f, 1.0) for f in GER_FEATURES] * scn.k_max
    return np.asarray(row, dtype=np.float32)


@dataclass
class Decision:
    """Per-UAV decisions (W, U): candidate index (k < K a GER slot, K the airship), ς."""

    target: np.ndarray
    local_share: np.ndarray


def candidate_mask(mask: np.ndarray) -> np.ndarray:
    """Valid targets (…, K + 1): the subarea's real GER slots, then the airship (always valid)."""
    return np.concatenate([mask, np.ones(mask.shape[:-1] + (1,), bool)], axis=-1)


def decode_action(action: np.ndarray, mask: np.ndarray) -> Decision:
    """S26: target = arg-max of the valid scores (masked GERs never win), ς = (x₀[last] + 1)/2."""
    action = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
    k = mask.shape[-1]
    scores = np.where(candidate_mask(mask), action[..., : k + 1], -np.inf)
    return Decision(np.argmax(scores, axis=-1), (action[..., k + 1] + 1.0) / 2.0)


def encode_decision(decision: Decision, k_max: int) -> np.ndarray:
    """An x₀ that decodes to the given decision (for the critic of heuristic runs)."""
    w, u = decision.target.shape
    x = -np.ones((w, u, action_size(k_max)))
    np.put_along_axis(x, decision.target[..., None], 1.0, axis=-1)
    x[..., -1] = 2.0 * decision.local_share - 1.0
    return x
