"""IDM (paper eqs. 5-7) against its closed-form equilibrium."""

import pytest

from platoon.sim.scene.drivers import IdmParams, idm_accel, idm_equilibrium_gap_m


@pytest.mark.parametrize("v", [2.0, 5.0, 10.0, 20.0])
def test_equilibrium_gap_gives_zero_acceleration(v: float) -> None:
    p = IdmParams()
    v0 = 30.0
    s_e = idm_equilibrium_gap_m(v, v0, p)
    assert idm_accel(v, v0, s_e, 0.0, p) == pytest.approx(0.0, abs=1e-12)
    # (s0 + vT)/sqrt(1 - (v/v0)^4) by hand for v = 10: (2 + 10)/sqrt(1 - 1/81)
    if v == 10.0:
        assert s_e == pytest.approx(12.0 / (1.0 - 1.0 / 81.0) ** 0.5)


def test_follower_converges_to_equilibrium_gap() -> None:
    p = IdmParams()
    v_lead, v0, dt = 10.0, 20.0, 0.01
    x_lead, x, v = 100.0, 0.0, 5.0
    for _ in range(60_000):
        gap = x_lead - x
        a = idm_accel(v, v0, gap, v - v_lead, p)
        v = max(0.0, v + a * dt)
        x += v * dt
        x_lead += v_lead * dt
    assert v == pytest.approx(v_lead, abs=1e-6)
    assert x_lead - x == pytest.approx(idm_equilibrium_gap_m(v_lead, v0, p), rel=1e-6)


def test_free_road_acceleration() -> None:
    p = IdmParams()
    assert idm_accel(0.0, 10.0, None, 0.0, p) == pytest.approx(p.accel_mps2)
    assert idm_accel(10.0, 10.0, None, 0.0, p) == pytest.approx(0.0)
