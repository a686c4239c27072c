"""The world view: what the controller knows at the start of a slot.

One type feeds the decision pipeline both from `sitl.model` state (training,
evaluation) and, later, from MAVLink telemetry (the live controller). It holds
no realised channel: fading and shadowing stay inside the world (SPEC §4).
Arrays carry a leading world axis W.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .geometry import Grid
from .scenario import Scenario


@dataclass
class WorldView:
    scenario: Scenario
    grid: Grid
    slot: int
    """Index i of the slot about to run (0-based)."""
    uav_xy: np.ndarray
    """(W, U, 2) horizontal positions, metres, local ENU."""
    battery_wh: np.ndarray
    """(W, U) remaining battery e^rem."""
    visited: np.ndarray
    """(W, B) subareas already assigned this episode."""
    subarea_data_bits: np.ndarray
    """(W, B) task size D_b of each subarea, bits."""
    subarea_intensity: np.ndarray
    """(W, B) computation intensity C_b, cycles/bit."""
    ger_xy: np.ndarray
    """(W, J, 2) GER positions."""
    ger_available_hz: np.ndarray
    """(W, J) f_j(t_i), available GER compute."""
    cell_gers: np.ndarray
    """(B, K) GER index of the k-th GER of each subarea, −1 where padded."""
    uav_tx_power_w: np.ndarray
    """(W, U) P_u."""
    uav_bandwidth_hz: np.ndarray
    """(W, U) B_w of each UAV's U2G link."""
    obstacle_xy: np.ndarray
    """(W, Z, 2) risk-source centres."""
    obstacle_radius: np.ndarray
    """(W, Z)"""
    obstacle_height: np.ndarray
    """(W, Z)"""

    @property
    def num_worlds(self) -> int:
        return self.uav_xy.shape[0]

    @property
    def cell_mask(self) -> np.ndarray:
        """(B, K) True where the slot holds a real GER."""
        return self.cell_gers >= 0

    @property
    def airship_xyz(self) -> np.ndarray:
        return np.asarray(self.scenario.airship_xyz, dtype=float)

    def subarea_mean_compute(self) -> np.ndarray:
        """(W, B) f_b: mean available GER compute per subarea (0 where none), for S24."""
        idx = np.maximum(self.cell_gers, 0)
        f = self.ger_available_hz[:, idx] * self.cell_mask
        n = np.maximum(self.cell_mask.sum(axis=-1), 1)
        return f.sum(axis=-1) / n

    def area_gers(self, areas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """GER indices (W, U, K) and validity mask of each UAV's assigned subarea."""
        idx = self.cell_gers[areas]
        return idx, idx >= 0

    def for_uavs(self, uavs: slice) -> "WorldView":
        """The same view restricted to some UAVs (per-UAV arrays sliced on their axis)."""
        return replace(
            self,
            uav_xy=self.uav_xy[:, uavs],
            battery_wh=self.battery_wh[:, uavs],
            uav_tx_power_w=self.uav_tx_power_w[:, uavs],
            uav_bandwidth_hz=self.uav_bandwidth_hz[:, uavs],
        )
