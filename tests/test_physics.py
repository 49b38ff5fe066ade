"""Kinematics, IDM and the batched rollout against hand computations and a scalar reference."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mixedplatoon.controllers.linear import ConstantTimeGap
from mixedplatoon.engines.internal import simulate
from mixedplatoon.physics.idm import (
    SETA_LANE2_QUICKFIT,
    TREIBER2000,
    IDMParams,
    heterogeneous,
    idm_acceleration,
    idm_equilibrium_gap,
)
from mixedplatoon.physics.kinematics import ballistic_step, bound_acceleration, first_order_lag
from mixedplatoon.physics.reference import reference_rollout
from mixedplatoon.physics.rollout import LeaderProfiles, SimulationOptions
from mixedplatoon.units import ACCEL_MIN_MPS2, STANDSTILL_SPACING_M, VEHICLE_LENGTH_M


def test_ballistic_step_by_hand():
    x, v, a = ballistic_step(np.array([10.0]), np.array([5.0]), np.array([2.0]), 0.1)
    assert v[0] == pytest.approx(5.2) and x[0] == pytest.approx(10.0 + (5.0 + 5.2) * 0.05)
    assert a[0] == pytest.approx(2.0)
    # stopping inside the step: speed floors at 0, effective accel = -v/dt
    x, v, a = ballistic_step(np.array([0.0]), np.array([0.1]), np.array([-3.0]), 0.1)
    assert v[0] == 0.0 and a[0] == pytest.approx(-1.0) and x[0] == pytest.approx(0.005)


def test_bounds():
    a = bound_acceleration(
        np.array([10.0, 0.2, 49.9]), np.array([-20.0, -3.0, 3.0]), 0.1, max_speed_mps=50.0
    )
    assert a[0] == pytest.approx(ACCEL_MIN_MPS2)  # clipped to a_min = -13 ft/s^2
    assert a[1] == pytest.approx(-2.0)  # cannot go below 0 m/s
    assert a[2] == pytest.approx(1.0)  # cannot exceed the top speed


def test_first_order_lag_exact_discretisation():
    out = first_order_lag(np.array([0.0]), np.array([1.0]), 0.5, 0.1)
    assert out[0] == pytest.approx(1 - np.exp(-0.2))
    assert first_order_lag(np.array([0.3]), np.array([1.0]), 0.0)[0] == 1.0


def test_idm_by_hand():
    p = TREIBER2000
    # v = 20, gap = 30, leader 18: s* = 2 + 20*1.6 + 20*2/(2 sqrt(0.73*1.67))
    s_star = 2 + 32 + 40 / (2 * np.sqrt(0.73 * 1.67))
    expected = 0.73 * (1 - (20 / 33.3) ** 4 - (s_star / 30) ** 2)
    assert idm_acceleration(20.0, 30.0, 18.0, p) == pytest.approx(expected, rel=1e-12)
    # free road start from rest: a_max
    assert idm_acceleration(0.0, 1e9, 0.0, p) == pytest.approx(0.73)


def test_idm_equilibrium_holds_speed():
    for p in (TREIBER2000, SETA_LANE2_QUICKFIT):
        v = np.array([0.0, 5.0, 12.0])
        s = idm_equilibrium_gap(v, p)
        assert np.allclose(idm_acceleration(v, s, v, p), 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="no IDM equilibrium"):
        idm_equilibrium_gap(40.0, SETA_LANE2_QUICKFIT)


def test_idm_params_validation_and_heterogeneity():
    with pytest.raises(ValueError, match="time_gap_s"):
        IDMParams(time_gap_s=-1.0)
    h1 = heterogeneous(TREIBER2000, (3, 5), rel_std=0.1, seed=4)
    h2 = heterogeneous(TREIBER2000, (3, 5), rel_std=0.1, seed=4)
    assert np.array_equal(h1.time_gap_s, h2.time_gap_s) and h1.time_gap_s.shape == (3, 5)
    assert np.all(h1.delta == 4.0)
    assert 0.05 < np.std(np.log(heterogeneous(TREIBER2000, 4000, 0.1, 1).min_gap_m)) < 0.15


def _leader(n=400, seed=0):
    t = np.arange(n) * 0.1
    rng = np.random.default_rng(seed)
    return (
        10 + 3 * np.sin(2 * np.pi * t / rng.uniform(8, 30)) + np.minimum(t, 5) * rng.uniform(-1, 1)
    )


def test_constant_leader_keeps_equilibrium():
    leaders = LeaderProfiles.from_speeds([np.full(300, 12.0)], lengths_m=[4.2])
    r = simulate(leaders, "0110", ConstantTimeGap(), SETA_LANE2_QUICKFIT)
    assert np.allclose(r.speed, 12.0, atol=1e-9)
    assert np.allclose(r.accel[:, :-1, 1:], 0.0, atol=1e-9)
    spacing0 = r.position[0, 0, 0] - r.position[0, 0, 1]
    # the policy's 6 ft standstill bumper gap (21 ft - 15 ft) behind the 4.2 m leader
    assert spacing0 == pytest.approx(12.0 * 1.0 + 6 * 0.3048 + 4.2)
    assert r.gap[0, 0, 1] == pytest.approx(12.0 + STANDSTILL_SPACING_M - VEHICLE_LENGTH_M)
    # HDV 2 follows CAV 1 at IDM's equilibrium gap behind a 4.572 m vehicle
    gap2 = r.gap[0, 0, 2]
    assert gap2 == pytest.approx(idm_equilibrium_gap(12.0, SETA_LANE2_QUICKFIT))
    assert r.position[0, 0, 1] - r.position[0, 0, 2] == pytest.approx(gap2 + VEHICLE_LENGTH_M)
    assert r.collision_step[0] == -1


@settings(max_examples=15, deadline=None)
@given(
    st.lists(st.sampled_from([0, 1]), min_size=1, max_size=8),
    st.integers(0, 1000),
    st.sampled_from([0.0, 0.4]),
)
def test_batched_engine_equals_scalar_reference(topology, seed, ff):
    speeds = [_leader(250, seed), _leader(250, seed + 1)]
    leaders = LeaderProfiles.from_speeds(
        speeds, initial_positions_m=[100.0, -3.0], lengths_m=[4.0, 5.5]
    )
    ctrl = ConstantTimeGap(0.2, 0.6, ff)
    r = simulate(leaders, topology, ctrl, SETA_LANE2_QUICKFIT)
    for b in range(2):
        xs, vs, as_ = reference_rollout(
            list(speeds[b]),
            leaders.position_m[b, 0],
            leaders.length_m[b],
            topology,
            SETA_LANE2_QUICKFIT,
            (0.2, 0.6, ff),
        )
        assert np.allclose(r.position[b], xs, atol=1e-9, rtol=0)
        assert np.allclose(r.speed[b], vs, atol=1e-9, rtol=0)
        assert np.allclose(r.accel[b], as_, atol=1e-9, rtol=0)


def test_collision_detected_and_run_can_stop():
    # leader brakes at 8 m/s^2 (data): a follower limited to a_min = 3.96 m/s^2 must hit it
    v = np.concatenate(
        [np.full(20, 20.0), np.maximum(0, 20 - 0.8 * np.arange(1, 60)), np.zeros(50)]
    )
    leaders = LeaderProfiles.from_speeds([v, np.full(len(v), 20.0)])
    r = simulate(leaders, "0", ConstantTimeGap(), TREIBER2000)
    assert r.collision_step[0] > 20 and r.collision_step[1] == -1
    assert r.gap[0, r.collision_step[0], 1] <= 0 < r.gap[0, r.collision_step[0] - 1, 1]
    assert r.valid_steps[0] == r.collision_step[0] and r.valid_steps[1] == len(v) - 1


def test_padding_of_shorter_leaders_and_valid_steps():
    leaders = LeaderProfiles.from_speeds([np.full(50, 10.0), np.full(80, 10.0)])
    assert leaders.n_steps == 80 and list(leaders.n_samples) == [50, 80]
    r = simulate(leaders, "1", None, TREIBER2000)
    assert list(r.valid_steps) == [49, 79]


def test_cavs_without_controller_is_an_error():
    leaders = LeaderProfiles.from_speeds([np.full(10, 10.0)])
    with pytest.raises(ValueError, match="no CAV controller"):
        simulate(leaders, "01", None, TREIBER2000)


def test_options_delay_lag_noise():
    speeds = [_leader(300, 5)]
    leaders = LeaderProfiles.from_speeds(speeds)
    base = simulate(leaders, "000", ConstantTimeGap(), TREIBER2000)
    lag = simulate(
        leaders, "000", ConstantTimeGap(), TREIBER2000, SimulationOptions(actuator_lag_s=0.3)
    )
    delay = simulate(
        leaders, "000", ConstantTimeGap(), TREIBER2000, SimulationOptions(v2x_delay_steps=3)
    )
    noise1 = simulate(
        leaders,
        "000",
        ConstantTimeGap(),
        TREIBER2000,
        SimulationOptions(speed_noise_std_mps=0.1, seed=1),
    )
    noise2 = simulate(
        leaders,
        "000",
        ConstantTimeGap(),
        TREIBER2000,
        SimulationOptions(speed_noise_std_mps=0.1, seed=1),
    )
    for other in (lag, delay, noise1):
        assert not np.allclose(other.speed, base.speed)
    assert np.array_equal(noise1.speed, noise2.speed)
    # with a 3-step delay the CAV acts at t on the platoon state recorded at t - 3
    x, v = delay.position[0], delay.speed[0]
    t = np.arange(3, 200)
    dd = x[t - 3, 0] - x[t - 3, 1] - (v[t - 3, 1] * 1.0 + STANDSTILL_SPACING_M)
    expected = np.clip(
        0.2 * dd + 0.6 * (v[t - 3, 0] - v[t - 3, 1]), ACCEL_MIN_MPS2, -ACCEL_MIN_MPS2
    )
    assert np.allclose(delay.accel[0, t, 1], expected, atol=1e-9)
    # lag smooths the CAV's acceleration: the first-step response is 1 - exp(-dt/T_a) of it
    assert np.max(np.abs(np.diff(lag.accel[0, :-1, 1]))) < np.max(
        np.abs(np.diff(base.accel[0, :-1, 1]))
    )


def test_per_vehicle_idm_parameters_match_scalar_runs():
    speeds = [_leader(200, 11), _leader(200, 12)]
    leaders = LeaderProfiles.from_speeds(speeds)
    t_gap = np.array([[1.2] * 3, [1.8] * 3])  # per platoon x follower
    het = IDMParams(17.1, t_gap, 0.5, 2.55, 2.51, 4.0)
    r = simulate(leaders, "111", None, het)
    for b, tg in enumerate((1.2, 1.8)):
        one = LeaderProfiles.from_speeds([speeds[b]])
        ref = simulate(one, "111", None, IDMParams(17.1, tg, 0.5, 2.55, 2.51, 4.0))
        assert np.allclose(r.position[b], ref.position[0], atol=1e-12)
    with pytest.raises(ValueError, match="one value per follower"):
        simulate(leaders, "111", None, IDMParams(17.1, np.ones(5), 0.5, 2.55, 2.51, 4.0))


def test_packet_loss_holds_last_message():
    speeds = [_leader(300, 21)] * 3
    leaders = LeaderProfiles.from_speeds(speeds)
    base = simulate(leaders, "00", ConstantTimeGap(), TREIBER2000)
    lost = simulate(leaders, "00", ConstantTimeGap(), TREIBER2000,
                    SimulationOptions(packet_loss_prob=0.5, seed=3))
    again = simulate(leaders, "00", ConstantTimeGap(), TREIBER2000,
                     SimulationOptions(packet_loss_prob=0.5, seed=3))
    assert np.array_equal(lost.speed, again.speed)
    assert not np.allclose(lost.speed, base.speed)
    # a held message repeats the previous command of CAV 1 exactly (same stale input);
    # with p = 0.5 about half the steps repeat, and never all of them
    a = lost.accel[:, 1:-1, 1]
    repeats = np.isclose(np.diff(a, axis=1), 0.0, atol=1e-12).mean()
    assert 0.3 < repeats < 0.7
    with pytest.raises(ValueError, match="packet_loss_prob"):
        simulate(leaders, "00", ConstantTimeGap(), TREIBER2000,
                 SimulationOptions(packet_loss_prob=1.0))
