"""The air-to-ground channel of SPEC §4 (S3–S9), elementwise over any batch shape."""

from __future__ import annotations

import numpy as np

SPEED_OF_LIGHT = 299_792_458.0


def los_probability(elevation_deg, a: float, b: float):
    """S3: Al-Hourani LoS probability, p^L = 1 / (1 + a·exp(−b(θ_el − a)))."""
    return 1.0 / (1.0 + a * np.exp(-b * (elevation_deg - a)))


def elevation_deg(tx, rx):
    """Elevation angle in degrees of the segment between two (…, 3) points."""
    horizontal = np.linalg.norm(rx[..., :2] - tx[..., :2], axis=-1)
    return np.degrees(np.arctan2(np.abs(rx[..., 2] - tx[..., 2]), horizontal))


def path_loss(distance, exponent: float, carrier_hz: float, ref_distance: float):
    """S4: 𝓛 = (4π d_0 f_c / c)² (d / d_0)^β, linear (≥ 1 beyond d_0)."""
    free_space = (4.0 * np.pi * ref_distance * carrier_hz / SPEED_OF_LIGHT) ** 2
    return free_space * (np.maximum(distance, ref_distance) / ref_distance) ** exponent


def link_gain(fading_power, loss, shadowing_db):
    """S7: l^X = |𝓗^X|² · (𝓛^X)⁻¹ · 10^(−𝓕^X / 10).

    fading_power is S5's |𝓗|² ~ Gamma(w, p̄/w); shadowing_db is S6's 𝓕 ~ N(0, σ²).
    """
    return fading_power / loss * 10.0 ** (-shadowing_db / 10.0)


def channel_gain(p_los, gain_los, gain_nlos):
    """S8: l = p^L l^L + (1 − p^L) l^NL."""
    return p_los * gain_los + (1.0 - p_los) * gain_nlos


def rate(bandwidth_hz, tx_power_w, gain, noise_w):
    """S9: R = B_w log₂(1 + P_u l / σ²), bits/s (OFDMA, no interference)."""
    return bandwidth_hz * np.log2(1.0 + tx_power_w * gain / noise_w)


def dbm_to_w(dbm: float) -> float:
    return 10.0 ** (dbm / 10.0) / 1000.0
