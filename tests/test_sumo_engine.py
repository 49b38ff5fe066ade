"""Eclipse SUMO (libsumo, ballistic, IDM, sigma 0) as a reference for the project's physics.

Tolerances are a small multiple of what was measured (docs/sumo.md): positions reach ~4 km, where
one double ulp is ~9e-13 m, and SUMO and numpy round the same formulas in a different order.
"""

import sys

import numpy as np
import pytest

from mixedplatoon.controllers.linear import ConstantTimeGap
from mixedplatoon.engines import get_engine
from mixedplatoon.engines.internal import simulate
from mixedplatoon.physics.equilibrium import InitialStateNote
from mixedplatoon.physics.idm import (
    SETA_LANE2_QUICKFIT,
    TREIBER2000,
    IDMParams,
    heterogeneous,
    idm_acceleration,
    idm_equilibrium_gap,
    idm_preset,
)
from mixedplatoon.physics.kinematics import ballistic_step, bound_acceleration
from mixedplatoon.physics.rollout import LeaderProfiles, SimulationOptions
from mixedplatoon.units import ACCEL_MIN_MPS2, DT_S

POS_TOL_M = 5e-12  # one follower, 3000 steps, ~4 km (measured <= 1.4e-12)
SPEED_TOL_MPS = 1e-12  # (measured <= 2.0e-13)
PLATOON_POS_TOL_M = 2e-11  # 5-10 followers, up to 3000 steps (measured <= 6.1e-12)
PLATOON_SPEED_TOL_MPS = 3e-12  # (measured <= 8.0e-13)
PLATOON_ACCEL_TOL_MPS2 = 5e-12  # (measured <= 7.2e-13)

DELTA2 = IDMParams(25.0, 1.0, 1.5, 1.5, 2.0, 2.0)  # a third set, delta = 2


def smooth_then_brake(n_steps: int = 3000, dt: float = DT_S) -> np.ndarray:
    """Sinusoidal cruising, a -3 m/s^2 braking to 3 m/s, a stand, a 1 m/s^2 recovery."""
    t = np.arange(n_steps) * dt
    v = 15.0 + 2.5 * np.sin(2 * np.pi * t / 30.0) - 1.0 * np.sin(2 * np.pi * t / 7.0)
    k0 = int(n_steps * 0.5)
    v[k0:] = np.maximum(v[k0 - 1] - 3.0 * dt * np.arange(1, n_steps - k0 + 1), 3.0)
    k1 = int(np.flatnonzero(v[k0:] == 3.0)[0]) + k0 + 200  # 20 s at 3 m/s
    v[k1:] = np.minimum(3.0 + 1.0 * dt * np.arange(1, n_steps - k1 + 1), 13.0)
    return v


def hard_stop(dt: float = DT_S) -> np.ndarray:
    """A -6 m/s^2 stop to standstill, 10 s stand, restart: exercises a_min and v >= 0."""
    return np.concatenate([
        np.full(100, 14.0),
        np.maximum(14.0 - 6.0 * dt * np.arange(1, 40), 0.0),
        np.zeros(100),
        np.minimum(2.0 * dt * np.arange(1, 200), 14.0),
        np.full(200, 14.0),
    ])


def scalar_follower(leaders: LeaderProfiles, params: IDMParams):
    """One IDM follower from physics.idm + physics.kinematics, step by step (no rollout)."""
    xl, vl, ll = leaders.position_m[0], leaders.speed_mps[0], float(leaders.length_m[0])
    v = vl[0]
    x = xl[0] - ll - float(idm_equilibrium_gap(v, params))
    xs, vs = [x], [v]
    for t in range(leaders.n_steps - 1):
        a = idm_acceleration(v, xl[t] - ll - x, vl[t], params)
        a = bound_acceleration(v, a)
        x, v, _ = ballistic_step(x, v, a)
        xs.append(float(x))
        vs.append(float(v))
    return np.array(xs), np.array(vs)


@pytest.fixture(scope="module")
def simulate_sumo():
    from mixedplatoon.engines import sumo as sumo_engine

    try:
        sumo_engine.import_libsumo()
    except ImportError as exc:  # not installed, or installed but broken
        pytest.skip(f"libsumo unavailable: {exc}")
    return sumo_engine.simulate_sumo


@pytest.mark.sumo
@pytest.mark.parametrize("params", [TREIBER2000, SETA_LANE2_QUICKFIT, DELTA2, "calibrated"],
                         ids=["treiber2000", "seta-lane2-quickfit", "delta2", "calibrated"])
def test_single_idm_follower_matches_project_idm(simulate_sumo, params):
    if isinstance(params, str):
        try:
            params = idm_preset(params)
        except FileNotFoundError as exc:
            pytest.skip(str(exc))
    leaders = LeaderProfiles.from_speeds([smooth_then_brake()], initial_positions_m=[25.0])
    ro = simulate_sumo(leaders, "1", None, params)
    x_ref, v_ref = scalar_follower(leaders, params)
    assert ro.position.shape == (1, 3000, 2)
    # the profile really exercises the model: strong braking and a wide speed range
    assert ro.accel[0, :, 1].min() < -2.0 and np.ptp(ro.speed[0, :, 1]) > 8.0
    assert np.max(np.abs(ro.position[0, :, 1] - x_ref)) < POS_TOL_M
    assert np.max(np.abs(ro.speed[0, :, 1] - v_ref)) < SPEED_TOL_MPS
    # the leader is replayed exactly from its profile
    assert np.max(np.abs(ro.position[0, :, 0] - leaders.position_m[0])) < POS_TOL_M
    assert np.array_equal(ro.speed[0, :, 0], leaders.speed_mps[0])


@pytest.mark.sumo
def test_hard_stop_hits_the_same_bounds(simulate_sumo):
    """IDM braking clipped at a_min and speeds floored at 0 in SUMO as in the project."""
    leaders = LeaderProfiles.from_speeds([hard_stop()])
    ro = simulate_sumo(leaders, "11111", None, TREIBER2000)
    ri = simulate(leaders, "11111", None, TREIBER2000)
    at_bound = np.isclose(ri.accel[0, :, 1:], ACCEL_MIN_MPS2, rtol=0, atol=1e-9)
    assert at_bound.sum() >= 5 and (ri.speed[0, :, 1:] == 0).sum() >= 50
    assert np.max(np.abs(ro.position - ri.position)) < PLATOON_POS_TOL_M
    assert np.max(np.abs(ro.speed - ri.speed)) < PLATOON_SPEED_TOL_MPS
    assert np.max(np.abs(ro.accel - ri.accel)) < PLATOON_ACCEL_TOL_MPS2
    assert np.array_equal(ro.speed[0, :, 1:] == 0, ri.speed[0, :, 1:] == 0)


def _assert_same(ro, ri):
    assert ro.position.shape == ri.position.shape
    assert np.max(np.abs(ro.position - ri.position)) < PLATOON_POS_TOL_M
    assert np.max(np.abs(ro.speed - ri.speed)) < PLATOON_SPEED_TOL_MPS
    assert np.max(np.abs(ro.accel - ri.accel)) < PLATOON_ACCEL_TOL_MPS2
    assert np.max(np.abs(ro.gap[..., 1:] - ri.gap[..., 1:])) < PLATOON_POS_TOL_M
    assert np.array_equal(ro.collision_step, ri.collision_step)
    assert np.array_equal(ro.n_samples, ri.n_samples)


@pytest.mark.sumo
def test_hdv_platoon_matches_internal_engine(simulate_sumo):
    leaders = LeaderProfiles.from_speeds([smooth_then_brake()], initial_positions_m=[0.0])
    ro = simulate_sumo(leaders, "1" * 9, None, SETA_LANE2_QUICKFIT)
    ri = simulate(leaders, "1" * 9, None, SETA_LANE2_QUICKFIT)
    assert np.ptp(ri.speed[0, :, -1]) > 8.0
    _assert_same(ro, ri)
    assert ro.extras["engine"] == "sumo"


@pytest.mark.sumo
def test_batched_heterogeneous_platoons(simulate_sumo):
    """B = 3 platoons of unequal length, leader lengths and starts; per-vehicle IDM drivers."""
    speeds = [12.0 + 2.0 * np.sin(np.arange(n) * 0.02 + k) for k, n in enumerate([600, 450, 300])]
    leaders = LeaderProfiles.from_speeds(speeds, initial_positions_m=[0.0, 100.0, -30.0],
                                         lengths_m=[4.0, 5.0, 12.0])
    drivers = heterogeneous(TREIBER2000, (3, 8), rel_std=0.1, seed=3)
    ro = simulate_sumo(leaders, "11111111", None, drivers)
    ri = simulate(leaders, "11111111", None, drivers)
    # the drivers really differ: the platoons' last-vehicle gaps spread apart
    assert np.ptp(ri.gap[:, 0, 1:]) > 1.0
    _assert_same(ro, ri)


@pytest.mark.sumo
def test_mixed_platoon_with_ctg_matches_internal_engine(simulate_sumo):
    leaders = LeaderProfiles.from_speeds([smooth_then_brake()], initial_positions_m=[0.0])
    ctg = ConstantTimeGap()
    ro = simulate_sumo(leaders, "0110100111", ctg, TREIBER2000)
    ri = simulate(leaders, "0110100111", ctg, TREIBER2000)
    assert (ri.collision_step == -1).all()
    _assert_same(ro, ri)


@pytest.mark.sumo
def test_options_and_ctg_ff_match_internal_engine(simulate_sumo):
    """Actuator lag, V2X delay, seeded sensor noise and packet loss reach the CAVs identically."""
    speeds = [12.0 + 2.0 * np.sin(np.arange(n) * 0.03 + k) for k, n in enumerate([500, 400])]
    leaders = LeaderProfiles.from_speeds(speeds, initial_positions_m=[0.0, 50.0])
    opts = SimulationOptions(actuator_lag_s=0.3, v2x_delay_steps=2, speed_noise_std_mps=0.1,
                             position_noise_std_m=0.2, packet_loss_prob=0.3, seed=5)
    ctg_ff = ConstantTimeGap(feedforward_gain=0.4, name="ctg-ff")
    ro = simulate_sumo(leaders, "01101100", ctg_ff, TREIBER2000, opts)
    ri = simulate(leaders, "01101100", ctg_ff, TREIBER2000, opts)
    clean = simulate(leaders, "01101100", ctg_ff, TREIBER2000)
    assert np.max(np.abs(ri.position - clean.position)) > 0.01  # the options do something
    _assert_same(ro, ri)


@pytest.mark.sumo
def test_collision_detected_at_the_same_step(simulate_sumo):
    """A too-soft ctg behind a -6 m/s^2 stop collides; SUMO (collision.action warn) goes on."""
    leaders = LeaderProfiles.from_speeds([hard_stop()])
    ro = simulate_sumo(leaders, "00000", ConstantTimeGap(), TREIBER2000)
    ri = simulate(leaders, "00000", ConstantTimeGap(), TREIBER2000)
    assert ri.collision_step[0] > 0
    assert ro.gap[0, ro.collision_step[0], 1:].min() <= 0.0
    assert ro.gap[0, : ro.collision_step[0], 1:].min() > 0.0
    _assert_same(ro, ri)


@pytest.mark.sumo
def test_leader_positions_forced_when_not_ballistic(simulate_sumo):
    """Positions that are not the integral of the speeds (raw data): replayed by moveTo."""
    base = LeaderProfiles.from_speeds([12.0 + np.sin(np.arange(400) * 0.05)])
    wobble = base.position_m + 0.3 * np.sin(np.arange(400) * 0.1)
    leaders = LeaderProfiles(wobble, base.speed_mps, base.accel_mps2, base.length_m,
                             base.n_samples)
    ro = simulate_sumo(leaders, "0101", ConstantTimeGap(), TREIBER2000)
    ri = simulate(leaders, "0101", ConstantTimeGap(), TREIBER2000)
    assert np.max(np.abs(ro.position[0, :, 0] - wobble[0])) < 1e-12
    assert ro.extras["leader_moves"] >= 390  # nearly every step needed the correction
    _assert_same(ro, ri)


@pytest.mark.sumo
def test_shipped_ngsim_leaders_with_calibrated_idm(simulate_sumo):
    """Real leaders (padded to a common horizon) and the project's calibrated HDV model."""
    shipped = pytest.importorskip("mixedplatoon.data.shipped")
    from mixedplatoon.data.model import leader_profiles

    try:
        platoons = shipped.heldout_leaders(30.0)[:6]
        params = idm_preset("calibrated")
    except FileNotFoundError as exc:
        pytest.skip(f"shipped data missing: {exc}")
    leaders = leader_profiles(platoons)
    assert len(set(leaders.n_samples.tolist())) > 1  # unequal lengths: padding is exercised
    ctg_ff = ConstantTimeGap(feedforward_gain=0.4)
    ro = simulate_sumo(leaders, "0101101", ctg_ff, params)
    ri = simulate(leaders, "0101101", ctg_ff, params)
    assert np.max(np.abs(ro.position[:, :, 0] - leaders.position_m)) < 3e-12
    _assert_same(ro, ri)


@pytest.mark.sumo
def test_known_limit_sumo_brakes_by_b_when_b_exceeds_a_min(simulate_sumo):
    """SUMO clamps braking at max(decel, emergencyDecel): with b = 5 > |a_min| it brakes at
    -5 m/s^2 where the project clips at a_min. The engine warns; this documents the limit."""
    leaders = LeaderProfiles.from_speeds([hard_stop()])
    strong = IDMParams(33.3, 1.6, 2.0, 0.73, 5.0, 4.0)
    with pytest.warns(UserWarning, match="can differ"):
        ro = simulate_sumo(leaders, "11111", None, strong)
    ri = simulate(leaders, "11111", None, strong)
    assert ri.accel[0, :-1, 1:].min() == pytest.approx(ACCEL_MIN_MPS2)
    assert ro.accel[0, :-1, 1:].min() == pytest.approx(-5.0)


@pytest.mark.sumo
def test_krauss_is_sumo_krauss_not_idm(simulate_sumo):
    leaders = LeaderProfiles.from_speeds([smooth_then_brake(1200)])
    ro = simulate_sumo(leaders, "111", None, TREIBER2000, car_follow_model="Krauss")
    ri = simulate(leaders, "111", None, TREIBER2000)
    assert ro.extras["car_follow_model"] == "Krauss"
    assert np.array_equal(ro.speed[:, :, 0], leaders.speed_mps)
    assert (ro.collision_step == -1).all()
    # same start, different model: the followers' speeds part by more than rounding
    assert np.allclose(ro.position[:, 0], ri.position[:, 0], rtol=0, atol=1e-12)
    assert np.max(np.abs(ro.speed[:, :, 1:] - ri.speed[:, :, 1:])) > 0.1


@pytest.mark.sumo
def test_bad_arguments(simulate_sumo):
    leaders = LeaderProfiles.from_speeds([np.full(10, 10.0)])
    with pytest.raises(ValueError, match="car-following model 'Wiedemann'"):
        simulate_sumo(leaders, "1", None, TREIBER2000, car_follow_model="Wiedemann")
    with pytest.raises(ValueError, match="has CAVs but no CAV controller"):
        simulate_sumo(leaders, "01", None, TREIBER2000)
    with pytest.raises(ValueError, match="whole milliseconds, got dt = 0.00025"):
        simulate_sumo(leaders, "1", None, TREIBER2000, SimulationOptions(dt_s=0.00025))



@pytest.mark.sumo
def test_hdv_above_its_desired_speed_starts_at_the_fallback_like_internal(simulate_sumo):
    """No IDM equilibrium at 20 m/s > v0 = 17.1 m/s: both engines start the HDV at
    s0 + v T = 0.5 + 20 * 1.49 = 30.3 m and note it. Known limit: above its desired speed
    SUMO brakes at most by decel b = 2.51 m/s^2 and stops at v0 (measured), where the project's
    IDM brakes by its formula; the two agree while IDM's braking exceeds b and meet again."""
    leaders = LeaderProfiles.from_speeds([np.full(100, 20.0)])
    with pytest.warns(InitialStateNote, match="no equilibrium"):
        rs = simulate_sumo(leaders, "1", None, SETA_LANE2_QUICKFIT)
    with pytest.warns(InitialStateNote):
        ri = simulate(leaders, "1", None, SETA_LANE2_QUICKFIT)
    assert rs.gap[0, 0, 1] == pytest.approx(30.3, abs=1e-9)
    assert ri.gap[0, 0, 1] == pytest.approx(30.3, abs=1e-9)
    assert len(rs.extras["notes"]) == 1 and len(ri.extras["notes"]) == 1
    assert ri.speed[0, 1, 1] < 20.0  # it slows towards v0
    assert np.max(np.abs(rs.speed[0, :5] - ri.speed[0, :5])) < 1e-9
    assert rs.accel[0, 4:-1, 1].min() == pytest.approx(-2.51)
    assert rs.speed[0, 10:, 1].max() <= 17.1 + 1e-9
    assert abs(rs.speed[0, -1, 1] - ri.speed[0, -1, 1]) < 0.01
    assert rs.collision_step[0] == ri.collision_step[0] == -1


def test_engine_registry_and_internal_engine():
    leaders = LeaderProfiles.from_speeds([12.0 + np.sin(np.arange(50) * 0.1)])
    internal = get_engine("internal")
    ro = internal(leaders, "101", ConstantTimeGap(), TREIBER2000)
    ri = simulate(leaders, "101", ConstantTimeGap(), TREIBER2000)
    assert np.array_equal(ro.position, ri.position) and ro.extras["engine"] == "internal"
    with pytest.raises(ValueError, match="IDM only, not 'Krauss'"):
        internal(leaders, "1", None, TREIBER2000, car_follow_model="Krauss")
    with pytest.raises(ValueError, match="unknown engine 'aimsun'"):
        get_engine("aimsun")


def test_missing_libsumo_gives_a_clear_error(monkeypatch):
    from mixedplatoon.engines import sumo as sumo_engine

    monkeypatch.setitem(sys.modules, "libsumo", None)  # makes `import libsumo` fail
    with pytest.raises(sumo_engine.SumoNotAvailableError, match=r"mixedplatoon\[sumo\]"):
        sumo_engine.simulate_sumo(LeaderProfiles.from_speeds([np.full(5, 10.0)]), "1", None,
                                  TREIBER2000)
    assert not sumo_engine.sumo_available()


@pytest.mark.sumo
def test_mixed_platoon_with_shipped_m5_same_indexes_as_internal(simulate_sumo):
    """The shipped M_5 (and an M_1 behind an HDV) in SUMO vs internally, on held-out leaders:
    same trajectories, hence the same per-vehicle indexes (docs/spec.md §8)."""
    from mixedplatoon.controllers.rl import ModuleController
    from mixedplatoon.data import heldout_leaders, leader_profiles
    from mixedplatoon.metrics import evaluate

    leaders = leader_profiles(heldout_leaders(30.0)[:2])
    topo = "0000010"
    hdv = idm_preset("calibrated")
    ro = simulate_sumo(leaders, topo, ModuleController(), hdv)
    ri = simulate(leaders, topo, ModuleController(), hdv)
    _assert_same(ro, ri)
    mo, mi = evaluate(ro).vehicles, evaluate(ri).vehicles
    for key in ("dampening_ratio", "running_cost", "fuel_ml_per_s", "min_time_gap_s"):
        np.testing.assert_allclose(mo[key].to_numpy(float), mi[key].to_numpy(float),
                                   rtol=1e-9, atol=1e-9)
