"""Hand-worked checks of every equation function of SPEC.md (S3–S26).

Each expected value is a literal number worked out by hand (calculator) in the
comment above the assertion, independent of the code under test. Constants used
throughout:

    c = 299 792 458 m/s, f_c = 2 GHz, d_0 = 1 m
    free-space factor (4π·d_0·f_c/c)² = (4π·2e9/299792458)² = 83.83380² = 7028.106
    σ² = −115 dBm = 10^(−11.5) mW = 10^(−14.5) W = 3.162278e−15 W
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.decision import areas as areas_mod
from controller.decision import queues
from controller.decision.observation import Decision, action_size, decode_action, encode_decision
from sitl.model import channel, energy, geometry, latency, scenario
from sitl.model.view import WorldView
from sitl.model.world import ChannelDraws, link_gain

FREE_SPACE = 7028.106  # (4π·1·2e9/c)², see module docstring
REL = 1e-5


# =============================================================================
# §4 channel, S3–S9
# =============================================================================


def test_s3_los_probability_at_45_degrees():
    # S3: a = 9.61, b = 0.16, θ = 45°:
    #   exp(−0.16·(45 − 9.61)) = exp(−5.6624) = 0.00347417
    #   9.61 · 0.00347417 = 0.0333868
    #   p^L = 1 / 1.0333868 = 0.967692
    assert channel.los_probability(45.0, 9.61, 0.16) == pytest.approx(0.967692, rel=REL)


def test_s3_los_probability_other_angles():
    # θ = a = 9.61°: exp(0) = 1 → p = 1/(1 + 9.61) = 1/10.61 = 0.0942507
    # θ = 30°: exp(−0.16·20.39) = exp(−3.2624) = 0.0383052; ×9.61 = 0.368113;
    #          p = 1/1.368113 = 0.730979
    # θ = 90°: exp(−0.16·80.39) = exp(−12.8624) = 2.5937e−6; ×9.61 = 2.4926e−5;
    #          p = 1/1.0000249 = 0.999975
    got = channel.los_probability(np.array([9.61, 30.0, 90.0]), 9.61, 0.16)
    assert got == pytest.approx([0.0942507, 0.730979, 0.999975], rel=REL)


def test_elevation_deg_hand_cases():
    # UAV at (0, 0, 50), GER at (50, 0, 0): rise 50 over run 50 → atan(1) = 45°.
    # UAV at (0, 0, 50), GER at (30, 40, 0): run √(30² + 40²) = 50, rise 50 → 45°
    #   (and the order of the ends must not matter: |Δz| is used).
    # run 50·√3 = 86.6025, rise 50 → atan(1/√3) = 30°.
    # straight above: run 0 → 90°.
    tx = np.array([[0.0, 0.0, 50.0], [30.0, 40.0, 0.0], [0.0, 0.0, 50.0], [7.0, 7.0, 0.5]])
    rx = np.array([[50.0, 0.0, 0.0], [0.0, 0.0, 50.0], [86.60254, 0.0, 0.0], [7.0, 7.0, 50.0]])
    assert channel.elevation_deg(tx, rx) == pytest.approx([45.0, 45.0, 30.0, 90.0], rel=1e-6)


def test_s4_path_loss_los_and_nlos():
    # S4 LoS (β = 2), d = 100 m: 7028.106 · 100² = 7.028106e7
    # S4 NLoS (β = 3), d = 100 m: 7028.106 · 100³ = 7.028106e9
    # d = d_0 = 1 m: only the free-space factor, 7028.106
    assert channel.path_loss(100.0, 2.0, 2e9, 1.0) == pytest.approx(7.028106e7, rel=REL)
    assert channel.path_loss(100.0, 3.0, 2e9, 1.0) == pytest.approx(7.028106e9, rel=REL)
    assert channel.path_loss(1.0, 3.0, 2e9, 1.0) == pytest.approx(7028.106, rel=REL)


def test_s4_path_loss_reference_distance():
    # d_0 = 10 m: (4π·10·2e9/c)² = 7028.106·100 = 7.028106e5; (100/10)^β:
    #   β = 2 → × 100  = 7.028106e7;  β = 3 → × 1000 = 7.028106e8
    assert channel.path_loss(100.0, 2.0, 2e9, 10.0) == pytest.approx(7.028106e7, rel=REL)
    assert channel.path_loss(100.0, 3.0, 2e9, 10.0) == pytest.approx(7.028106e8, rel=REL)


def test_s7_link_gain():
    # S7 LoS: |H|² = 2, 𝓛 = 7.028106e7, 𝓕 = +3 dB:
    #   2 / 7.028106e7 = 2.845717e−8;  10^(−0.3) = 0.5011872;  product 1.426237e−8
    # S7 NLoS: |H|² = 0.5, 𝓛 = 7.028106e9, 𝓕 = −8 dB:
    #   0.5 / 7.028106e9 = 7.114299e−11;  10^(0.8) = 6.309573;  product 4.488815e−10
    assert channel.link_gain(2.0, 7.028106e7, 3.0) == pytest.approx(1.426237e-8, rel=REL)
    assert channel.link_gain(0.5, 7.028106e9, -8.0) == pytest.approx(4.488815e-10, rel=REL)


def test_s8_channel_gain():
    # S8: p = 0.25, l^L = 4e−8, l^NL = 2e−9 → 0.25·4e−8 + 0.75·2e−9 = 1e−8 + 1.5e−9 = 1.15e−8
    assert channel.channel_gain(0.25, 4e-8, 2e-9) == pytest.approx(1.15e-8, rel=1e-12)
    # With the numbers above: p = 0.967692 (45°), l^L = 1.426237e−8, l^NL = 4.488815e−10:
    #   0.967692·1.426237e−8 = 1.380158e−8;  0.032308·4.488815e−10 = 1.45025e−11
    #   sum = 1.381608e−8
    assert channel.channel_gain(0.967692, 1.426237e-8, 4.488815e-10) == pytest.approx(1.381608e-8, rel=REL)


def test_dbm_to_w():
    # −115 dBm = 10^(−11.5) mW = 3.162278e−15 W;  30 dBm = 1 W;  0 dBm = 1 mW
    assert channel.dbm_to_w(-115.0) == pytest.approx(3.162278e-15, rel=REL)
    assert channel.dbm_to_w(30.0) == pytest.approx(1.0, rel=1e-12)
    assert channel.dbm_to_w(0.0) == pytest.approx(1e-3, rel=1e-12)


def test_s9_rate():
    # S9: B = 1 GHz, P = 0.1 W, l = 9.486833e−14 (chosen so that P·l = 3σ²):
    #   P·l/σ² = 0.1·9.486833e−14 / 3.162278e−15 = 3 → log₂(4) = 2 → R = 2e9 bit/s
    noise = channel.dbm_to_w(-115.0)
    assert channel.rate(1e9, 0.1, 9.486833e-14, noise) == pytest.approx(2e9, rel=REL)
    # LoS at 100 m, mean channel: l = 1/7.028106e7 = 1.422859e−8; P = 10 mW:
    #   SNR = 0.01·1.422859e−8 / 3.162278e−15 = 44994.7
    #   log₂(44995.7) = ln(44995.7)/ln 2 = 10.714323/0.693147 = 15.45750
    #   R = 1e9 · 15.45750 = 1.545750e10 bit/s
    assert channel.rate(1e9, 0.01, 1.422859e-8, noise) == pytest.approx(1.545750e10, rel=REL)


def _tiny_view(**over) -> WorldView:
    """A hand-built one-world view of the tiny preset on a 30 km × 20 km zone.

    Grid 3 × 2 of 10 km cells; centres (5000, 5000), (15000, 5000), (25000, 5000),
    (5000, 15000), (15000, 15000), (25000, 15000). Tiny: 2 UAVs, 4 GERs: one in
    each of the cells 0–3, none in cells 4 and 5.
    """
    scn = scenario.from_dict({"base": "tiny", "zone": {"width_m": 30000.0, "height_m": 20000.0}, **over.pop("scn", {})})
    fields = dict(
        scenario=scn,
        grid=geometry.Grid(30000.0, 20000.0, 3, 2),
        slot=0,
        uav_xy=np.array([[[5000.0, 5000.0], [25000.0, 5000.0]]]),
        battery_wh=np.array([[200.0, 200.0]]),
        visited=np.zeros((1, 6), dtype=bool),
        subarea_data_bits=np.full((1, 6), 4e11),
        subarea_intensity=np.full((1, 6), 300.0),
        ger_xy=np.array([[[5000.0, 4000.0], [15000.0, 4000.0], [25000.0, 4000.0], [5000.0, 14000.0]]]),
        ger_available_hz=np.zeros((1, 4)),
        cell_gers=np.array([[0], [1], [2], [3], [-1], [-1]]),
        uav_tx_power_w=np.array([[0.05, 0.05]]),
        uav_bandwidth_hz=np.array([[1e9, 1e9]]),
        obstacle_xy=np.zeros((1, 0, 2)),
        obstacle_radius=np.zeros((1, 0)),
        obstacle_height=np.zeros((1, 0)),
    )
    fields.update(over)
    return WorldView(**fields)


def test_s3_to_s8_composite_probabilistic():
    # tx (0, 0, 50), rx (50, 0, 0): d = √5000 = 70.71068 m, elevation 45° → p^L = 0.967692.
    #   𝓛^L  = 7028.106 · 5000       = 3.514053e7
    #   𝓛^NL = 7028.106 · 70.71068³ = 7028.106 · 353553.4 = 2.484811e9
    # mean channel (|H|² = 1, 0 dB):
    #   l = 0.967692/3.514053e7 + 0.032308/2.484811e9 = 2.753777e−8 + 1.3002e−11 = 2.755077e−8
    view = _tiny_view()
    tx = np.array([[[0.0, 0.0, 50.0]]])
    rx = np.array([[[50.0, 0.0, 0.0]]])
    got = link_gain(view, tx, rx, ChannelDraws.mean((1, 1), view.scenario))
    assert got[0, 0] == pytest.approx(2.755077e-8, rel=REL)


def test_s3_to_s8_composite_geometric_blocked():
    # Geometric S3: a 100 m tall cylinder of radius 5 at (25, 0) blocks the same link
    # (the segment is at height 25 m there) → p^L = 0 → l = 1/𝓛^NL = 1/2.484811e9 = 4.024451e−10
    view = _tiny_view(
        scn={"channel": {"los": "geometric"}},
        obstacle_xy=np.array([[[25.0, 0.0]]]),
        obstacle_radius=np.array([[5.0]]),
        obstacle_height=np.array([[100.0]]),
    )
    tx = np.array([[[0.0, 0.0, 50.0]]])
    rx = np.array([[[50.0, 0.0, 0.0]]])
    got = link_gain(view, tx, rx, ChannelDraws.mean((1, 1), view.scenario))
    assert got[0, 0] == pytest.approx(4.024451e-10, rel=REL)


# =============================================================================
# §5 latency, S10–S15
# Example: D = 8e11 bit (100 GB), C = 250 cycle/bit, f_u = 5e12, R = 2e10 bit/s,
# f_j = 1e13. D·C = 2e14 cycles.
# =============================================================================


def test_s10_local_time():
    # ς = 0.25: 0.25 · 2e14 / 5e12 = 0.25 · 40 = 10 s
    assert latency.local_time(0.25, 8e11, 250.0, 5e12) == pytest.approx(10.0, rel=1e-12)


def test_s11_transmission_time():
    # (1 − 0.25) · 8e11 / 2e10 = 6e11 / 2e10 = 30 s
    assert latency.transmission_time(0.25, 8e11, 2e10) == pytest.approx(30.0, rel=1e-12)


def test_s12_remote_compute_time():
    # (1 − 0.25) · 2e14 / 1e13 = 1.5e14 / 1e13 = 15 s
    assert latency.remote_compute_time(0.25, 8e11, 250.0, 1e13) == pytest.approx(15.0, rel=1e-12)


def test_s11_s12_zero_when_nothing_is_sent():
    # ς = 1: nothing leaves the UAV → T^tran = T^comp = 0 exactly, even with R = 0 and
    # f_j = 0 (no 0/0 → nan, no division by zero).
    with np.errstate(all="raise"):
        t_tran = latency.transmission_time(np.array([1.0]), 8e11, np.array([0.0]))
        t_comp = latency.remote_compute_time(np.array([1.0]), 8e11, 250.0, np.array([0.0]))
    assert t_tran.tolist() == [0.0]
    assert t_comp.tolist() == [0.0]


def test_s13_remote_time():
    # 30 + 15 = 45 s
    assert latency.remote_time(30.0, 15.0) == pytest.approx(45.0)


def test_s14_sum_and_parallel_modes():
    # ς = 0.25: T^UAV = 10, T^GER = 30 + 15 = 45 → sum 55, parallel max(10, 45) = 45
    # ς = 0.9:  T^UAV = 0.9·40 = 36, T^tran = 0.1·8e11/2e10 = 4, T^comp = 0.1·2e14/1e13 = 2,
    #           T^GER = 6 → sum 42, parallel max(36, 6) = 36
    t_local = np.array([10.0, 36.0])
    t_remote = np.array([45.0, 6.0])
    assert latency.completion_time(t_local, t_remote, "sum") == pytest.approx([55.0, 42.0])
    assert latency.completion_time(t_local, t_remote, "parallel") == pytest.approx([45.0, 36.0])


def test_s10_to_s14_chain():
    # The same two tasks through the whole chain (ς = 0.25 and 0.9) → sum [55, 42]
    share = np.array([0.25, 0.9])
    t_local = latency.local_time(share, 8e11, 250.0, 5e12)
    t_remote = latency.remote_time(
        latency.transmission_time(share, 8e11, 2e10), latency.remote_compute_time(share, 8e11, 250.0, 1e13)
    )
    assert t_local == pytest.approx([10.0, 36.0])
    assert t_remote == pytest.approx([45.0, 6.0])
    assert latency.completion_time(t_local, t_remote, "sum") == pytest.approx([55.0, 42.0])


def test_s15_slot_total():
    # Σ_u T_u: 55 + 42 + 3.5 = 100.5; second world 1 + 2 + 3 = 6 (sum over the UAV axis)
    t = np.array([[55.0, 42.0, 3.5], [1.0, 2.0, 3.0]])
    assert latency.slot_total(t) == pytest.approx([100.5, 6.0])


def test_local_expected_latency_identity_default_scenario():
    # E[D] = (12.5 + 125)/2 GB = 68.75e9 B = 5.5e11 bit;  E[C] = (200 + 500)/2 = 350;
    # E[D]·E[C]/f_u = 68.75e9·8·350/5e12 = 1.925e14/5e12 = 38.5 s
    scn = scenario.load("default")
    mean_bits = sum(scn.tasks.data_bytes) / 2 * 8
    mean_c = sum(scn.tasks.intensity_cycles_per_bit) / 2
    assert mean_bits == pytest.approx(5.5e11, rel=1e-12)
    assert mean_c == pytest.approx(350.0)
    assert scn.uav.compute_hz == pytest.approx(5e12)
    assert mean_bits * mean_c / scn.uav.compute_hz == pytest.approx(38.5, rel=1e-12)
    assert latency.local_time(1.0, mean_bits, mean_c, scn.uav.compute_hz) == pytest.approx(38.5)


# =============================================================================
# §6 energy, S16–S19
# =============================================================================


def test_s16_transmission_energy():
    # P = 50 mW, T^tran = 30 s → 0.05 · 30 = 1.5 J
    assert energy.transmission_energy(0.05, 30.0) == pytest.approx(1.5)


def test_s17_computation_energy():
    # κ f_u² = 2.4e−36 · (5e12)² = 2.4e−36 · 2.5e25 = 6e−11 J/cycle;
    # ς D C = 0.25 · 8e11 · 250 = 5e13 cycles → 6e−11 · 5e13 = 3000 J
    assert energy.computation_energy(2.4e-36, 5e12, 0.25, 8e11, 250.0) == pytest.approx(3000.0)
    # ς = 0 (full offload) costs nothing on board (the S17 deviation)
    assert energy.computation_energy(2.4e-36, 5e12, 0.0, 8e11, 250.0) == 0.0


def test_s18_propulsion_energy():
    # w_u = 133.3, v = 20 → 133.3 · 400 = 53320 J;  v = 30 → 133.3 · 900 = 119970 J (= 33.325 Wh)
    assert energy.propulsion_energy(133.3, 20.0) == pytest.approx(53320.0)
    assert energy.propulsion_energy(133.3, 30.0) == pytest.approx(119970.0)
    assert energy.propulsion_energy(133.3, 30.0) / energy.J_PER_WH == pytest.approx(33.325)


def test_s19_detection_energy():
    # Segment centres k1 = (0, 0), k2 = (100, 0); sources z1 = (300, 400), z2 = (3000, 0);
    # r_s = 1000, ϖ = 0.01 J/m.
    #   d(z1, k1) = √(300² + 400²) = 500;  d(z1, k2) = √(200² + 400²) = 447.2136
    #   d(z2, k1) = 3000, d(z2, k2) = 2900: both beyond r_s → z2 does not count
    #   E = 0.01 · (500 + 447.2136) = 9.472136 J
    seg = np.array([[0.0, 0.0], [100.0, 0.0]])
    obs = np.array([[300.0, 400.0], [3000.0, 0.0]])
    assert energy.detection_energy(0.01, seg, obs, 1000.0) == pytest.approx(9.472136, rel=REL)
    # Batched over 2 legs: the second leg is the first shifted by +3000 in x, centres
    # (3000, 0) and (3100, 0). Now z2 is at 0 and 100 m (both count): 0 + 100 = 100 m;
    # z1 is at √(2700² + 400²) = 2729.5 and √(2800² + 400²) = 2828.4 (both out):
    #   E = 0.01 · 100 = 1.0 J
    seg2 = np.stack([seg, seg + [3000.0, 0.0]])
    got = energy.detection_energy(0.01, seg2, obs, 1000.0)
    assert got == pytest.approx([9.472136, 1.0], rel=REL)


def test_scenario_energy_constants_from_spec_table():
    # Ē_u = e_max / I = 200 / 5 = 40 Wh; κ f_u² = 2.4e−36 · 2.5e25 = 6e−11 J/cycle
    scn = scenario.load("default")
    assert scn.energy_budget_wh == pytest.approx(40.0)
    assert scn.uav.kappa * scn.uav.compute_hz**2 == pytest.approx(6e-11)


# =============================================================================
# §7 Lyapunov queue, S20–S23
# =============================================================================


def test_s20_energy_deviation():
    # y = E^tota − Ē_u = 45.5 − 40 = 5.5 Wh;  30 − 40 = −10 Wh
    assert queues.energy_deviation(np.array([45.5, 30.0]), 40.0) == pytest.approx([5.5, -10.0])


def test_s20_queue_update_with_clamp():
    # max{2 + 3, 0} = 5;  max{2 − 5, 0} = max{−3, 0} = 0;  max{0 − 1, 0} = 0;  max{7 − 7, 0} = 0
    q = queues.queue_update(np.array([2.0, 2.0, 0.0, 7.0]), np.array([3.0, -5.0, -1.0, -7.0]))
    assert q.tolist() == [5.0, 0.0, 0.0, 0.0]


def test_s20_energy_queues_two_slots():
    # Budget 40 Wh, Q(0) = 0.
    # slot 0: E = [50, 30] → y = [10, −10] → Q = [max(10, 0), max(−10, 0)] = [10, 0]
    # slot 1: E = [35, 45] → y = [−5, 5]   → Q = [max(10 − 5, 0), max(0 + 5, 0)] = [5, 5]
    qs = queues.EnergyQueues(num_worlds=1, num_uavs=2, budget_wh=40.0)
    assert qs.q.tolist() == [[0.0, 0.0]]
    y = qs.update(np.array([[50.0, 30.0]]))
    assert y.tolist() == [[10.0, -10.0]]
    assert qs.q.tolist() == [[10.0, 0.0]]
    qs.update(np.array([[35.0, 45.0]]))
    assert qs.q.tolist() == [[5.0, 5.0]]
    qs.reset()
    assert qs.q.tolist() == [[0.0, 0.0]]


def test_s21_lyapunov():
    # L(3) = 9/2 = 4.5;  drift from Q = 2 to Q = 5: 25/2 − 4/2 = 12.5 − 2 = 10.5
    assert queues.lyapunov(3.0) == pytest.approx(4.5)
    assert queues.lyapunov(5.0) - queues.lyapunov(2.0) == pytest.approx(10.5)


def test_s22_slot_cost():
    # V = 0.5, T = 55 s, Q = 5 Wh, y = 5.5 Wh → 0.5·55 + 5·5.5 = 27.5 + 27.5 = 55
    # V = 0.5, T = 10 s, Q = 10, y = −20 → 5 − 200 = −195
    assert queues.slot_cost(0.5, 55.0, 5.0, 5.5) == pytest.approx(55.0)
    assert queues.slot_cost(0.5, 10.0, 10.0, -20.0) == pytest.approx(-195.0)


def test_s23_reward_sign():
    # r = −(V T + Q y): −55 for the first example above, +195 for the second
    assert queues.reward(0.5, 55.0, 5.0, 5.5) == pytest.approx(-55.0)
    assert queues.reward(0.5, 10.0, 10.0, -20.0) == pytest.approx(195.0)
    # larger latency → smaller reward
    assert queues.reward(0.5, 60.0, 0.0, 0.0) < queues.reward(0.5, 50.0, 0.0, 0.0)


# =============================================================================
# §8 Hungarian area selection, S24
# =============================================================================


def _s24_full_view(visited=None) -> WorldView:
    """u0 at the centre of cell 0, u1 at the centre of cell 2; all five S24 terms vary.

    D_b = [2, 4, 6, 2, 2, 2]e11 bit, C_b = [200, 200, 200, 500, 200, 200],
    e^rem = [100, 150] Wh, f_j = [4, 0, 8, 2]e12 → f_b = [4, 0, 8, 2, 0, 0]e12.
    """
    return _tiny_view(
        uav_xy=np.array([[[5000.0, 5000.0], [25000.0, 5000.0]]]),
        battery_wh=np.array([[100.0, 150.0]]),
        visited=np.zeros((1, 6), bool) if visited is None else visited,
        subarea_data_bits=np.array([[2e11, 4e11, 6e11, 2e11, 2e11, 2e11]]),
        subarea_intensity=np.array([[200.0, 200.0, 200.0, 500.0, 200.0, 200.0]]),
        ger_available_hz=np.array([[4e12, 0.0, 8e12, 2e12]]),
    )


def test_subarea_mean_compute():
    # f_b: one GER each in cells 0–3, none in cells 4–5 (→ 0)
    f = _s24_full_view().subarea_mean_compute()
    assert f[0] == pytest.approx([4e12, 0.0, 8e12, 2e12, 0.0, 0.0])


def test_s24_area_costs_all_terms_by_hand():
    # Distances (max √(20000² + 10000²) = 22360.68, min 0 → divide by 22360.68):
    #   u0: [0, 10000, 20000, 10000, 14142.14, 22360.68] → [0, .447214, .894427, .447214, .632456, 1]
    #   u1: [20000, 10000, 0, 22360.68, 14142.14, 10000] → [.894427, .447214, 0, 1, .632456, .447214]
    # D_b (min 2e11, span 4e11):        [0, .5, 1, 0, 0, 0]
    # C_b (min 200, span 300):          [0, 0, 0, 1, 0, 0]
    # −e^rem: [−100, −150] (span 50):   u0 → 1, u1 → 0
    # −f_b: [−4, 0, −8, −2, 0, 0]e12 (min −8e12, span 8e12): [.5, 1, 0, .75, 1, 1]
    # u0: [0+0+0+1+.5, .447214+.5+1+1, .894427+1+1+0, .447214+1+1+.75, .632456+1+1, 1+1+1]
    #   = [1.5, 2.947214, 2.894427, 3.197214, 2.632456, 3.0]
    # u1: [.894427+.5, .447214+.5+1, 0+1+0, 1+1+.75, .632456+1, .447214+1]
    #   = [1.394427, 1.947214, 1.0, 2.75, 1.632456, 1.447214]
    cost = areas_mod.area_costs(_s24_full_view())
    assert cost.shape == (1, 2, 6)
    assert cost[0, 0] == pytest.approx([1.5, 2.947214, 2.894427, 3.197214, 2.632456, 3.0], rel=REL)
    assert cost[0, 1] == pytest.approx([1.394427, 1.947214, 1.0, 2.75, 1.632456, 1.447214], rel=REL)
    # Both UAVs' own best cells differ: u0 → 0 (1.5), u1 → 2 (1.0), total 2.5.
    assert areas_mod.select_areas(_s24_full_view()).tolist() == [[0, 2]]


def test_s24_renormalises_over_unvisited_candidates():
    # Cells 0 and 2 visited → candidates {1, 3, 4, 5}; every term is re-normalised over them.
    # Distance over candidates: u0 [10000, 10000, 14142.14, 22360.68], u1 [10000, 22360.68,
    #   14142.14, 10000]; min 10000, span 12360.68; 4142.14/12360.68 = .335106
    #   u0: [0, 0, .335106, 1];  u1: [0, 1, .335106, 0]
    # D_b [4, 2, 2, 2]e11 → [1, 0, 0, 0];  C_b [200, 500, 200, 200] → [0, 1, 0, 0]
    # −e^rem: u0 1, u1 0;  −f_b [0, −2e12, 0, 0] (min −2e12, span 2e12) → [1, 0, 1, 1]
    # u0 (cells 1, 3, 4, 5): [0+1+0+1+1, 0+0+1+1+0, .335106+1+1, 1+1+1] = [3, 2, 2.335106, 3]
    # u1:                     [0+1+0+0+1, 1+0+1+0+0, .335106+1, 0+1] = [2, 2, 1.335106, 1]
    # Best: u0 → 3 (2) + u1 → 5 (1) = 3 (next: u0 → 4 + u1 → 5 = 3.335)
    visited = np.array([[True, False, True, False, False, False]])
    view = _s24_full_view(visited)
    cost = areas_mod.area_costs(view)
    assert cost[0, 0, [1, 3, 4, 5]] == pytest.approx([3.0, 2.0, 2.335106, 3.0], rel=REL)
    assert cost[0, 1, [1, 3, 4, 5]] == pytest.approx([2.0, 2.0, 1.335106, 1.0], rel=REL)
    assert (cost[0, :, [0, 2]] > 1e5).all()  # visited columns carry the penalty
    assert areas_mod.select_areas(view).tolist() == [[3, 5]]


def test_s24_hungarian_beats_greedy_on_a_conflict():
    # Only the distance term varies (equal D, C, battery; all f_j = 0 → every span 0).
    # u0 at (7000, 5000), u1 at (1000, 5000): both are nearest to cell 0.
    #   u0 distances: [2000, 8000, 18000, 10198.04, 12806.25, 20591.26]
    #   u1 distances: [4000, 14000, 24000, 10770.33, 17204.65, 26000]
    #   min 2000, max 26000, span 24000:
    #   u0: [0, .25, .666667, .341585, .450260, .774636]
    #   u1: [.083333, .5, .916667, .365430, .633527, 1]
    # Greedy in UAV order: u0 → 0 (0), u1 → 3 (.365430): total .365430.
    # Optimal:  u0 → 1 (.25), u1 → 0 (.083333): total .333333.
    view = _tiny_view(uav_xy=np.array([[[7000.0, 5000.0], [1000.0, 5000.0]]]))
    cost = areas_mod.area_costs(view)
    assert cost[0, 0] == pytest.approx([0.0, 0.25, 0.666667, 0.341585, 0.450260, 0.774636], abs=1e-6)
    assert cost[0, 1] == pytest.approx([0.083333, 0.5, 0.916667, 0.365430, 0.633527, 1.0], abs=1e-6)
    assert areas_mod.select_areas(view).tolist() == [[1, 0]]


def test_s24_visited_never_chosen_while_enough_unvisited():
    # 300 deterministic random views; whenever ≥ U = 2 subareas are unvisited, both picks
    # are distinct and unvisited.
    rng = np.random.default_rng(1234)
    for _ in range(300):
        n_visited = int(rng.integers(0, 5))  # leaves 2..6 unvisited
        visited = np.zeros((1, 6), bool)
        visited[0, rng.choice(6, n_visited, replace=False)] = True
        view = _tiny_view(
            uav_xy=rng.uniform([0, 0], [30000, 20000], (1, 2, 2)),
            battery_wh=rng.uniform(0, 200, (1, 2)),
            visited=visited,
            subarea_data_bits=rng.uniform(1e11, 1e12, (1, 6)),
            subarea_intensity=rng.uniform(200, 500, (1, 6)),
            ger_available_hz=rng.uniform(0, 1e13, (1, 4)),
        )
        pick = areas_mod.select_areas(view)[0]
        assert pick[0] != pick[1]
        assert not visited[0, pick].any(), (visited, pick)


def test_s24_fewer_unvisited_than_uavs():
    # Only cell 4 is unvisited (1 < U = 2): the candidate matrix is then every column
    # (areas.py's documented reading), so the normalised costs are those of
    # test_s24_area_costs_all_terms_by_hand, plus 1e6 on the visited columns:
    #   cell 4: u0 2.632456, u1 1.632456;  u0 → cell 0 costs 1e6 + 1.5, u1 → cell 2 1e6 + 1.0
    # Options: u0 → 4 + u1 → 2 = 1e6 + 3.632456;  u1 → 4 + u0 → 0 = 1e6 + 3.132456 (best)
    visited = np.array([[True, True, True, True, False, True]])
    view = _s24_full_view(visited)
    cost = areas_mod.area_costs(view)
    assert cost[0, :, 4] == pytest.approx([2.632456, 1.632456], abs=1e-5)
    assert cost[0, 0, 0] == pytest.approx(1e6 + 1.5, abs=1e-5)
    assert cost[0, 1, 2] == pytest.approx(1e6 + 1.0, abs=1e-5)
    assert areas_mod.select_areas(view).tolist() == [[0, 4]]


def test_s24_visited_never_chosen_even_with_tiny_candidate_span():
    # Regression (found by this file against b424966, fixed in 005e268): candidates
    # {1, 3, 4, 5} have D_b = 2e11, 2e11, 2e11, 2e11 + 8 (span 8 bit); the visited cells 0
    # and 2 have D_b = 1e11, so their unclipped normalised D term would be
    # (1e11 − 2e11)/8 = −1.25e10, far below the +1e6 penalty. SPEC §8: 4 ≥ U = 2 unvisited
    # remain, so only unvisited cells may be chosen, and visited columns stay ≥ 1e6.
    visited = np.array([[True, False, True, False, False, False]])
    view = _tiny_view(visited=visited, subarea_data_bits=np.array([[1e11, 2e11, 1e11, 2e11, 2e11, 2e11 + 8]]))
    assert (areas_mod.area_costs(view)[0, :, [0, 2]] >= 1e6).all()
    pick = areas_mod.select_areas(view)[0]
    assert not visited[0, pick].any()


# =============================================================================
# geometry
# =============================================================================

DEFAULT_GRID = geometry.Grid(50000.0, 50000.0, 5, 3)  # cells 10000 × 16666.67 m


def test_default_grid_shape_matches_scenario():
    # B = 15 → 5 × 3 (SPEC §1); B = 50 → 10 × 5
    assert scenario.load("default").grid == (5, 3)
    assert scenario.grid_shape(50) == (10, 5)
    assert DEFAULT_GRID.count == 15


def test_grid_cell_of():
    # cell = row·5 + col, col = ⌊x/10000⌋, row = ⌊y/16666.67⌋, clipped to the zone:
    # (0, 0) → 0; (15000, 20000) → col 1, row 1 → 6; (49999, 49999) → 4 + 2·5 = 14;
    # (50000, 50000) on the far edge → clipped to 14; (−5, −5) → 0; (45000, 100) → 4;
    # (100, 16700) → row 1 → 5
    pts = np.array(
        [[0, 0], [15000, 20000], [49999, 49999], [50000, 50000], [-5, -5], [45000, 100], [100, 16700]], float
    )
    assert DEFAULT_GRID.cell_of(pts).tolist() == [0, 6, 14, 14, 0, 4, 5]


def test_grid_centres_and_bounds():
    # cell 0: lo (0, 0), hi (10000, 16666.67), centre (5000, 8333.33)
    # cell 7 (col 2, row 1): lo (20000, 16666.67), hi (30000, 33333.33), centre (25000, 25000)
    # cell 14 (col 4, row 2): centre (45000, 41666.67)
    lo, hi = DEFAULT_GRID.bounds()
    c = DEFAULT_GRID.centres()
    assert lo.shape == hi.shape == c.shape == (15, 2)
    assert lo[0] == pytest.approx([0, 0]) and hi[0] == pytest.approx([10000, 16666.667])
    assert lo[7] == pytest.approx([20000, 16666.667]) and hi[7] == pytest.approx([30000, 33333.333])
    assert c[0] == pytest.approx([5000, 8333.333])
    assert c[7] == pytest.approx([25000, 25000])
    assert c[14] == pytest.approx([45000, 41666.667])
    # every centre lies in its own cell
    assert DEFAULT_GRID.cell_of(c).tolist() == list(range(15))


def test_circle_entry_hand_cases():
    # Disc at (0, 0), r = 5.
    #   (−10, 0) → (10, 0): enters at x = −5 (t = 5/20 = .25), leaves at x = 5 (t = .75)
    #   (−10, 6) → (10, 6): passes 6 > 5 away → no hit
    #   (−10, 0) → (−6, 0): stops short (t would be 1.25) → no hit
    #   (0, 0) → (10, 0): starts inside → t_in = 0, leaves at x = 5 (t = .5)
    #   zero-length at (1, 1) (inside) → hit;  zero-length at (6, 0) → no hit
    p0 = np.array([[-10, 0], [-10, 6], [-10, 0], [0, 0], [1, 1], [6, 0]], float)[:, None, :]
    p1 = np.array([[10, 0], [10, 6], [-6, 0], [10, 0], [1, 1], [6, 0]], float)[:, None, :]
    centre = np.zeros((6, 1, 2))
    radius = np.full((6, 1), 5.0)
    hit, t_in, t_out = geometry.circle_entry(p0, p1, centre, radius)
    assert hit[:, 0].tolist() == [True, False, False, True, True, False]
    assert t_in[0, 0] == pytest.approx(0.25) and t_out[0, 0] == pytest.approx(0.75)
    assert t_in[3, 0] == pytest.approx(0.0) and t_out[3, 0] == pytest.approx(0.5)


def _hits(p0, p1, height, centre=(0.0, 0.0), radius=10.0):
    return bool(
        geometry.segment_hits_cylinders(
            np.array(p0, float),
            np.array(p1, float),
            np.array([centre], float),
            np.array([radius]),
            np.array([height], float),
        )[0]
    )


def test_segment_hits_cylinders_hand_cases():
    # Cylinder at (0, 0), radius 10.
    # Level segment at z = 50 over a 20 m cylinder → passes over: no hit
    assert not _hits((-100, 0, 50), (100, 0, 50), 20.0)
    # ... over a 100 m cylinder → through it: hit
    assert _hits((-100, 0, 50), (100, 0, 50), 100.0)
    # ... 20 m to the side of the 100 m cylinder (radius 10) → misses sideways
    assert not _hits((-100, 20, 50), (100, 20, 50), 100.0)
    # Descending UAV (−100, 0, 50) → GER (100, 0, 0.5): z = 50 − 49.5 t; the disc spans
    # t ∈ [.45, .55] → z from 27.725 down to 22.775. Cylinder 20 m: 22.775 > 20 → no hit;
    # cylinder 25 m: 22.775 ≤ 25 → hit.
    assert not _hits((-100, 0, 50), (100, 0, 0.5), 20.0)
    assert _hits((-100, 0, 50), (100, 0, 0.5), 25.0)
    # Vertical segments at (5, 0) (inside the footprint), cylinder 50 m:
    #   z 10 → 200 crosses the solid → hit;  z 60 → 200 stays above → no hit
    assert _hits((5, 0, 10), (5, 0, 200), 50.0)
    assert not _hits((5, 0, 60), (5, 0, 200), 50.0)
    # Vertical segment at (20, 0), outside the footprint → no hit
    assert not _hits((20, 0, 10), (20, 0, 200), 50.0)
    # Level segment underground (z = −20) through the footprint: the solid is 0 ≤ z ≤ 100
    # → no hit; the same segment at z = 0 touches the solid's base → hit
    assert not _hits((-100, 0, -20), (100, 0, -20), 100.0)
    assert _hits((-100, 0, 0), (100, 0, 0), 100.0)


def test_line_of_sight():
    # Two cylinders on the path (−100, 0, 50) → (100, 0, 50): (−50, 0) 20 m (under) and
    # (50, 0) 80 m (through) → blocked; without the tall one → clear.
    centre = np.array([[-50.0, 0.0], [50.0, 0.0]])
    r = np.array([10.0, 10.0])
    p0, p1 = np.array([-100.0, 0.0, 50.0]), np.array([100.0, 0.0, 50.0])
    assert not geometry.line_of_sight(p0, p1, centre, r, np.array([20.0, 80.0]))
    assert geometry.line_of_sight(p0, p1, centre, r, np.array([20.0, 40.0]))


def _seg_point_distance(a, b, p):
    """Shortest distance from point p to segment a–b (test's own helper)."""
    a, b, p = (np.asarray(v, float) for v in (a, b, p))
    d = b - a
    dd = float(d @ d)
    t = 0.0 if dd == 0 else min(max(float((p - a) @ d) / dd, 0.0), 1.0)
    return float(np.linalg.norm(a + t * d - p))


def _plan(start, goal, centres, radii, blocking):
    return geometry.plan_path(
        np.array([[start]], float),
        np.array([[goal]], float),
        np.array([[centres]], float),
        np.array([[radii]], float),
        np.array([[blocking]], bool),
    )[0, 0]


def test_plan_path_straight_when_nothing_blocks():
    # Nothing on the line, or the solid on it is not taller than H: straight, [s, s, s, g]
    expect = [[0, 0], [0, 0], [0, 0], [1000, 0]]
    assert _plan((0, 0), (1000, 0), [(500, 300)], [100.0], [True]).tolist() == expect
    assert _plan((0, 0), (1000, 0), [(500, 0)], [100.0], [False]).tolist() == expect


def test_plan_path_detours_round_a_blocking_disc():
    # start (0, 0), goal (1000, 0), disc at (500, 0), r = 100, blocking.
    # dn = (1, 0), normal = (0, 1), side: (start − c)·normal = 0 → +1; half = 1.05·100 = 105:
    #   w1 = (500 − 105, 105) = (395, 105), w2 = (605, 105)
    # Clearances: (0,0)–(395,105) is nearest (500,0) at its end, √(105² + 105²) = 148.5 > 100;
    # the middle leg is at y = 105 > 100; the last mirrors the first.
    path = _plan((0, 0), (1000, 0), [(500, 0)], [100.0], [True])
    assert path == pytest.approx(np.array([[0, 0], [395, 105], [605, 105], [1000, 0]]))
    for k in range(3):
        assert _seg_point_distance(path[k], path[k + 1], (500, 0)) > 100.0


def test_plan_path_detours_on_the_side_of_the_line():
    # start (0, −10), goal (1000, −10): the line passes south of the centre (500, 0):
    # (start − c)·normal = (−500, −10)·(0, 1) = −10 → side −1 → corners (395, −105), (605, −105)
    path = _plan((0, -10), (1000, -10), [(500, 0)], [100.0], [True])
    assert path == pytest.approx(np.array([[0, -10], [395, -105], [605, -105], [1000, -10]]))
    for k in range(3):
        assert _seg_point_distance(path[k], path[k + 1], (500, 0)) > 100.0


def test_plan_path_cut_before_a_second_disc():
    # As the detour case, plus a second blocking disc at (500, 105), r = 100, lying on the
    # detour (the straight line at y = 0 is 105 > 100 from it, so the first block is (500, 0)).
    # Leg (0,0)–(395,105): nearest point to (500,105) is its end, 105 away → clear.
    # Leg (395,105)–(605,105) enters the second disc at x = 400: t = 5/210 = .0238095;
    # cut at t − 1e−3 = .0228095 → x = 395 + .0228095·210 = 399.79; later vertices collapse.
    path = _plan((0, 0), (1000, 0), [(500, 0), (500, 105)], [100.0, 100.0], [True, True])
    assert path == pytest.approx(np.array([[0, 0], [395, 105], [399.79, 105], [399.79, 105]]), abs=1e-6)
    for k in range(3):
        for c in [(500, 0), (500, 105)]:
            assert _seg_point_distance(path[k], path[k + 1], c) >= 100.0


def test_path_lengths_and_point_at():
    # Polyline (0,0) → (3,4) → (3,10): segment lengths 5 and 6 → cumulative [0, 5, 11]
    # s = 2.5 → (1.5, 2);  s = 8 → (3, 7);  s = 11 → (3, 10)
    path = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 10.0]])
    cum = geometry.path_lengths(path)
    assert cum.tolist() == pytest.approx([0.0, 5.0, 11.0])
    pts = geometry.point_at(path, cum, np.array([2.5, 8.0, 11.0]))
    assert pts == pytest.approx(np.array([[1.5, 2.0], [3.0, 7.0], [3.0, 10.0]]))


# =============================================================================
# §9 action decoding, S26
# =============================================================================


def test_s26_masked_slot_never_chosen():
    # K = 3, mask [T, F, T]; x₀ = [0.2, 0.9, 0.1, −0.5, 0.6]: the masked slot 1 has the top
    # score 0.9 but is skipped → best valid is slot 0 (0.2); ς = (0.6 + 1)/2 = 0.8
    mask = np.array([[[True, False, True]]])
    d = decode_action(np.array([[[0.2, 0.9, 0.1, -0.5, 0.6]]]), mask)
    assert d.target.tolist() == [[0]]
    assert d.local_share[0, 0] == pytest.approx(0.8)


def test_s26_airship_and_share_bounds():
    # x₀ = [−0.9, 1.0, −0.8, −0.3, −1.0], mask [T, F, T]: valid scores −0.9, −0.8, airship −0.3
    #   → airship (index K = 3); ς = (−1 + 1)/2 = 0
    # x₀ = [1, 1, 1, −1, 1.5], all GERs masked → only the airship is valid → 3;
    #   the share input is clipped to 1 → ς = (1 + 1)/2 = 1
    # x₀ = [0.3, −0.2, 0.5, 0.4, 0.0], all valid → slot 2 (0.5); ς = 0.5
    mask = np.array([[[True, False, True], [False, False, False], [True, True, True]]])
    x = np.array([[[-0.9, 1.0, -0.8, -0.3, -1.0], [1.0, 1.0, 1.0, -1.0, 1.5], [0.3, -0.2, 0.5, 0.4, 0.0]]])
    d = decode_action(x, mask)
    assert d.target.tolist() == [[3, 3, 2]]
    assert d.local_share[0] == pytest.approx([0.0, 1.0, 0.5])


def test_s26_encode_decision_round_trip():
    # K_max = 3 → action size 3 + 2 = 5. Decision: u0 → GER slot 0 with ς = 0.25,
    # u1 → airship (3) with ς = 1, u2 → GER slot 2 with ς = 0.6.
    #   u0: [1, −1, −1, −1, 2·0.25 − 1 = −0.5];  u1: [−1, −1, −1, 1, 1];  u2: [−1, −1, 1, −1, 0.2]
    assert action_size(3) == 5
    dec = Decision(np.array([[0, 3, 2]]), np.array([[0.25, 1.0, 0.6]]))
    x = encode_decision(dec, 3)
    assert x[0] == pytest.approx(np.array([[1, -1, -1, -1, -0.5], [-1, -1, -1, 1, 1], [-1, -1, 1, -1, 0.2]]))
    back = decode_action(x, np.ones((1, 3, 3), bool))
    assert back.target.tolist() == [[0, 3, 2]]
    assert back.local_share[0] == pytest.approx([0.25, 1.0, 0.6])
