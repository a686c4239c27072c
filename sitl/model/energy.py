"""UAV energy of SPEC §6 (S16–S19), in joules, elementwise over any batch shape."""

from __future__ import annotations

import numpy as np

J_PER_WH = 3600.0


def transmission_energy(tx_power_w, t_tran):
    """S16: E^tran = P_u T^tran."""
    return tx_power_w * t_tran


def computation_energy(kappa, uav_hz, local_share, data_bits, intensity):
    """S17: E^comp = κ_u f_u² ς D C (deviation: the paper omits ς)."""
    return kappa * uav_hz**2 * local_share * data_bits * intensity


def propulsion_energy(coeff, speed):
    """S18: E^prop = w_u v², v the leg's mean speed."""
    return coeff * speed**2


def detection_energy(per_metre, segment_centres, obstacle_centres, sensing_radius):
    """S19: E^dete = Σ_{z within r_s} ϖ Σ_k d_{z,k}.

    segment_centres (…, m, 2): centres of the leg's m equal segments;
    obstacle_centres (…, Z, 2), broadcastable against the leading axes.
    A pair (z, k) counts when d_{z,k} ≤ r_s. Returns (…,) joules.
    """
    c = segment_centres[..., :, None, :]
    o = obstacle_centres[..., None, :, :]
    dx, dy = c[..., 0] - o[..., 0], c[..., 1] - o[..., 1]
    d = np.sqrt(dx * dx + dy * dy)
    return per_metre * np.where(d <= sensing_radius, d, 0.0).sum(axis=(-1, -2))
