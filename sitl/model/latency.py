"""Task latency of SPEC §5 (S10–S15), elementwise over any batch shape.

D in bits, C in cycles/bit, ς (`local_share`) the fraction computed on the UAV.
"""

from __future__ import annotations

import numpy as np


def local_time(local_share, data_bits, intensity, uav_hz):
    """S10: T^UAV = ς D C / f_u."""
    return local_share * data_bits * intensity / uav_hz


def transmission_time(local_share, data_bits, rate_bps):
    """S11: T^tran = (1 − ς) D / R (zero when nothing is sent)."""
    sent = (1.0 - local_share) * data_bits
    return np.where(sent > 0, sent / np.maximum(rate_bps, 1e-300), 0.0)


def remote_compute_time(local_share, data_bits, intensity, remote_hz):
    """S12: T^comp = (1 − ς) D C / f_{j,u}."""
    work = (1.0 - local_share) * data_bits * intensity
    return np.where(work > 0, work / np.maximum(remote_hz, 1e-300), 0.0)


def remote_time(t_tran, t_comp):
    """S13: T^GER = T^tran + T^comp."""
    return t_tran + t_comp


def completion_time(t_local, t_remote, mode: str):
    """S14: sum mode (paper) T^UAV + T^GER, or parallel mode max(T^UAV, T^GER)."""
    if mode == "sum":
        return t_local + t_remote
    return np.maximum(t_local, t_remote)


def slot_total(t_task, axis=-1):
    """S15: T^tota(t_i) = Σ_u T_u."""
    return np.sum(t_task, axis=axis)
