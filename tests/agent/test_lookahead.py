"""Multi-vehicle look-ahead in the agent: the law of platoon.agent.feedforward's docstring, the
keys an agent subscribes to (real Zenoh), and a far vehicle that goes quiet."""

from __future__ import annotations

import math
import time

import msgspec
import pytest

from platoon.agent.controller import AheadTerm, UpperController, UpperParams
from platoon.agent.core import bsm_sources
from platoon.config import to_toml
from platoon.sim.config import SimConfig
from platoon.sim.world.world import agent_config, listeners
from platoon.v2v.link import V2VLink, bsm_key
from platoon.v2v.neighbours import NeighbourTable
from platoon.v2v.pki import make_platoon_pki
from platoon.v2v.security import Verifier
from platoon.v2v.zenoh_io import ZenohOptions, free_tcp_port, open_session

DT = 0.01
H, S0, V = 0.6, 2.0, 20.0


def controller() -> UpperController:
    c = UpperController(UpperParams(), DT)
    c.start_moving(V, 0.0, formed=True)
    return c


def test_far_terms_follow_the_documented_law() -> None:
    """One step from a_des = 0, formed start (full weights at once), a small braking demand
    (inside the braking rate limit, so the law itself shows): a_des = kP e_fb + kD de_fb + F(u)
    with F at its steady state u for the first input (feedforward module's docstring), each
    term computed here from the law's symbols."""
    p = UpperParams()
    gap = S0 + H * V - 0.01  # e_1 = -0.01 m
    rr, a_own, a_pred = -0.002, 0.0, -0.004
    # The vehicle two ahead: its two gaps sum to 2 (S0 + H V) - 0.03 m, 0.004 m/s slower.
    far = AheadTerm(5, 2, 2 * (S0 + H * V) - 0.03, V - 0.004, 0.002)
    wx, wv, wa = p.lookahead_position_weight, p.lookahead_speed_weight, p.lookahead_accel_weight
    e = (1 - wx) * -0.01 + wx * (-0.03 / 2)
    e_rate = (1 - wv) * rr + wv * (-0.004 / 2)
    u = (1 - wa) * a_pred + wa * 0.002
    want = p.wk_radps**2 * e + p.wk_radps * e_rate + u
    assert -p.jerk_down_mps3 * DT < want < 0.0
    got = controller().step(gap, rr, V, a_own, a_pred, [far])
    assert got == pytest.approx(want, abs=1e-12)
    # Without the far vehicle: the predecessor-only law.
    alone = controller().step(gap, rr, V, a_own, a_pred)
    assert alone == pytest.approx(p.wk_radps**2 * -0.01 + p.wk_radps * rr + a_pred, abs=1e-12)
    assert abs(got - alone) > 1e-3


def test_a_far_vehicle_that_goes_quiet_drops_its_terms_not_cacc() -> None:
    """Steady following, then the far BSM stops: CACC stays on, the output is the
    predecessor-only law's at once; when it returns, its weight fades in over ff_fade_s."""
    gap = S0 + H * V + 0.05
    far = AheadTerm(5, 2, 2 * (S0 + H * V) + 0.3, V, 0.0)  # it says: 0.15 m per gap too far
    ref, c = controller(), controller()
    for _ in range(50):
        a_ref = ref.step(gap, 0.0, V, 0.0, 0.0)
        a_la = c.step(gap, 0.0, V, 0.0, 0.0, [far])
    p = UpperParams()
    assert a_ref == pytest.approx(p.wk_radps**2 * 0.05)
    # the far spacing error pulls it forward: kP (0.1 x 0.05 + 0.9 x 0.15)
    assert c.mode == "cacc" and a_la == pytest.approx(p.wk_radps**2 * 0.14)
    a_quiet = c.step(gap, 0.0, V, 0.0, 0.0, [])
    assert c.mode == "cacc"
    # From here on it is the predecessor-only law (it only moves towards it, rate-limited down).
    assert a_quiet < a_la
    for _ in range(100):
        a_quiet = c.step(gap, 0.0, V, 0.0, 0.0, [])
        a_ref = ref.step(gap, 0.0, V, 0.0, 0.0)
    assert a_quiet == pytest.approx(a_ref, abs=1e-9)
    c.step(gap, 0.0, V, 0.0, 0.0, [far])
    assert c._far_weight == pytest.approx(DT / UpperParams().ff_fade_s)  # fading in again


def test_non_finite_far_input_gives_the_safe_output() -> None:
    c = controller()
    c.a_des_mps2 = -1.0
    bad = AheadTerm(5, 2, math.nan, V, 0.0)
    assert c.step(S0 + H * V, 0.0, V, 0.0, 0.0, [bad]) == -1.0  # a brake is held


@pytest.mark.parametrize(
    ("topology", "vehicle", "sources"),
    [("preds", 1, [0]), ("preds", 2, [1, 0]), ("preds", 4, [3, 2]), ("pred+leader", 4, [3, 0])],
)
def test_the_world_names_each_cars_sources(topology: str, vehicle: int, sources: list[int]) -> None:
    cfg = SimConfig(vehicles=5, lookahead=2, lookahead_topology=topology)  # type: ignore[arg-type]
    assert bsm_sources(agent_config(cfg, vehicle)) == sources
    assert bsm_sources(agent_config(cfg, 0)) == []
    # The in-process radio sends each sender's BSMs to exactly the cars that name it.
    lst = listeners(cfg)
    assert all((vehicle in lst[s]) == (s in sources) for s in range(5))


@pytest.mark.realtime
def test_agent_with_r2_subscribes_to_exactly_its_keys_on_real_zenoh() -> None:
    """Vehicle 3 with R = 2 listens to vehicles 2 and 1 and to nobody else: its run
    configuration goes through TOML as the world signs it, the keys are declared on a real
    session, and traffic under vehicle 0's key never reaches its radio."""
    cfg = SimConfig(vehicles=5, lookahead=2)
    agent = agent_config(cfg, 3)
    agent = msgspec.toml.decode(to_toml(agent), type=type(agent))  # (as the world writes it)
    port = free_tcp_port()
    pki = make_platoon_pki("p1", [0, 1, 2, 3])
    with (
        open_session(ZenohOptions(listen=[f"tcp/127.0.0.1:{port}"])) as a,
        open_session(ZenohOptions(connect=[f"tcp/127.0.0.1:{port}"])) as b,
    ):
        table = NeighbourTable(Verifier(pki.ca.cert, "p1"), 3)
        with V2VLink(a, "p1", 3, table, time.time) as link:
            link.listen_to(bsm_sources(agent))
            assert link.subscribed_keys == [bsm_key("p1", 2), bsm_key("p1", 1)]
            time.sleep(0.3)  # the subscriptions reach the other peer
            for vid in (0, 1, 2):
                b.put(bsm_key("p1", vid), b"\x00not a bsm")
            end = time.monotonic() + 5.0
            while link.received_raw < 2 and time.monotonic() < end:
                time.sleep(0.01)
            time.sleep(0.2)  # vehicle 0's, were it subscribed, would be in by now
            assert link.received_raw == 2
