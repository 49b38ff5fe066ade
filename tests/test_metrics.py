"""Evaluation indexes against values computed by hand on tiny rollouts built here."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mixedplatoon.controllers.linear import ConstantTimeGap
from mixedplatoon.engines.internal import simulate
from mixedplatoon.fuel import vt_micro
from mixedplatoon.metrics import (
    VEHICLE_KEYS,
    evaluate,
    improvement_ratios,
    reference_indices,
    vehicle_metrics_arrays,
)
from mixedplatoon.physics.idm import TREIBER2000
from mixedplatoon.physics.rollout import LeaderProfiles, Rollout

FT = 0.3048
L_V = 4.572
DT = 0.1


def make_rollout(speed, spacing, accel, topology, collision_step=None, n_samples=None,
                 ids=None):
    """Rollout from speed (B, T, V), follower spacing (B, T, V-1) and accel (B, T, V)."""
    speed = np.asarray(speed, float)
    b, t, v = speed.shape
    spacing = np.asarray(spacing, float)
    position = np.zeros_like(speed)
    position[:, :, 0] = 1000.0
    position[:, :, 1:] = 1000.0 - np.cumsum(spacing, axis=2)
    gap = np.full_like(speed, np.nan)
    gap[:, :, 1:] = spacing - L_V
    return Rollout(
        time_s=np.arange(t) * DT,
        position=position,
        speed=speed,
        accel=np.asarray(accel, float),
        gap=gap,
        leader_length_m=np.full(b, L_V),
        n_samples=np.full(b, t) if n_samples is None else np.asarray(n_samples),
        collision_step=np.full(b, -1) if collision_step is None else np.asarray(collision_step),
        topology=tuple(topology),
        leader_ids=tuple(ids or [f"p{i}" for i in range(b)]),
    )


def equilibrium(v):
    return v * 1.0 + 21 * FT


def test_constant_speed_at_equilibrium_costs_nothing():
    v0, t = 10.0, 51
    speed = np.full((1, t, 3), v0)
    spacing = np.full((1, t, 2), equilibrium(v0))
    m = evaluate(make_rollout(speed, spacing, np.zeros((1, t, 3)), (0, 1)))
    rec = m.vehicle_records(0)
    assert [r["role"] for r in rec] == ["leader", "cav", "hdv"]
    for r in rec[1:]:
        assert r["control_efficiency_cost"] == pytest.approx(0.0, abs=1e-18)
        assert r["comfort_cost"] == 0.0
        assert r["running_cost"] == pytest.approx(0.0, abs=1e-18)
        assert r["dampening_ratio"] == 1.0  # 0 / 0 guard
        assert r["fuel_ml_per_s"] == pytest.approx(vt_micro(v0, 0.0))
        assert r["mean_speed_mps"] == r["min_speed_mps"] == v0
        gap = equilibrium(v0) - L_V
        assert r["min_gap_m"] == pytest.approx(gap)
        assert r["min_time_gap_s"] == pytest.approx(gap / v0)
        assert r["share_time_gap_below_0_6"] == 0.0
        assert r["collisions"] == 0
    # The leader has no predecessor: no control cost, no gap.
    assert rec[0]["control_efficiency_cost"] is None and rec[0]["min_gap_m"] is None


def test_costs_in_feet_units():
    # 1 ft spacing surplus, 2 ft/s speed difference, 1 ft/s^2 acceleration on vehicle 1:
    # control = 1^2 + 0.5 * 2^2 = 3 ft^2, comfort = 0.5 * 1^2 = 0.5 (ft/s^2)^2.
    t = 21
    speed = np.empty((1, t, 2))
    speed[..., 0] = 10.0 + 2 * FT
    speed[..., 1] = 10.0
    spacing = np.full((1, t, 1), equilibrium(10.0) + 1 * FT)
    accel = np.zeros((1, t, 2))
    accel[..., 1] = 1 * FT
    r = evaluate(make_rollout(speed, spacing, accel, (0,))).vehicle_records(0)[1]
    assert r["control_efficiency_cost"] == pytest.approx(3.0)
    assert r["comfort_cost"] == pytest.approx(0.5)
    assert r["running_cost"] == pytest.approx(3.5)
    assert r["fuel_ml_per_s"] == pytest.approx(vt_micro(10.0, FT))


def test_sinusoid_dampening_ratio_is_amplitude_ratio():
    # Whole periods on an even grid: sum sin^2 = sum cos^2 = N / 2, so the L2 ratio is exact.
    n_steps, period = 200, 40  # 5 whole periods over the 200 valid transitions
    k = np.arange(n_steps + 1)
    accel = np.zeros((1, n_steps + 1, 3))
    accel[0, :, 0] = 1.5 * np.sin(2 * np.pi * k / period)
    accel[0, :, 1] = 0.6 * np.cos(2 * np.pi * k / period)
    accel[0, :, 2] = 2.0 * np.sin(2 * np.pi * k / period + 0.3)
    speed = np.full((1, n_steps + 1, 3), 10.0)
    spacing = np.full((1, n_steps + 1, 2), 30.0)
    rec = evaluate(make_rollout(speed, spacing, accel, (0, 0))).vehicle_records(0)
    assert rec[0]["dampening_ratio"] == pytest.approx(1.0)
    assert rec[1]["dampening_ratio"] == pytest.approx(0.4, rel=1e-9)
    assert rec[2]["dampening_ratio"] == pytest.approx(2.0 / 1.5, rel=1e-9)
    # comfort cost: mean 0.5 a^2 with a in ft/s^2 = 0.5 * (0.6/FT)^2 / 2
    assert rec[1]["comfort_cost"] == pytest.approx(0.5 * (0.6 / FT) ** 2 / 2, rel=1e-9)


def test_module_reference_uses_subsystem_leader():
    # topology 1 0 0: vehicle 1 HDV leads the CAV subsystem {2, 3}.
    t = 11
    accel = np.zeros((1, t, 4))
    accel[0, :10, 0] = 2.0
    accel[0, :10, 1] = 1.0
    accel[0, :10, 2] = 0.5
    accel[0, :10, 3] = 0.25
    speed = np.full((1, t, 4), 10.0)
    spacing = np.full((1, t, 3), 30.0)
    roll = make_rollout(speed, spacing, accel, (1, 0, 0))
    assert list(reference_indices((1, 0, 0), "module")) == [0, 0, 1, 1]
    plat = evaluate(roll).vehicle_records(0)
    mod = evaluate(roll, reference="module").vehicle_records(0)
    assert [r["dampening_ratio"] for r in plat] == pytest.approx([1, 0.5, 0.25, 0.125])
    assert [r["dampening_ratio"] for r in mod] == pytest.approx([1, 0.5, 0.5, 0.25])
    custom = vehicle_metrics_arrays(roll, reference=[0, 0, 1, 2])["dampening_ratio"][0]
    assert custom == pytest.approx([1, 0.5, 0.5, 0.5])
    with pytest.raises(ValueError, match="reference"):
        evaluate(roll, reference="predecessor")
    with pytest.raises(ValueError, match="4 vehicle indices"):
        evaluate(roll, reference=[0, 0, 9, 1])


def test_zero_reference_with_moving_follower_is_infinite_and_null_in_json():
    t = 11
    accel = np.zeros((1, t, 2))
    accel[0, 3, 1] = 0.5
    m = evaluate(make_rollout(np.full((1, t, 2), 10.0), np.full((1, t, 1), 30.0), accel, (0,)))
    assert np.isinf(m.vehicles.loc[1, "dampening_ratio"])
    rec = m.vehicle_records(0)
    assert rec[1]["dampening_ratio"] is None
    json.dumps({"v": rec, "p": m.platoon_record(0), "s": m.summary()}, allow_nan=False)


def test_time_gap_ignores_stopped_steps_and_counts_share():
    # Follower speeds: 0.05 (stopped, excluded) for 2 steps, then 10 m/s; gap 7 m then 4 m.
    t = 11  # 10 valid steps
    speed = np.full((1, t, 2), 10.0)
    speed[0, :2, 1] = 0.05
    spacing = np.full((1, t, 1), 7.0 + L_V)
    spacing[0, :2, 0] = 0.02 + L_V  # 0.02 m / 0.05 m/s = 0.4 s, but stopped: not counted
    spacing[0, 6:, 0] = 4.0 + L_V  # steps 6..9 (valid) have time gap 0.4 s < 0.6 s
    r = evaluate(make_rollout(speed, spacing, np.zeros((1, t, 2)), (1,))).vehicle_records(0)[1]
    assert r["min_time_gap_s"] == pytest.approx(0.4)
    assert r["share_time_gap_below_0_6"] == pytest.approx(4 / 10)
    assert r["min_speed_mps"] == pytest.approx(0.05)
    assert r["min_gap_m"] == pytest.approx(0.02)


def test_collision_truncates_indexes_and_is_never_averaged_silently():
    t = 21
    speed = np.full((2, t, 3), 10.0)
    spacing = np.full((2, t, 2), equilibrium(10.0))
    accel = np.zeros((2, t, 3))
    # Platoon 1 collides at sample 8 (vehicle 2's gap <= 0); after that everything is garbage.
    spacing[1, 8:, 1] = L_V - 1.0
    speed[1, 8:, :] = 99.0
    accel[1, 8:, :] = 3.0
    speed[1, :8, 2] = 9.0  # before the collision vehicle 2 drives at 9 m/s
    roll = make_rollout(speed, spacing, accel, (0, 1), collision_step=[-1, 8], ids=["ok", "hit"])
    assert list(roll.valid_steps) == [20, 8]
    m = evaluate(roll)
    p = m.platoons
    assert list(p["collided"]) == [False, True]
    assert list(p["collisions"]) == [0, 1]
    hit = m.vehicle_records(1)
    assert [r["collisions"] for r in hit] == [0, 0, 1]
    assert hit[2]["mean_speed_mps"] == pytest.approx(9.0)  # garbage after sample 8 left out
    assert hit[2]["min_gap_m"] == pytest.approx(equilibrium(10.0) - L_V)
    assert hit[2]["comfort_cost"] == 0.0
    dv_ft = 1.0 / FT
    dd_ft = (equilibrium(10.0) - equilibrium(9.0)) / FT
    assert hit[2]["control_efficiency_cost"] == pytest.approx(dd_ft**2 + 0.5 * dv_ft**2)
    s = m.summary()
    assert s["n_collided"] == 1 and s["collided"] == ["hit"] and s["n_averaged"] == 1
    assert s["averaged_over"] == "non-collided"
    assert s["means"]["mean_speed_mps"] == pytest.approx(10.0)
    assert s["per_vehicle"]["mean_speed_mps"] == pytest.approx([10.0, 10.0, 10.0])
    s_all = m.summary(include_collided=True)
    assert s_all["averaged_over"] == "all" and s_all["n_averaged"] == 2
    assert s_all["means"]["mean_speed_mps"] == pytest.approx((10.0 + 9.5) / 2)


def test_short_data_leader_covers_its_own_samples_only():
    t = 21
    speed = np.full((2, t, 2), 10.0)
    speed[1, 11:, :] = 50.0  # padding after platoon 1's data end (11 samples)
    spacing = np.full((2, t, 1), 30.0)
    m = evaluate(make_rollout(speed, spacing, np.zeros((2, t, 2)), (1,), n_samples=[21, 11]))
    assert list(m.platoons["valid_steps"]) == [20, 10]
    assert m.vehicle_records(1)[1]["mean_speed_mps"] == pytest.approx(10.0)


def test_improvement_ratios_hand_computed():
    t = 11
    spacing = np.full((2, t, 2), 30.0)
    base = make_rollout(np.full((2, t, 3), 10.0), spacing, np.zeros((2, t, 3)), (1, 1))
    fast_speed = np.full((2, t, 3), 10.0)
    fast_speed[:, :, 1:] = 11.0
    fast = make_rollout(fast_speed, spacing, np.zeros((2, t, 3)), (0, 0))
    out = improvement_ratios(evaluate(fast), evaluate(base))
    assert out["travel_efficiency_pct"] == pytest.approx([10.0, 10.0])
    expected_energy = 100 * (vt_micro(10.0, 0) - vt_micro(11.0, 0)) / vt_micro(10.0, 0)
    assert out["mean_energy_efficiency_pct"] == pytest.approx(expected_energy)
    assert out["n_compared"] == 2
    hit = make_rollout(fast_speed, spacing, np.zeros((2, t, 3)), (0, 0), collision_step=[-1, 4])
    out = improvement_ratios(evaluate(hit), evaluate(base))
    assert out["n_compared"] == 1 and out["excluded_collided"] == ["p1"]
    other = make_rollout(fast_speed, spacing, np.zeros((2, t, 3)), (0, 0), ids=["x", "y"])
    with pytest.raises(ValueError, match="different leaders"):
        improvement_ratios(evaluate(other), evaluate(base))


def test_simulated_ctg_platoon_behind_constant_leader_stays_at_zero_cost():
    # Physics cross-check: CTG followers start at eq. 2's spacing and a constant leader keeps
    # them there, so dd = dv = a = 0 at every step.
    leaders = LeaderProfiles.from_speeds([np.full(101, 12.0)])
    roll = simulate(leaders, "000", ConstantTimeGap(), TREIBER2000)
    rec = evaluate(roll).vehicle_records(0)
    assert all(r["running_cost"] == pytest.approx(0.0, abs=1e-12) for r in rec[1:])
    assert all(r["dampening_ratio"] == 1.0 for r in rec)
    assert set(VEHICLE_KEYS) <= set(rec[0])


def test_dataframe_has_one_row_per_platoon_and_vehicle():
    t = np.arange(301) * DT
    leaders = LeaderProfiles.from_speeds(
        [10 + 2 * np.sin(2 * np.pi * t / 15), np.full(301, 8.0)], ids=["sine", "flat"]
    )
    m = evaluate(simulate(leaders, "0101", ConstantTimeGap(), TREIBER2000))
    df = m.vehicles
    assert len(df) == 2 * 5
    assert list(df["leader_id"].unique()) == ["sine", "flat"]
    assert list(df.loc[df.platoon == 0, "role"]) == ["leader", "cav", "hdv", "cav", "hdv"]
    # platoon aggregate = mean over followers of the per-vehicle values
    followers = df[(df.platoon == 0) & (df["index"] > 0)]
    assert m.platoons.loc[0, "fuel_ml_per_s"] == pytest.approx(followers.fuel_ml_per_s.mean())
    assert m.platoons.loc[0, "min_gap_m"] == pytest.approx(followers.min_gap_m.min())
    assert m.platoons.loc[0, "leader_mean_speed_mps"] == pytest.approx(df.loc[0, "mean_speed_mps"])
