"""SUMO-style Milanes & Shladover ACC / CACC: hand-computed commands per mode, and platoons."""

import numpy as np
import pytest

from mixedplatoon.controllers.milanes import (
    SumoACC,
    SumoCACC,
    make_acc,
    make_cacc,
    safe_follow_speed,
    sumo_dynamic_margin,
)
from mixedplatoon.engines.internal import simulate
from mixedplatoon.physics.idm import TREIBER2000
from mixedplatoon.physics.observe import observe_platoon
from mixedplatoon.physics.rollout import LeaderProfiles
from mixedplatoon.units import STANDSTILL_SPACING_M, VEHICLE_LENGTH_M

L = VEHICLE_LENGTH_M


def obs_from_gaps(speeds, gaps, accels=None):
    """One platoon: vehicle speeds (leader first), bumper gaps of the followers, accels."""
    speeds = np.asarray(speeds, float)
    n = len(speeds)
    x = np.zeros(n)
    for i, g in enumerate(gaps, start=1):
        x[i] = x[i - 1] - g - L
    lengths = np.full((1, n), L)
    lengths[0, 0] = np.nan
    a = np.zeros(n) if accels is None else np.asarray(accels, float)
    return observe_platoon(x[None], speeds[None], a[None], lengths)


def run(ctrl, topology, obs):
    ctrl.reset(1, topology)
    return ctrl(obs)[0]


def no_override(cls, **kw):
    return cls(safe_speed_override=False, **kw)


def test_dynamic_margin_by_hand():
    assert sumo_dynamic_margin(np.array([5.0]))[0] == 2.0
    assert sumo_dynamic_margin(np.array([12.0]))[0] == pytest.approx(75 / 12 - 5)
    assert sumo_dynamic_margin(np.array([20.0]))[0] == 0.0


def test_acc_gap_closing_and_collision_avoidance_by_hand():
    acc = no_override(SumoACC)
    # v = 20 (> 15 m/s: margin 0), gap 30: e = 30 - 2.5 - 20 = 7.5 > 0 -> closing 0.04 e + 0.8 dv
    a = run(acc, "0", obs_from_gaps([21.0, 20.0], [30.0]))
    assert a[1] == pytest.approx(0.04 * 7.5 + 0.8 * 1.0)
    # gap 18, v 12: margin 75/12 - 5 = 1.25, e = 18 - 2.5 - 12 - 1.25 = 2.25 ... closing
    a = run(acc, "0", obs_from_gaps([11.0, 12.0], [18.0]))
    assert a[1] == pytest.approx(0.04 * 2.25 + 0.8 * -1.0)
    # gap 15, v 20: e = 15 - 2.5 - 20 = -7.5 < 0 -> collision avoidance 0.8 e + 0.23 dv
    a = run(acc, "0", obs_from_gaps([19.0, 20.0], [15.0]))
    assert a[1] == pytest.approx(0.8 * -7.5 + 0.23 * -1.0)


def test_acc_gap_mode_needs_desired_speed():
    # v within 0.1 of v_des and |e| < 0.2 -> gap mode 0.23 e + 0.07 dv
    acc = no_override(SumoACC, desired_speed_mps=20.0)
    v = 19.95
    gap = 2.5 + v + 0.1  # e = 0.1
    a = run(acc, "0", obs_from_gaps([20.5, v], [gap]))
    assert a[1] == pytest.approx(0.23 * 0.1 + 0.07 * 0.55)
    # the same state with v_des = v_f (far above): gap-closing gains
    a = run(no_override(SumoACC), "0", obs_from_gaps([20.5, v], [gap]))
    assert a[1] == pytest.approx(0.04 * 0.1 + 0.8 * 0.55)


def test_acc_speed_control_and_hysteresis():
    acc = no_override(SumoACC, desired_speed_mps=30.0)
    acc.reset(1, "0")
    far = obs_from_gaps([25.0, 20.0], [130.0])  # g = 127.5 > 120: speed control
    assert acc(far)[0, 1] == pytest.approx(-0.4 * (20.0 - 30.0))
    mid = obs_from_gaps([25.0, 20.0], [112.5])  # g = 110: keeps speed control
    assert acc(mid)[0, 1] == pytest.approx(4.0)
    near = obs_from_gaps([25.0, 20.0], [92.5])  # g = 90: gap control (closing)
    assert acc(near)[0, 1] == pytest.approx(0.04 * (90.0 - 20.0) + 0.8 * 5.0)
    # back in the band: now gap control is kept
    assert acc(mid)[0, 1] == pytest.approx(0.04 * (110.0 - 20.0) + 0.8 * 5.0)


def test_acc_batched_and_hdv_columns_zero():
    acc = no_override(SumoACC)
    o1 = obs_from_gaps([21.0, 20.0, 20.0], [30.0, 25.0])
    o2 = obs_from_gaps([19.0, 20.0, 18.0], [15.0, 40.0])
    both = observe_platoon(
        np.vstack([o1.position, o2.position]),
        np.vstack([o1.speed, o2.speed]),
        np.vstack([o1.accel, o2.accel]),
        np.array([[np.nan, L, L], [np.nan, L, L]]),
    )
    acc.reset(2, "01")
    a = acc(both)
    assert a.shape == (2, 3)
    assert a[0, 1] == pytest.approx(0.04 * 7.5 + 0.8 * 1.0)
    assert a[1, 1] == pytest.approx(0.8 * -7.5 + 0.23 * -1.0)
    assert np.all(a[:, 2] == 0.0) and np.all(a[:, 0] == 0.0)  # HDV and leader untouched


def test_cacc_modes_by_hand():
    cacc = no_override(SumoCACC)
    # vehicle 1 behind the platoon leader (HDV) -> ACC law; vehicle 2 behind a CAV -> CACC
    # v2 = 20, gap2 = 2.5 + 0.6 * 20 + 0.1 -> e = 0.1 (0 < e < 0.2) but v far below v_des:
    # verr < 0.1 holds (negative), so gap mode: dV = 0.45 e + 0.0125 (dv - 0.6 a)
    gap1, gap2 = 30.0, 2.5 + 12.0 + 0.1
    obs = obs_from_gaps([21.0, 20.0, 20.0], [gap1, gap2], accels=[0.0, 0.5, 0.2])
    a = run(cacc, "00", obs)
    assert a[1] == pytest.approx(0.04 * (30.0 - 2.5 - 20.0) + 0.8 * 1.0)  # ACC fallback
    e, de = 0.1, 0.0 - 0.6 * 0.2
    assert a[2] == pytest.approx((0.45 * e + 0.0125 * de) / 0.1)
    # collision avoidance: e = -1
    obs = obs_from_gaps([21.0, 20.0, 20.0], [gap1, 2.5 + 12.0 - 1.0], accels=[0, 0.5, -0.3])
    a = run(cacc, "00", obs)
    assert a[2] == pytest.approx((0.45 * -1.0 + 0.05 * (0.0 + 0.6 * 0.3)) / 0.1)
    # gap closing: v = 19, e = 15 - 0.6 * 19 = 3.6 (time gap 15 / 19 < 1.5 -> gap control)
    obs = obs_from_gaps([21.0, 20.0, 19.0], [gap1, 2.5 + 15.0], accels=[0, 0.5, 0.1])
    a = run(cacc, "00", obs)
    assert a[2] == pytest.approx((0.005 * 3.6 + 0.05 * (1.0 - 0.06)) / 0.1)


def test_cacc_behind_hdv_falls_back_to_acc():
    cacc = no_override(SumoCACC)
    obs = obs_from_gaps([20.0, 20.0, 19.0, 19.0], [30.0, 30.0, 17.5], accels=[0, 0, 0, 0.4])
    a = run(cacc, "010", obs)  # vehicle 3 follows the HDV 2
    assert a[2] == 0.0
    e = 17.5 - 2.5 - 19.0 - sumo_dynamic_margin(np.array([19.0]))[0]  # ACC, 1.0 s: e = -4
    assert a[3] == pytest.approx(0.8 * e + 0.23 * 0.0)
    a = run(no_override(SumoCACC), "000", obs)  # the same vehicle behind a CAV: CACC law
    e = 17.5 - 2.5 - 0.6 * 19.0
    assert a[3] == pytest.approx((0.005 * e + 0.05 * (0.0 - 0.6 * 0.4)) / 0.1)


def test_cacc_speed_control_and_hysteresis():
    cacc = no_override(SumoCACC, desired_speed_mps=25.0)
    cacc.reset(1, "00")
    # g2 = 47.5 at 20 m/s: time gap 2.375 > 2 and e = 35.5 > 1.66 -> speed control
    far = obs_from_gaps([21.0, 20.0, 20.0], [30.0, 50.0])
    assert cacc(far)[0, 2] == pytest.approx(-0.4 * (20.0 - 25.0))
    band = obs_from_gaps([21.0, 20.0, 20.0], [30.0, 37.5])  # time gap 1.75: keep the last law
    assert cacc(band)[0, 2] == pytest.approx(2.0)
    near = obs_from_gaps([21.0, 20.0, 20.0], [30.0, 27.5])  # 1.25 s -> gap control (closing)
    assert cacc(near)[0, 2] == pytest.approx((0.005 * 13.0 + 0.05 * 0.0) / 0.1)
    assert cacc(band)[0, 2] == pytest.approx((0.005 * 23.0) / 0.1)


def test_safe_speed_override_by_hand():
    # CACC's v_safe: keep v0 for tau = 0.6 s, then brake at b:
    # v0 = -b tau + sqrt((b tau)^2 + 2 b g')
    b, g, vp = 3.9624, 8.0, 10.0
    gp = g + vp**2 / (2 * b) - 0.001
    v0 = -b * 0.6 + np.sqrt((b * 0.6) ** 2 + 2 * b * gp)
    assert safe_follow_speed(np.array([g]), np.array([15.0]), np.array([vp]), b, 0.6, 0.1, True)[
        0
    ] == pytest.approx(v0)
    # a CACC follower at 20 m/s, 10.5 m bumper gap (g = 8) behind a 10 m/s CAV: capped
    obs = obs_from_gaps([10.0, 10.0, 20.0], [30.0, 10.5])
    a = run(SumoCACC(), "00", obs)
    assert a[2] == pytest.approx((v0 + 2.0 - 20.0) / 0.1)
    raw = run(no_override(SumoCACC), "00", obs)
    assert raw[2] > a[2]


def test_paper_spacing_holds_equilibrium():
    v = 15.0
    gap = v * 1.0 + STANDSTILL_SPACING_M - L  # eq. 2 spacing
    obs = obs_from_gaps([v] * 4, [gap] * 3)
    for ctrl in (SumoACC(spacing="paper"), SumoCACC(spacing="paper")):
        a = run(ctrl, "000", obs)
        assert np.allclose(a, 0.0, atol=1e-12)
    # ... while SUMO's own spacing policy is not at rest there (it wants minGap + t v + m)
    assert abs(run(SumoCACC(), "000", obs)[2]) > 0.1


def test_factories_and_bad_spacing():
    assert isinstance(make_acc(spacing="paper"), SumoACC)
    assert make_cacc().time_gap_s == 0.6
    with pytest.raises(ValueError, match="spacing 'metric'"):
        SumoACC(spacing="metric")
    with pytest.raises(ValueError, match="spacing"):
        SumoCACC(spacing="")


def sinusoid_leader(period_s=10.0, n=900):
    t = np.arange(n) * 0.1
    return LeaderProfiles.from_speeds([15.0 + 2.0 * np.sin(2 * np.pi * t / period_s)])


@pytest.mark.parametrize("spacing", ["sumo", "paper"])
def test_cacc_string_dampens_sinusoid(spacing):
    r = simulate(sinusoid_leader(), "00000", SumoCACC(spacing=spacing), TREIBER2000)
    assert r.collision_step[0] == -1 and r.gap[0, :, 1:].min() > 5.0
    a = r.accel[0, :-1]
    ratio = np.linalg.norm(a[:, 5]) / np.linalg.norm(a[:, 0])
    assert ratio < 0.7
    assert np.linalg.norm(a[:, 2]) < np.linalg.norm(a[:, 1])  # CACC damps below the ACC head


def test_acc_and_cacc_mixed_platoon_collision_free():
    for ctrl in (SumoACC(), SumoCACC(), SumoCACC(spacing="paper")):
        r = simulate(sinusoid_leader(6.0), "0010010", ctrl, TREIBER2000)
        assert r.collision_step[0] == -1
