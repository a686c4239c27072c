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
from dataclasses import dataclass

import numpy as np

from . import channel, energy, geometry, latency, offload
from .legs import plan_legs, segment_centres
from .scenario import Scenario
from .view import WorldView

_PLACEMENT_TRIES = 8


@dataclass
class ChannelDraws:
    """Small-scale fading |𝓗|² (S5) and shadowing 𝓕 in dB (S6) per link candidate.

    Each array is (W, U, K + 1): one entry per GER slot of the UAV's subarea and
    one for the airship (index K). The draws are i.i.d. per link per slot, so
    indexing by candidate slot instead of GER id changes no distribution.
    """

    fading_los: np.ndarray
    fading_nlos: np.ndarray
    shadow_los_db: np.ndarray
    shadow_nlos_db: np.ndarray

    @staticmethod
    def mean(shape: tuple[int, ...], scenario: Scenario) -> "ChannelDraws":
        """The mean channel (p̄ fading, 0 dB shadowing) used by `greedy`."""
        p = np.full(shape, scenario.channel.mean_fading)
        z = np.zeros(shape)
        return ChannelDraws(p, p, z, z)

    def gather(self, target: np.ndarray) -> "ChannelDraws":
        """The draws of the chosen candidates, target (W, U, C) → (W, U, C)."""
        return ChannelDraws(
            *(np.take_along_axis(a, target, axis=-1) for a in
              (self.fading_los, self.fading_nlos, self.shadow_los_db, self.shadow_nlos_db))
        )


@dataclass
class SlotOutcome:
    """What one slot did, per world and UAV; arrays (W, U, C), C = 1 for `World.step`."""

    area: np.ndarray
    target: np.ndarray
    """Candidate index: k < K the k-th GER of the subarea, K the airship."""
    ger: np.ndarray
    """GER index that served the task, −1 for the airship or when nothing was offloaded."""
    airship: np.ndarray
    """True where the airship served (selected, or fallback from a GER without compute)."""
    fallback: np.ndarray
    local_share: np.ndarray
    start_xy: np.ndarray
    end_xy: np.ndarray
    path: np.ndarray
    """(W, U, C, 4, 2) horizontal polyline actually flown (cut at the reach)."""
    distance: np.ndarray
    speed: np.ndarray
    rate_bps: np.ndarray
    remote_hz: np.ndarray
    t_local: np.ndarray
    t_tran: np.ndarray
    t_comp: np.ndarray
    t_remote: np.ndarray
    latency: np.ndarray
    success: np.ndarray
    e_tran: np.ndarray
    e_comp: np.ndarray
    e_prop: np.ndarray
    e_dete: np.ndarray
    separation_pushed: np.ndarray

    @property
    def energy_j(self) -> np.ndarray:
        """E^tota = E^tran + E^comp + E^prop + E^dete (§6)."""
        return self.e_tran + self.e_comp + self.e_prop + self.e_dete

    @property
    def energy_wh(self) -> np.ndarray:
        return self.energy_j / energy.J_PER_WH

    def squeeze(self) -> "SlotOutcome":
        """Drop the candidate axis of a C = 1 outcome: arrays become (W, U)."""
        out = {}
        for name, value in self.__dict__.items():
            out[name] = value[:, :, 0] if value.ndim >= 3 else value
        return SlotOutcome(**out)


def evaluate_slot(
    view: WorldView,
    areas: np.ndarray,
    target: np.ndarray,
    local_share: np.ndarray,
    draws: ChannelDraws,
    airship_users: np.ndarray | None = None,
    keep_separation: bool = False,
) -> SlotOutcome:
    """Execute a slot's decisions on a view with given channel draws (§3–§6).

    areas (W, U); target and local_share (W, U, C) for C candidate decisions per
    UAV (C = 1 when stepping); draws already gathered to (W, U, C).
    airship_users (W, C) overrides n_g, the number of UAVs sharing the airship
    (default: counted from the decisions, over the UAV axis).
    keep_separation stops UAVs early where leg ends would come within D of
    each other (only meaningful for C = 1).
    """
    scn = view.scenario
    uav, ger_cfg = scn.uav, scn.ger
    w_count = areas.shape[0]
    leg = plan_legs(view, areas, target, local_share, keep_separation)
    ger_idx, to_ger, ger_xy, start, end = leg.ger, leg.to_ger, leg.ger_xy, leg.start, leg.end
    path, distance, speed = leg.path, leg.distance, leg.speed
    offloads = local_share < 1.0

    # -- S19 detection at the centres of m equal segments of the flown leg -------
    centres = segment_centres(path, distance, uav.detection_segments)
    # Only solids within r_s of the path's bounding box can be within r_s of a
    # segment centre (the centres lie on the path): a safe prefilter that keeps
    # S19's work sparse; S19 itself then applies the exact r_s test.
    corners = [path[..., v, :] for v in range(path.shape[-2])]
    box_lo = np.minimum.reduce(corners)[..., None, :] - uav.sensing_radius_m
    box_hi = np.maximum.reduce(corners)[..., None, :] + uav.sensing_radius_m
    o = view.obstacle_xy[:, None, None]  # (W, 1, 1, Z, 2)
    near = ((o[..., 0] >= box_lo[..., 0]) & (o[..., 0] <= box_hi[..., 0])
            & (o[..., 1] >= box_lo[..., 1]) & (o[..., 1] <= box_hi[..., 1]))  # (W, U, C, Z)
    pw, pu, pc, pz = np.nonzero(near)
    e_dete = np.zeros(target.shape)
    np.add.at(e_dete, (pw, pu, pc), energy.detection_energy(
        uav.detection_j_per_m, centres[pw, pu, pc], view.obstacle_xy[pw, pz][:, None],
        uav.sensing_radius_m,
    ))

    # -- the node that serves and its link (S3–S9, §5 airship fallback) ----------
    f_ger = offload.ger_compute(view, ger_idx)
    airship, fallback = offload.airship_fallback(to_ger, f_ger)
    if airship_users is None:
        n_g = offload.airship_users(airship, offloads)  # (W, C)
    else:
        n_g = np.maximum(airship_users, 1)
    n_g = n_g[:, None, :]
    tx = np.concatenate([end, np.full(end.shape[:-1] + (1,), uav.altitude_m)], axis=-1)
    ger_xyz = np.concatenate([ger_xy, np.full(ger_xy.shape[:-1] + (1,), ger_cfg.height_m)], axis=-1)
    rx = np.where(airship[..., None], view.airship_xyz, ger_xyz)
    gain = link_gain(view, tx, rx, draws, always_los=airship)
    own_bandwidth = view.uav_bandwidth_hz[:, :, None]
    bandwidth = offload.airship_share(airship, n_g, scn.airship.bandwidth_hz, own_bandwidth)
    power = view.uav_tx_power_w[:, :, None]
    rate = channel.rate(bandwidth, power, gain, channel.dbm_to_w(scn.channel.noise_dbm))
    remote_hz = offload.airship_share(airship, n_g, scn.airship.compute_hz, f_ger)

    # -- latency S10–S14 and energy S16–S18 --------------------------------------
    data = view.subarea_data_bits[np.arange(w_count)[:, None], areas][..., None]
    intensity = view.subarea_intensity[np.arange(w_count)[:, None], areas][..., None]
    t_local = latency.local_time(local_share, data, intensity, uav.compute_hz)
    t_tran = latency.transmission_time(local_share, data, rate)
    t_comp = latency.remote_compute_time(local_share, data, intensity, remote_hz)
    t_remote = latency.remote_time(t_tran, t_comp)
    t_task = latency.completion_time(t_local, t_remote, scn.episode.latency_mode)
    return SlotOutcome(
        area=np.broadcast_to(areas[..., None], target.shape),
        target=target,
        ger=np.where(airship | ~offloads, -1, ger_idx),
        airship=airship & offloads,
        fallback=fallback,
        local_share=local_share,
        start_xy=start,
        end_xy=end,
        path=path,
        distance=distance,
        speed=speed,
        rate_bps=rate,
        remote_hz=remote_hz,
        t_local=t_local,
        t_tran=t_tran,
        t_comp=t_comp,
        t_remote=t_remote,
        latency=t_task,
        success=t_task <= scn.tasks.deadline_s,
        e_tran=energy.transmission_energy(power, t_tran),
        e_comp=energy.computation_energy(uav.kappa, uav.compute_hz, local_share, data, intensity),
        e_prop=energy.propulsion_energy(uav.propulsion_coeff, speed),
        e_dete=e_dete,
        separation_pushed=leg.pushed,
    )


def link_gain(view: WorldView, tx: np.ndarray, rx: np.ndarray, draws: ChannelDraws,
              always_los: np.ndarray | bool = False, los: np.ndarray | None = None) -> np.ndarray:
    """S3–S8: the channel gain l of each tx→rx link (…, 3) under the given draws.

    `always_los` marks links that use the LoS parameters only (§4: the U2A link).
    `los` (bool, the links' shape) replaces the geometric line-of-sight test, e.g. by the
    SITL's ray casts; it is used only when the scenario's LoS model is geometric.
    """
    ch = view.scenario.channel
    d = np.linalg.norm(rx - tx, axis=-1)
    if ch.los == "geometric" and los is not None:
        p_los = np.asarray(los, dtype=float).reshape(d.shape)
    elif ch.los == "geometric":
        w = tx.shape[0]
        flat_tx, flat_rx = tx.reshape(w, -1, 3), rx.reshape(w, -1, 3)
        p_los = geometry.line_of_sight(
            flat_tx, flat_rx, view.obstacle_xy[:, None], view.obstacle_radius[:, None],
            view.obstacle_height[:, None],
        ).reshape(d.shape).astype(float)
    else:
        p_los = channel.los_probability(channel.elevation_deg(tx, rx), ch.los_a, ch.los_b)
    p_los = np.where(always_los, 1.0, p_los)
    loss_los = channel.path_loss(d, ch.path_loss_exp_los, ch.carrier_hz, ch.ref_distance_m)
    loss_nlos = channel.path_loss(d, ch.path_loss_exp_nlos, ch.carrier_hz, ch.ref_distance_m)
    gain_los = channel.link_gain(draws.fading_los, loss_los, draws.shadow_los_db)
    gain_nlos = channel.link_gain(draws.fading_nlos, loss_nlos, draws.shadow_nlos_db)
    return channel.channel_gain(p_los, gain_los, gain_nlos)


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
        r = self._uniform({"obstacle_xy": (z, t, 2), "obstacle_radius": (z,),
                           "obstacle_height": (z,), "ger_xy": (j, t, 2), "ger_fmax": (j,)})
        size = np.array([scn.zone.width_m, scn.zone.height_m])

        # Risk sources keep clear of cell centres and UAV starts (leg goals).
        self.obstacle_radius = _span(r["obstacle_radius"], scn.obstacles.radius_m)
        self.obstacle_height = _span(r["obstacle_height"], scn.obstacles.height_m)
        keep_clear = np.concatenate([self.grid.centres(), self.start_xy])
        margin = self.obstacle_radius + scn.uav.obstacle_clearance_m + scn.uav.standoff_m
        self.obstacle_xy = _place(r["obstacle_xy"] * size, lambda xy, wi, ni: (
            _dist2(xy[:, None], keep_clear).min(axis=-1) > margin[wi, ni] ** 2
        ))

        # GERs stand in their cell, clear of every solid by its radius + stand-off.
        lo, hi = self.grid.bounds()
        cand = lo[self.ger_cell][:, None] + r["ger_xy"] * (hi - lo)[self.ger_cell][:, None]
        clear = self.obstacle_radius + scn.uav.obstacle_clearance_m + scn.uav.standoff_m + 10.0
        self.ger_xy = _place(cand, lambda xy, wi, ni: (
            _dist2(xy[:, None], self.obstacle_xy[wi]) > clear[wi] ** 2
        ).all(axis=-1))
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
        r = self._uniform({
            "data": (b,), "intensity": (b,), "power": (u,), "bandwidth": (u,),
            "busy0": (j,), "level0": (j,), "switch": (i, j), "level": (i, j),
            **({"erlang_los": (n_link, int(shapes[0])), "erlang_nlos": (n_link, int(shapes[1]))}
               if erlang else {}),
        })
        # S5 |𝓗|² ~ Gamma(w, p̄/w): for integer w a sum of w unit exponentials
        # (exact), else the generator's gamma sampler.
        if erlang:
            gamma = np.stack([-np.log1p(-r["erlang_los"]).sum(axis=-1),
                              -np.log1p(-r["erlang_nlos"]).sum(axis=-1)], axis=1)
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
            scenario=scn, grid=self.grid, slot=self.slot,
            uav_xy=self.uav_xy.copy(),
            battery_wh=np.maximum(scn.uav.battery_wh - self.energy_used_wh, 0.0),
            visited=self.visited.copy(),
            subarea_data_bits=self.data_bits, subarea_intensity=self.intensity,
            ger_xy=self.ger_xy, ger_available_hz=self.ger_available_hz,
            cell_gers=self.cell_gers,
            uav_tx_power_w=self.tx_power, uav_bandwidth_hz=self.bandwidth,
            obstacle_xy=self.obstacle_xy, obstacle_radius=self.obstacle_radius,
            obstacle_height=self.obstacle_height,
        )

    def realised_draws(self) -> ChannelDraws:
        """This slot's channel draws, (W, U, K + 1): privileged, for the oracle only."""
        i = min(self.slot, self.scenario.episode.slots - 1)
        d = self._draws
        return ChannelDraws(d.fading_los[:, i], d.fading_nlos[:, i],
                            d.shadow_los_db[:, i], d.shadow_nlos_db[:, i])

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
        ger_cell[j:j + n] = b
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
        out[name] = flat[:, at:at + n].reshape((flat.shape[0],) + shape)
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
