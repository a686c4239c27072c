"""The slot-level world of SPEC §1–§6, vectorised over W worlds.

Each world has its own random stream (world w of seed s draws from
SeedSequence(s, spawn_key=(w,))), so its episodes do not depend on W or on
how a run is split into batches (`first_world`). A world's
map (risk sources, GERs, their peak compute) is drawn when it is seeded and
kept for its lifetime; the randomness of an episode (tasks, UAV radios, GER
availability, channel draws) is drawn at reset in two or three generator
calls per world; the slots then run as pure numpy over the batch. The world never decides: `step` executes the areas, targets
and shares the controller chose.
"""

from __future__ import annotations

import copy

import numpy as np

from . import geometry
from .scenario import Scenario
from .slot import ChannelDraws, SlotOutcome, evaluate_slot
from .slot import link_gain as link_gain
from .view import WorldView

_PLACEMENT_TRIES = 8


class World:
    """W independent worlds of one scenario, stepped together slot by slot."""

    def __init__(self, scenario: Scenario, num_worlds: int = 1, seed: int = 0, first_world: int = 0):
        self.scenario = scenario
        self.num_worlds = num_worlds
        self.first_world = first_world
        self.grid, self.cell_gers, self.ger_cell = cell_layout(scenario)
        self.k_max = scenario.k_max
        self.start_xy = uav_start_positions(scenario)
        self.seed(seed)

    # -- seeding and reset ----------------------------------------------------------
    def seed(self, seed: int) -> None:
        """Restart every world's stream: a new map per world, then a new episode."""
        self.base_seed = seed
        self._rngs = [
            np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(w,)))
            for w in range(self.first_world, self.first_world + self.num_worlds)
        ]
        self._draw_layout()
        self.reset()

    def _uniform(self, shapes: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
        """One generator call per world for a set of uniform arrays, each (W, *shape)."""
        n = sum(int(np.prod(s)) for s in shapes.values())
        flat = np.empty((self.num_worlds, n))
        for w, rng in enumerate(self._rngs):
            flat[w] = rng.random(n)
        return _carve(flat, shapes)

    def _draw_layout(self) -> None:
        """A world's map, fixed for its lifetime: risk sources, GERs and their f_j^max (§1–§2)."""
        scn = self.scenario
        z, j, t = scn.obstacles.count, scn.ger.count, _PLACEMENT_TRIES
        r = self._uniform(
            {
                "obstacle_xy": (z, t, 2),
                "obstacle_radius": (z,),
                "obstacle_height": (z,),
                "ger_xy": (j, t, 2),
                "ger_fmax": (j,),
            }
        )
        size = np.array([scn.zone.width_m, scn.zone.height_m])

        # Risk sources keep clear of cell centres and UAV starts (leg goals).
        self.obstacle_radius = _span(r["obstacle_radius"], scn.obstacles.radius_m)
        self.obstacle_height = _span(r["obstacle_height"], scn.obstacles.height_m)
        keep_clear = np.concatenate([self.grid.centres(), self.start_xy])
        margin = self.obstacle_radius + scn.uav.obstacle_clearance_m + scn.uav.standoff_m
        self.obstacle_xy = _place(
            r["obstacle_xy"] * size,
            lambda xy, wi, ni: _dist2(xy[:, None], keep_clear).min(axis=-1) > margin[wi, ni] ** 2,
        )

        # GERs stand in their cell, clear of every solid by its radius + stand-off.
        lo, hi = self.grid.bounds()
        cand = lo[self.ger_cell][:, None] + r["ger_xy"] * (hi - lo)[self.ger_cell][:, None]
        clear = self.obstacle_radius + scn.uav.obstacle_clearance_m + scn.uav.standoff_m + 10.0
        self.ger_xy = _place(
            cand, lambda xy, wi, ni: (_dist2(xy[:, None], self.obstacle_xy[wi]) > clear[wi] ** 2).all(axis=-1)
        )
        self.ger_fmax = _span(r["ger_fmax"], scn.ger.compute_hz)

    def reset(self) -> WorldView:
        """A new episode in every world: tasks, UAV radios, GER availability, channel (§2)."""
        scn = self.scenario
        j, b, u, i = scn.ger.count, self.grid.count, scn.uav.count, scn.episode.slots
        links = (i, u, self.k_max + 1)
        n_link = int(np.prod(links))
        ch = scn.channel
        shapes = (ch.nakagami_los, ch.nakagami_nlos)
        erlang = all(float(k).is_integer() and k <= 8 for k in shapes)
        r = self._uniform(
            {
                "data": (b,),
                "intensity": (b,),
                "power": (u,),
                "bandwidth": (u,),
                "busy0": (j,),
                "level0": (j,),
                "switch": (i, j),
                "level": (i, j),
                **({"erlang_los": (n_link, int(shapes[0])), "erlang_nlos": (n_link, int(shapes[1]))} if erlang else {}),
            }
        )
        # S5 |𝓗|² ~ Gamma(w, p̄/w): for integer w a sum of w unit exponentials
        # (exact), else the generator's gamma sampler.
        if erlang:
            gamma = np.stack(
                [-np.log1p(-r["erlang_los"]).sum(axis=-1), -np.log1p(-r["erlang_nlos"]).sum(axis=-1)], axis=1
            )
        else:
            gamma = np.empty((self.num_worlds, 2, n_link))
            for w, rng in enumerate(self._rngs):
                gamma[w] = rng.standard_gamma(np.array(shapes)[:, None], (2, n_link))
        # S6 shadowing 𝓕 ~ N(0, σ²): one more generator call per world.
        normal = np.empty((self.num_worlds, 2, n_link))
        for w, rng in enumerate(self._rngs):
            normal[w] = rng.standard_normal((2, n_link))
        self._draws = ChannelDraws(
            fading_los=gamma[:, 0].reshape((-1,) + links) * ch.mean_fading / ch.nakagami_los,
            fading_nlos=gamma[:, 1].reshape((-1,) + links) * ch.mean_fading / ch.nakagami_nlos,
            shadow_los_db=normal[:, 0].reshape((-1,) + links) * ch.shadowing_db_los,
            shadow_nlos_db=normal[:, 1].reshape((-1,) + links) * ch.shadowing_db_nlos,
        )

        self.ger_busy = r["busy0"] < 0.5  # the availability chain's stationary law
        self.ger_level = np.where(self.ger_busy, _span(r["level0"], scn.ger.busy_level), 1.0)
        self._switch, self._level = r["switch"], r["level"]
        self.data_bits = _span(r["data"], scn.tasks.data_bytes) * 8.0
        self.intensity = _span(r["intensity"], scn.tasks.intensity_cycles_per_bit)
        self.tx_power = _span(r["power"], scn.uav.tx_power_w)
        self.bandwidth = _span(r["bandwidth"], scn.uav.bandwidth_hz)

        w = self.num_worlds
        self.slot = 0
        self.uav_xy = np.broadcast_to(self.start_xy, (w,) + self.start_xy.shape).copy()
        self.energy_used_wh = np.zeros((w, scn.uav.count))
        self.visited = np.zeros((w, self.grid.count), dtype=bool)
        return self.view()

    # -- state ------------------------------------------------------------------------
    @property
    def ger_available_hz(self) -> np.ndarray:
        """f_j(t_i) = f_j^max · a_j(t_i) (§2)."""
        return self.ger_fmax * self.ger_level

    @property
    def done(self) -> bool:
        return self.slot >= self.scenario.episode.slots

    def view(self) -> WorldView:
        scn = self.scenario
        return WorldView(
            scenario=scn,
            grid=self.grid,
            slot=self.slot,
            uav_xy=self.uav_xy.copy(),
            battery_wh=np.maximum(scn.uav.battery_wh - self.energy_used_wh, 0.0),
            visited=self.visited.copy(),
            subarea_data_bits=self.data_bits,
            subarea_intensity=self.intensity,
            ger_xy=self.ger_xy,
            ger_available_hz=self.ger_available_hz,
            cell_gers=self.cell_gers,
            uav_tx_power_w=self.tx_power,
            uav_bandwidth_hz=self.bandwidth,
            obstacle_xy=self.obstacle_xy,
            obstacle_radius=self.obstacle_radius,
            obstacle_height=self.obstacle_height,
        )

    def realised_draws(self) -> ChannelDraws:
        """This slot's channel draws, (W, U, K + 1): privileged, for the oracle only."""
        i = min(self.slot, self.scenario.episode.slots - 1)
        d = self._draws
        return ChannelDraws(d.fading_los[:, i], d.fading_nlos[:, i], d.shadow_los_db[:, i], d.shadow_nlos_db[:, i])

    def clone(self) -> "World":
        return copy.deepcopy(self)

    # -- the slot ---------------------------------------------------------------------
    def step(self, areas: np.ndarray, target: np.ndarray, local_share: np.ndarray) -> SlotOutcome:
        """Run slot i with the controller's decisions, all (W, U); advance to i + 1 (S27)."""
        if self.done:
            raise RuntimeError("episode is over; call reset()")
        areas = np.asarray(areas, dtype=np.int64)
        target = np.asarray(target, dtype=np.int64)[..., None]
        share = np.clip(np.asarray(local_share, dtype=float), 0.0, 1.0)[..., None]
        view = self.view()
        draws = self.realised_draws().gather(target)
        out = evaluate_slot(view, areas, target, share, draws, keep_separation=True).squeeze()
        self.advance(areas, out)
        return out

    def advance(self, areas: np.ndarray, out: SlotOutcome) -> None:
        """Commit an executed slot (W, U): move the UAVs, drain batteries, mark visits (S27)."""
        self.commit(areas, out.end_xy, out.energy_wh)

    def commit(self, areas: np.ndarray, end_xy: np.ndarray, energy_wh: np.ndarray) -> None:
        """S27 from given leg ends (W, U, 2) and energies (W, U); area −1 marks a UAV that ran no task."""
        self.uav_xy = np.array(end_xy, dtype=float)
        self.energy_used_wh += energy_wh
        if (areas >= 0).all():
            np.put_along_axis(self.visited, areas, True, axis=1)
        else:
            wi, ui = np.nonzero(areas >= 0)
            self.visited[wi, areas[wi, ui]] = True
        self._advance_availability()
        self.slot += 1

    def _advance_availability(self) -> None:
        """The two-state GER availability chain (§2): switch w.p. p, busy level redrawn."""
        i = self.slot
        cfg = self.scenario.ger
        flip = self._switch[:, i] < cfg.switch_prob
        self.ger_busy = self.ger_busy ^ flip
        busy_level = cfg.busy_level[0] + self._level[:, i] * (cfg.busy_level[1] - cfg.busy_level[0])
        self.ger_level = np.where(self.ger_busy, busy_level, 1.0)


def cell_layout(scenario: Scenario) -> tuple[geometry.Grid, np.ndarray, np.ndarray]:
    """The scenario's grid, the GER index of each subarea's k-th GER slot (B, K_max; −1 padded)
    and the subarea of each GER (J,): GERs are numbered cell by cell (§1, stratified)."""
    cols, rows = scenario.grid
    grid = geometry.Grid(scenario.zone.width_m, scenario.zone.height_m, cols, rows)
    cell_gers = np.full((grid.count, scenario.k_max), -1, dtype=np.int64)
    ger_cell = np.empty(scenario.ger.count, dtype=np.int64)
    j = 0
    for b, n in enumerate(scenario.gers_per_subarea):
        cell_gers[b, :n] = np.arange(j, j + n)
        ger_cell[j : j + n] = b
        j += n
    return grid, cell_gers, ger_cell


def uav_start_positions(scenario: Scenario) -> np.ndarray:
    """L_u^start (U, 2): the scenario's, or evenly spaced along the south edge (§1)."""
    if scenario.uav.start_xy is not None:
        return np.asarray(scenario.uav.start_xy, dtype=float)
    u = scenario.uav.count
    x = (np.arange(u) + 0.5) / u * scenario.zone.width_m
    return np.stack([x, np.zeros(u)], axis=-1)


def _span(unit: np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
    """Map U[0, 1) draws onto U[low, high)."""
    return bounds[0] + unit * (bounds[1] - bounds[0])


def _dist2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared horizontal distance of broadcastable (…, 2) points."""
    dx, dy = a[..., 0] - b[..., 0], a[..., 1] - b[..., 1]
    return dx * dx + dy * dy


def _carve(flat: np.ndarray, shapes: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
    out, at = {}, 0
    for name, shape in shapes.items():
        n = int(np.prod(shape))
        out[name] = flat[:, at : at + n].reshape((flat.shape[0],) + shape)
        at += n
    return out


def _place(candidates: np.ndarray, ok) -> np.ndarray:
    """Rejection sampling over pre-drawn tries: candidates (W, N, T, 2) → (W, N, 2).

    `ok(xy (M, 2), world_idx (M,), item_idx (M,))` says which points are valid.
    Tries are taken in order, each only for the items still unplaced; an item
    with no valid try (negligible at the default densities) keeps its last.
    """
    w, n, t, _ = candidates.shape
    out = candidates[:, :, t - 1].copy()
    wi, ni = np.nonzero(np.ones((w, n), dtype=bool))
    for k in range(t):
        good = ok(candidates[wi, ni, k], wi, ni)
        out[wi[good], ni[good]] = candidates[wi[good], ni[good], k]
        wi, ni = wi[~good], ni[~good]
        if wi.size == 0:
            break
    return out
