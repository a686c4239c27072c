"""One slot's execution on a world view: the channel draws, the outcome, the link gain.

`evaluate_slot` runs a slot's decisions (§3–§6) on a `WorldView` with given channel draws,
for `World.step` and for planners that score candidate decisions without stepping a world;
`link_gain` is S3–S8 on its own, also used by the SITL. `sitl.model.world` re-exports all
four names.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import channel, energy, geometry, latency, offload
from .legs import plan_legs, segment_centres
from .scenario import Scenario
from .view import WorldView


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
            *(
                np.take_along_axis(a, target, axis=-1)
                for a in (self.fading_los, self.fading_nlos, self.shadow_los_db, self.shadow_nlos_db)
            )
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
    near = (
        (o[..., 0] >= box_lo[..., 0])
        & (o[..., 0] <= box_hi[..., 0])
        & (o[..., 1] >= box_lo[..., 1])
        & (o[..., 1] <= box_hi[..., 1])
    )  # (W, U, C, Z)
    pw, pu, pc, pz = np.nonzero(near)
    e_dete = np.zeros(target.shape)
    np.add.at(
        e_dete,
        (pw, pu, pc),
        energy.detection_energy(
            uav.detection_j_per_m, centres[pw, pu, pc], view.obstacle_xy[pw, pz][:, None], uav.sensing_radius_m
        ),
    )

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


def link_gain(
    view: WorldView,
    tx: np.ndarray,
    rx: np.ndarray,
    draws: ChannelDraws,
    always_los: np.ndarray | bool = False,
    los: np.ndarray | None = None,
) -> np.ndarray:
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
        p_los = (
            geometry.line_of_sight(
                flat_tx,
                flat_rx,
                view.obstacle_xy[:, None],
                view.obstacle_radius[:, None],
                view.obstacle_height[:, None],
            )
            .reshape(d.shape)
            .astype(float)
        )
    else:
        p_los = channel.los_probability(channel.elevation_deg(tx, rx), ch.los_a, ch.los_b)
    p_los = np.where(always_los, 1.0, p_los)
    loss_los = channel.path_loss(d, ch.path_loss_exp_los, ch.carrier_hz, ch.ref_distance_m)
    loss_nlos = channel.path_loss(d, ch.path_loss_exp_nlos, ch.carrier_hz, ch.ref_distance_m)
    gain_los = channel.link_gain(draws.fading_los, loss_los, draws.shadow_los_db)
    gain_nlos = channel.link_gain(draws.fading_nlos, loss_nlos, draws.shadow_nlos_db)
    return channel.channel_gain(p_los, gain_los, gain_nlos)
