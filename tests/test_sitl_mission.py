"""The SITL's rescue world over real UDP with a pymavlink client: the GER gateway and the
airship, offload commands executed with `sitl.model`'s equations, MAVLink 2 signing.

Every test starts an in-process `Fleet` with the `tiny` scenario on free ports and listens
where the systems send their API links (UAV i: P + i, gateway: P − 10, airship: P − 9).
"""

from __future__ import annotations

import math
import select
import time

import numpy as np
import pytest
from peers import MavPeer

from mavlink_bridge.contract import AIRSHIP_SYSID, GATEWAY_SYSID, PAYLOAD_COMPID
from mavlink_bridge.dialect import rescue as mavlink
from mavlink_bridge.signing import enable_signing, signing_key
from sitl.fleet import Fleet
from sitl.model import channel, latency
from sitl.model import scenario as scenario_mod
from sitl.model.world import World, link_gain, uav_start_positions
from sitl.vehicle import FORCE_MAGIC

pytestmark = pytest.mark.interop

SCN = scenario_mod.load("tiny")


class Client:
    """A `MavPeer` per system link, bound where the system sends, each parsing without the key. One
    encoder (signing with `key`) packs what is sent; a frame goes to the address of the component it
    is addressed to (a UAV's payload has its own socket)."""

    def __init__(self, base: int, key: bytes | None = None, src: int = 250):
        ports = [("gateway", base - 10), ("airship", base - 9)] + [(f"uav{i}", base + i) for i in range(SCN.uav.count)]
        self.links = {name: MavPeer(port, sysid=src) for name, port in ports}
        self.enc = mavlink.MAVLink(None, src, 190)
        self.history: list = []
        if key is not None:
            enable_signing(self.enc, key, sign_outgoing=True)

    def close(self):
        for p in self.links.values():
            p.close()

    def address(self, link: str, compid: int = 1):
        """Where component `compid` of the link's system last sent from, or None."""
        return {c: addr for (_, c), addr in self.links[link].heard.items()}.get(compid)

    def pump(self, seconds: float, want=None) -> list:
        """Receive for up to `seconds`; returns (link, msg) pairs; stops early when want(msgs) is true."""
        got = []
        deadline = time.monotonic() + seconds
        by_sock = {p.sock: name for name, p in self.links.items()}
        while time.monotonic() < deadline:
            ready, _, _ = select.select(list(by_sock), [], [], 0.05)
            for s in ready:  # drain every ready socket: no backlog builds up behind the streams
                name = by_sock[s]
                for m in self.links[name].drain():
                    got.append((name, m))
                    self.history.append((name, m))
            if want is not None and want(got):
                break
        return got

    def send(self, link: str, msg) -> None:
        addr = self.address(link, getattr(msg, "target_component", 1) or 1)
        assert addr is not None, f"no frame from {link} yet"
        self.links[link].send_raw(msg.pack(self.enc), addr)


@pytest.fixture
def sitl(port_block):
    made = []

    def make(**kw):
        base = port_block(above=4, below=10)
        client = Client(base, kw.pop("client_key", None))
        fleet = Fleet(
            SCN.uav.count,
            speedup=kw.pop("speedup", 50.0),
            base_port=base,
            gcs=None,
            homes=[tuple(p) for p in uav_start_positions(SCN)],
            scenario=SCN,
            seed=3,
            **kw,
        )
        fleet.start()
        made.append((fleet, client))
        client.pump(1.5, lambda got: {n for n, _ in got} >= set(client.links))
        return fleet, client

    yield make
    for fleet, client in made:
        fleet.stop()
        client.close()


def _types(got, link):
    return {m.get_type() for n, m in got if n == link}


def test_gateway_and_airship_identities_and_streams(sitl):
    fleet, c = sitl()
    c.pump(
        3.0,
        lambda g: (
            {m.get_srcSystem() for _, m in c.history if m.get_type() == "HEARTBEAT"}
            >= {1, 2, GATEWAY_SYSID, AIRSHIP_SYSID}
            and sum(m.get_type() == "RESCUE_OBSTACLE" for _, m in c.history) >= SCN.obstacles.count
        ),
    )
    got = c.history
    hb = {m.get_srcSystem(): m for _, m in got if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1}
    assert hb[GATEWAY_SYSID].type == mavlink.MAV_TYPE_GROUND_ROVER
    assert hb[AIRSHIP_SYSID].type == mavlink.MAV_TYPE_AIRSHIP
    assert {hb[s].autopilot for s in (1, 2, GATEWAY_SYSID, AIRSHIP_SYSID)} == {mavlink.MAV_AUTOPILOT_PX4}
    world = World(SCN, 1, 3)
    gers = {m.ger_id: m for n, m in got if m.get_type() == "RESCUE_GER_STATUS"}
    assert set(gers) == set(range(SCN.ger.count))
    for j, m in gers.items():  # the gateway reports world 0 of the seed, exactly
        assert (m.x, m.y) == tuple(world.ger_xy[0, j]) and m.available_hz == world.ger_available_hz[0, j]
        assert m.slot == 0 and m.subarea == world.ger_cell[j]
    subs = {m.subarea: m for _, m in got if m.get_type() == "RESCUE_SUBAREA"}
    assert [subs[b].data_bits for b in range(world.grid.count)] == list(world.data_bits[0])
    assert "GLOBAL_POSITION_INT" in _types(got, "airship")
    st = [m for _, m in got if m.get_type() == "RESCUE_UAV_STATE" and m.get_srcSystem() == 1][-1]
    assert (st.x, st.y) == tuple(world.start_xy[0]) and st.tx_power_w == world.tx_power[0, 0]
    # the command protocol on the gateway: exactly one ACK each
    c.send(
        "gateway",
        c.enc.command_long_encode(
            GATEWAY_SYSID,
            1,
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            0,
            mavlink.MAVLINK_MSG_ID_RESCUE_SLOT_STATUS,
            0,
            0,
            0,
            0,
            0,
            0,
        ),
    )
    c.send("gateway", c.enc.command_long_encode(GATEWAY_SYSID, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0))
    got = c.pump(2.0, lambda g: sum(m.get_type() == "COMMAND_ACK" for _, m in g) >= 2)
    acks = [m for n, m in got if m.get_type() == "COMMAND_ACK"]
    assert sorted((a.command, a.result) for a in acks) == sorted(
        [
            (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_ACCEPTED),
            (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_UNSUPPORTED),
        ]
    )


def _offload(c, uav: int, task: int, slot=0, area=0, kind=mavlink.RESCUE_TARGET_AIRSHIP, cand=None, ger=-1, share=0.0):
    cand = SCN.k_max if cand is None else cand
    c.send(
        f"uav{uav}",
        c.enc.rescue_offload_command_encode(uav + 1, PAYLOAD_COMPID, task, slot, area, kind, cand, ger, share),
    )


def _results(c, n, seconds=20.0):
    got = c.pump(seconds, lambda g: sum(m.get_type() == "RESCUE_OFFLOAD_RESULT" for _, m in g) >= n)
    return {m.task_id: m for _, m in got if m.get_type() == "RESCUE_OFFLOAD_RESULT"}


def test_bad_offload_commands_are_rejected_at_once(sitl):
    fleet, c = sitl()
    _offload(c, 0, 1, slot=5)  # not the current slot
    _offload(c, 0, 2, share=1.5)  # share outside [0, 1]
    _offload(c, 0, 3, area=SCN.subareas.count)  # no such subarea
    padded = int(np.nonzero((World(SCN, 1, 3).cell_gers < 0).any(axis=1))[0][0])
    _offload(c, 0, 4, area=padded, kind=mavlink.RESCUE_TARGET_GER, cand=SCN.k_max - 1)  # a padded GER slot
    res = _results(c, 4)
    assert set(res) == {1, 2, 3, 4}
    assert {r.result for r in res.values()} == {mavlink.RESCUE_RESULT_REJECTED}
    assert fleet.rescue_world.world.slot == 0 and not fleet.rescue_world.tasks


def _hover(fleet, c):
    """Arm and take off every UAV to H over MAVLink; wait until they hold there."""
    for i, v in enumerate(fleet.vehicles):
        c.send(
            f"uav{i}",
            c.enc.command_long_encode(
                v.sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, FORCE_MAGIC, 0, 0, 0, 0, 0
            ),
        )
        c.send(
            f"uav{i}",
            c.enc.command_long_encode(
                v.sysid,
                1,
                mavlink.MAV_CMD_NAV_TAKEOFF,
                0,
                0,
                0,
                0,
                math.nan,
                math.nan,
                math.nan,
                SCN.zone.origin_alt_m + SCN.uav.altitude_m,
            ),
        )  # AMSL
    deadline = time.monotonic() + 10
    while not all(abs(v.pos[2] - SCN.uav.altitude_m) < 1e-6 for v in fleet.vehicles):
        c.pump(0.1)
        assert time.monotonic() < deadline, [v.pos for v in fleet.vehicles]


def test_offload_result_equals_the_slot_model_for_the_same_geometry(sitl):
    """Two UAVs hover at their starts; one offloads to the airship, one to a GER of its area.
    The result's latency parts equal the slot model's equations at that geometry with the
    slot's channel draws; then the slot is committed."""
    fleet, c = sitl(lockstep=True, speedup=400.0)
    _hover(fleet, c)
    world = World(SCN, 1, 3)
    ger = int(np.argmin(np.linalg.norm(world.ger_xy[0] - world.start_xy[1], axis=-1)))  # uav1's nearest
    area_ger = int(world.ger_cell[ger])
    assert world.cell_gers[area_ger, 0] == ger
    _offload(c, 0, 11, area=2, share=0.25)  # airship
    _offload(c, 1, 12, area=area_ger, kind=mavlink.RESCUE_TARGET_GER, cand=0, ger=ger, share=0.5)
    res = _results(c, 2)
    assert set(res) == {11, 12}
    view, draws = world.view(), world.realised_draws()
    for u, task, area, share, airship in ((0, 11, 2, 0.25, True), (1, 12, area_ger, 0.5, False)):
        r = res[task]
        tx = np.array([[[[*world.start_xy[u], SCN.uav.altitude_m]]]])
        cand = SCN.k_max if airship else 0
        rx = (
            np.asarray(SCN.airship_xyz, float)[None, None, None]
            if airship
            else np.array([[[[*world.ger_xy[0, ger], SCN.ger.height_m]]]])
        )
        d = draws.gather(np.full((1, SCN.uav.count, 1), cand))
        d = type(d)(*(a[:, u : u + 1] for a in (d.fading_los, d.fading_nlos, d.shadow_los_db, d.shadow_nlos_db)))
        gain = link_gain(view, tx, rx, d, always_los=airship)[0, 0, 0]
        bw = SCN.airship.bandwidth_hz if airship else world.bandwidth[0, u]  # one airship user: n_g = 1
        rate = channel.rate(bw, world.tx_power[0, u], gain, channel.dbm_to_w(SCN.channel.noise_dbm))
        data, c_b = world.data_bits[0, area], world.intensity[0, area]
        remote = SCN.airship.compute_hz if airship else world.ger_available_hz[0, ger]
        t_tran = latency.transmission_time(share, data, rate)
        t_comp = latency.remote_compute_time(share, data, c_b, remote)
        t_loc = latency.local_time(share, data, c_b, SCN.uav.compute_hz)
        assert r.served_by == (mavlink.RESCUE_TARGET_AIRSHIP if airship else mavlink.RESCUE_TARGET_GER)
        assert r.t_tran == pytest.approx(t_tran, rel=1e-9)
        assert r.t_comp == pytest.approx(t_comp, rel=1e-12)
        assert r.t_local == pytest.approx(t_loc, rel=1e-12)
        want = latency.completion_time(t_loc, latency.remote_time(t_tran, t_comp), SCN.episode.latency_mode)
        assert r.latency == pytest.approx(want, rel=1e-9)
        assert r.e_tran == pytest.approx(world.tx_power[0, u] * t_tran, rel=1e-9)
    deadline = time.monotonic() + 5
    while fleet.rescue_world.world.slot != 1:  # committed: slot 1 announced
        c.pump(0.1)
        assert time.monotonic() < deadline
    used = fleet.rescue_world.world.energy_used_wh[0]
    assert (used > 0).all()
    # a repeated command (the controller re-sends when a result is lost) gets the same result, no new task
    _offload(c, 0, 11, area=2, share=0.25)
    again = _results(c, 1)
    assert again[11].result == res[11].result and again[11].latency == res[11].latency
    assert fleet.rescue_world.world.slot == 1 and not fleet.rescue_world.tasks
    is_bat = lambda n, m: n == "uav0" and m.get_type() == "BATTERY_STATUS" and m.energy_consumed > 0  # noqa: E731
    got = c.pump(5.0, lambda g: any(is_bat(n, m) for n, m in g))
    bat = [m for n, m in got if is_bat(n, m)][-1]
    assert bat.energy_consumed == round(used[0] * 36.0)  # hJ


def test_signing_rejects_unsigned_and_wrongly_signed_commands(sitl):
    key = signing_key("correct horse battery staple")
    fleet, c = sitl(signing_key=key)
    uav = fleet.vehicles[0]

    def arm(enc):
        return enc.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, FORCE_MAGIC, 0, 0, 0, 0, 0)

    c.send("uav0", arm(c.enc))  # unsigned
    wrong = mavlink.MAVLink(None, 250, 190)
    enable_signing(wrong, signing_key("wrong"), sign_outgoing=True)
    c.links["uav0"].send_raw(arm(wrong).pack(wrong), c.address("uav0"))
    # an unsigned read-only request is still answered (a GCS without the key can watch)
    c.send("uav0", c.enc.param_request_read_encode(1, 1, b"MIS_TAKEOFF_ALT", -1))
    got = c.pump(2.0, lambda g: any(m.get_type() == "PARAM_VALUE" for _, m in g))
    assert any(m.get_type() == "PARAM_VALUE" for _, m in got)
    assert not any(m.get_type() == "COMMAND_ACK" for _, m in got) and not uav.armed
    assert uav.rx_rejected_unsigned == 2
    # telemetry is signed and readable by a parser without the key
    beats = [m for n, m in c.history if n == "uav0" and m.get_type() == "HEARTBEAT"]
    assert beats and all(m.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED for m in beats)
    signed = mavlink.MAVLink(None, 250, 190)
    enable_signing(signed, key, sign_outgoing=True)
    c.links["uav0"].send_raw(arm(signed).pack(signed), c.address("uav0"))
    got = c.pump(2.0, lambda g: any(m.get_type() == "COMMAND_ACK" for _, m in g))
    acks = [m for _, m in got if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [mavlink.MAV_RESULT_ACCEPTED] and uav.armed
    assert uav.rx_rejected_unsigned == 2


class _Sink:
    """Stands in for a node's UDP socket: keeps what the node sends."""

    def __init__(self):
        self.sent: list = []

    def sendto(self, data, addr) -> int:
        self.sent.append(data)
        return len(data)


def test_every_system_kind_serves_streams_and_commands_with_the_same_rules(port_block):
    """SET_MESSAGE_INTERVAL, REQUEST_MESSAGE and unknown commands on a UAV, the gateway and the
    airship, through each node's whole receive path: one ACK per command, the same rules, each
    kind's shortest interval."""
    fleet = Fleet(
        SCN.uav.count,
        base_port=port_block(above=SCN.uav.count, below=10),
        gcs=None,
        homes=[tuple(p) for p in uav_start_positions(SCN)],
        scenario=SCN,
        seed=3,
    )
    gcs = mavlink.MAVLink(None, 250, 190)
    hb = mavlink.MAVLINK_MSG_ID_HEARTBEAT
    try:
        kinds = {
            "uav": (fleet.vehicles[0], 0.01),
            "airship": (fleet.rescue_world.airship, 0.01),
            "ger-gateway": (fleet.rescue_world.gateway, 0.01),
        }
        for name, (node, shortest) in kinds.items():
            assert node.NAME == name
            node.sock = sink = _Sink()

            def command(cmd, p1=0.0, p2=0.0):
                sink.sent.clear()
                node.on_datagram(
                    gcs.command_long_encode(node.sysid, 1, cmd, 0, p1, p2, 0, 0, 0, 0, 0).pack(gcs), ("127.0.0.1", 9)
                )
                parser = mavlink.MAVLink(None, 250, 190)
                out = [m for data in sink.sent for m in parser.parse_buffer(data) or []]
                acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
                assert len(acks) == 1 and acks[0].command == cmd, (name, out)
                return acks[0].result, [m.get_type() for m in out]

            interval = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            assert command(interval, hb, 200_000)[0] == mavlink.MAV_RESULT_ACCEPTED
            assert node.telemetry.interval(hb) == pytest.approx(0.2)
            assert command(interval, hb, 1)[0] == mavlink.MAV_RESULT_ACCEPTED
            assert node.telemetry.interval(hb) == shortest
            assert command(interval, hb, -1)[0] == mavlink.MAV_RESULT_ACCEPTED
            assert node.telemetry.interval(hb) == 0.0
            assert command(interval, hb, 0)[0] == mavlink.MAV_RESULT_ACCEPTED
            assert node.telemetry.interval(hb) == pytest.approx(1.0)  # the default, 1 Hz
            assert command(interval, hb, -5)[0] == mavlink.MAV_RESULT_DENIED
            assert command(interval, hb, float("nan"))[0] == mavlink.MAV_RESULT_DENIED
            assert command(interval, 999_999, 100_000)[0] == mavlink.MAV_RESULT_DENIED
            assert node.telemetry.interval(hb) == pytest.approx(1.0)
            assert command(mavlink.MAV_CMD_REQUEST_MESSAGE, hb) == (
                mavlink.MAV_RESULT_ACCEPTED,
                ["COMMAND_ACK", "HEARTBEAT"],
            )
            assert command(mavlink.MAV_CMD_REQUEST_MESSAGE, 999_999)[0] == mavlink.MAV_RESULT_DENIED
            assert command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500)[0] == mavlink.MAV_RESULT_UNSUPPORTED
            assert node.acks_sent == node.commands_received == 10
            node.sock = None
    finally:
        fleet.rescue_world.scene.close()


def test_rescue_payload_runs_on_a_component_of_its_own():
    """The payload needs a link, a stream table and the UAV's position only: on a bare node as
    component 191 (as it would sit beside a real PX4) it answers offload commands addressed to it,
    streams nothing without a rescue world, and records the track from the position."""
    from sitl.clock import SimClock
    from sitl.payload import RescuePayload
    from sitl.services import MavNode, StreamServer

    compid = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    node = MavNode(1, clock=SimClock(), targets=[], compid=compid)
    telemetry = StreamServer(node, {})
    pos = np.array([10.0, 20.0, 30.0])
    payload = RescuePayload(node, telemetry, position=lambda: pos)
    node.sock = sink = _Sink()
    gcs = mavlink.MAVLink(None, 250, 190)
    for target in (1, compid):  # the autopilot's component is not the payload's
        node.on_datagram(
            gcs.rescue_offload_command_encode(
                1, target, 7, 0, 0, mavlink.RESCUE_TARGET_AIRSHIP, SCN.k_max, -1, 0.5
            ).pack(gcs),
            ("127.0.0.1", 9),
        )
    parser = mavlink.MAVLink(None, 250, 190)
    out = [m for data in sink.sent for m in parser.parse_buffer(data) or []]
    assert [(m.get_type(), m.get_srcComponent(), m.task_id, m.result) for m in out] == [
        ("RESCUE_OFFLOAD_RESULT", compid, 7, mavlink.RESCUE_RESULT_REJECTED)
    ]
    assert telemetry.interval(mavlink.MAVLINK_MSG_ID_RESCUE_UAV_STATE) == pytest.approx(0.5)
    assert telemetry.build_all(mavlink.MAVLINK_MSG_ID_RESCUE_UAV_STATE) == []
    payload.sample()
    pos[0] = 11.0
    payload.sample()
    payload.sample()
    assert payload.track.points == [(10.0, 20.0), (11.0, 20.0)]
    payload.new_leg()
    assert payload.track.points == [(11.0, 20.0)]
