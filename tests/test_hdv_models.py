"""HDV car-following models (physics.hdv): each batched stepper inside the project's rollout
against a plain scalar per-vehicle loop over its scalar reference formula, hand-checked
formulas and equilibria, and the named errors of the registry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mixedplatoon.engines.internal import simulate
from mixedplatoon.physics.hdv import (
    FVDParams,
    GippsParams,
    HDMParams,
    HDVModelError,
    equilibrium_gap,
    hdv_preset,
    params_from_dict,
    resolve_hdv,
)
from mixedplatoon.physics.hdv.fvd import fvd_acceleration
from mixedplatoon.physics.hdv.gipps import gipps_speed
from mixedplatoon.physics.hdv.hdm import hdm_acceleration
from mixedplatoon.physics.idm import TREIBER2000, IDMParams, idm_acceleration
from mixedplatoon.physics.rollout import LeaderProfiles, SimulationOptions
from mixedplatoon.units import ACCEL_MAX_MPS2, ACCEL_MIN_MPS2, DT_S, VEHICLE_LENGTH_M

GIPPS = GippsParams(18.0, 1.5, 3.0, 3.3, 2.0, 0.8)
HDM_PLAIN = HDMParams(17.0, 1.4, 1.5, 1.2, 1.8, 4.0, reaction_time_s=0.4)
HDM_FULL = HDMParams(17.0, 1.4, 1.5, 1.2, 1.8, 4.0, reaction_time_s=0.5, anticipated_vehicles=3,
                     temporal_anticipation=True, gap_error_rel=0.05,
                     inverse_ttc_error_per_s=0.02, error_correlation_time_s=10.0)
FVD = FVDParams(7.0, 8.0, 0.12, 1.5, 0.5, 0.4)


def _leader(n=400, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT_S
    return np.clip(11 + 3 * np.sin(2 * np.pi * t / rng.uniform(15, 25)) + rng.normal(0, 0.05, n)
                   .cumsum() * 0.05, 0.5, None)


def scalar_platoon(speeds, x0, leader_length, n_followers, p, seed=0):
    """A plain per-vehicle, per-step loop: each follower's command from its model's scalar
    formula on the state its reaction time ago, then the simulator's bounds and ballistic
    update. Returns lists [t][i] of x, v, a."""
    dt = DT_S
    lx = [x0]
    for t in range(1, len(speeds)):
        lx.append(lx[-1] + (speeds[t - 1] + speeds[t]) * dt / 2)
    la = [(speeds[t + 1] - speeds[t]) / dt for t in range(len(speeds) - 1)] + [0.0]
    v = [float(speeds[0])] * (n_followers + 1)
    x = [lx[0]]
    for i in range(1, n_followers + 1):
        pred_len = leader_length if i == 1 else VEHICLE_LENGTH_M
        x.append(x[i - 1] - float(equilibrium_gap(p, v[i])) - pred_len)
    a = [la[0]] + [0.0] * n_followers
    delay = round(float(getattr(p, "reaction_time_s", 0.0)) / dt)
    if isinstance(p, GippsParams):
        delay -= 1  # Gipps: the speed one step ahead comes from the state tau - dt ago
    hist = []
    errors = isinstance(p, HDMParams) and p.has_errors
    if errors:
        rng = np.random.default_rng((seed, 0x48))
        w = rng.standard_normal((2, 1, n_followers))
        decay = math.exp(-dt / p.error_correlation_time_s)
    xs, vs, as_ = [], [], []
    for t in range(len(speeds)):
        xs.append(list(x))
        vs.append(list(v))
        gaps = [math.nan] + [x[i - 1] - x[i] - (leader_length if i == 1 else VEHICLE_LENGTH_M)
                             for i in range(1, n_followers + 1)]
        hist.append((list(v), gaps, list(a)))
        if t == len(speeds) - 1:
            as_.append(list(a))
            break
        ov, og, oa = hist[max(t - delay, 0)]
        new_x, new_v, new_a = [lx[t + 1]], [speeds[t + 1]], [la[t]]
        for i in range(1, n_followers + 1):
            if isinstance(p, GippsParams):
                cmd = (gipps_speed(ov[i], og[i], ov[i - 1], p) - v[i]) / dt
            elif isinstance(p, HDMParams):
                cmd = hdm_acceleration(ov[i], oa[i], [og[k] for k in range(i, 0, -1)],
                                       [ov[k] for k in range(i - 1, -1, -1)], p,
                                       float(w[0, 0, i - 1]) if errors else 0.0,
                                       float(w[1, 0, i - 1]) if errors else 0.0)
            elif isinstance(p, FVDParams):
                cmd = fvd_acceleration(v[i], gaps[i], v[i - 1], p)
            else:
                cmd = float(idm_acceleration(v[i], gaps[i], v[i - 1], p))
            cmd = min(max(cmd, ACCEL_MIN_MPS2), ACCEL_MAX_MPS2)
            cmd = min(max(cmd, -v[i] / dt), (50.0 - v[i]) / dt)
            vn = max(0.0, v[i] + cmd * dt)
            new_x.append(x[i] + (v[i] + vn) * dt / 2)
            new_v.append(vn)
            new_a.append((vn - v[i]) / dt)
        if errors:
            w = w * decay + math.sqrt(1 - decay * decay) * rng.standard_normal(w.shape)
        as_.append(new_a)
        a = list(new_a)
        a[0] = la[t + 1]
        x, v = new_x, new_v
    return np.array(xs), np.array(vs), np.array(as_)


@pytest.mark.parametrize("params", [TREIBER2000, GIPPS, HDM_PLAIN, HDM_FULL, FVD],
                         ids=["idm", "gipps", "hdm-delay", "hdm-full", "fvd"])
def test_batched_model_equals_scalar_reference(params):
    speeds = [_leader(400, 1), _leader(400, 2)]
    lp = LeaderProfiles.from_speeds(speeds, initial_positions_m=[50.0, -7.0],
                                    lengths_m=[4.2, 5.1])
    batched = simulate(lp, "11111", None, params, SimulationOptions(seed=3))
    for b in (0, 1) if not (isinstance(params, HDMParams) and params.has_errors) else (0,):
        one = lp if b == 0 else LeaderProfiles.from_speeds(
            [speeds[1]], initial_positions_m=[-7.0], lengths_m=[5.1])
        r = batched if b == 0 else simulate(one, "11111", None, params,
                                            SimulationOptions(seed=3))
        if isinstance(params, HDMParams) and params.has_errors:  # noise drawn per platoon
            r = simulate(LeaderProfiles.from_speeds([speeds[0]], initial_positions_m=[50.0],
                                                    lengths_m=[4.2]),
                         "11111", None, params, SimulationOptions(seed=3))
            bb = 0
        else:
            bb = b if b == 0 else 0
        xs, vs, as_ = scalar_platoon(list(speeds[b]), [50.0, -7.0][b], [4.2, 5.1][b], 5,
                                     params, seed=3)
        np.testing.assert_allclose(r.position[bb], xs, atol=1e-8, rtol=0)
        np.testing.assert_allclose(r.speed[bb], vs, atol=1e-8, rtol=0)
        np.testing.assert_allclose(r.accel[bb], as_, atol=1e-8, rtol=0)
        # the two platoons of one batched call equal two separate calls
        if b == 1:
            np.testing.assert_allclose(batched.position[1], r.position[0], atol=1e-9)
    assert batched.collision_step.tolist() == [-1, -1]


def test_gipps_by_hand_and_equilibrium():
    p = GippsParams(20.0, 1.7, 3.0, 3.0, 2.0, 1.0)
    v, s, vl = 10.0, 25.0, 9.0
    v_acc = 10 + 2.5 * 1.7 * 1.0 * (1 - 0.5) * math.sqrt(0.525)
    v_dec = -3.0 + math.sqrt(9.0 + 3.0 * (2 * 23.0 - 10.0 + 81.0 / 3.0))
    assert gipps_speed(v, s, vl, p) == pytest.approx(min(v_acc, v_dec), rel=1e-12)
    for speed in (0.0, 5.0, 15.0):  # at s_e = s0 + 1.5 v tau (b = b_hat) the speed is kept
        gap = float(equilibrium_gap(p, speed))
        assert gap == pytest.approx(2.0 + 1.5 * speed)
        assert gipps_speed(speed, gap, speed, p) == pytest.approx(speed, abs=1e-9)
    # free road: v_acc reaches V and stays there
    assert gipps_speed(20.0, 1e6, 20.0, p) == pytest.approx(20.0)


def test_idm_delay_equilibria_and_fvd_by_hand():
    for speed in (3.0, 12.0):
        gap = float(equilibrium_gap(HDM_FULL, speed))
        # multi-anticipation with the 1/C_m normalisation keeps IDM's equilibrium
        acc = hdm_acceleration(speed, 0.0, [gap, gap, gap], [speed] * 3, HDM_FULL)
        assert acc == pytest.approx(0.0, abs=1e-9)
        assert float(idm_acceleration(speed, gap, speed, HDM_FULL.idm())) == pytest.approx(
            0.0, abs=1e-9)
        s_f = float(equilibrium_gap(FVD, speed))
        assert fvd_acceleration(speed, s_f, speed, FVD) == pytest.approx(0.0, abs=1e-9)
    v_opt = 7.0 + 8.0 * math.tanh(0.12 * 20.0 - 1.5)
    assert fvd_acceleration(10.0, 20.0, 11.0, FVD) == pytest.approx(
        0.5 * (v_opt - 10.0) + 0.4 * 1.0)
    # n_a = 1, no anticipation, no errors: HDM is IDM
    assert hdm_acceleration(10.0, 0.5, [20.0], [9.0], HDM_PLAIN) == pytest.approx(
        float(idm_acceleration(10.0, 20.0, 9.0, HDM_PLAIN.idm())))


def test_reaction_delay_acts_on_old_state():
    """A leader step: an HDM follower with T' = 0.5 s reacts exactly 5 steps later than IDM."""
    v = np.r_[np.full(30, 10.0), np.full(100, 12.0)]
    lp = LeaderProfiles.from_speeds([v])
    idm_p = HDM_PLAIN.idm()
    base = simulate(lp, "1", None, idm_p)
    late = simulate(lp, "1", None, HDMParams(**{**HDM_PLAIN.__dict__, "reaction_time_s": 0.5}))
    first = np.flatnonzero(np.abs(base.accel[0, :, 1]) > 1e-9)[0]
    first_late = np.flatnonzero(np.abs(late.accel[0, :, 1]) > 1e-9)[0]
    assert first_late - first == 5


def test_per_follower_parameters_and_determinism():
    lp = LeaderProfiles.from_speeds([_leader(300, 4), _leader(300, 5)])
    het = GippsParams(np.array([16.0, 18.0, 20.0]), 1.5, 3.0, 3.3, 2.0, 0.8)
    r = simulate(lp, "111", None, het)
    for i, v0 in enumerate((16.0, 18.0, 20.0)):
        one = simulate(lp, "1" * (i + 1), None,
                       GippsParams(np.array([16.0, 18.0, 20.0][: i + 1]), 1.5, 3.0, 3.3, 2.0, 0.8))
        np.testing.assert_allclose(r.speed[:, :, : i + 2], one.speed, atol=1e-12)
        assert v0 > 0
    a = simulate(lp, "1111", None, HDM_FULL, SimulationOptions(seed=9))
    b = simulate(lp, "1111", None, HDM_FULL, SimulationOptions(seed=9))
    c = simulate(lp, "1111", None, HDM_FULL, SimulationOptions(seed=10))
    assert np.array_equal(a.speed, b.speed) and not np.allclose(a.speed, c.speed)


def test_mixed_platoon_runs_with_every_model():
    from mixedplatoon.controllers.linear import ConstantTimeGap

    lp = LeaderProfiles.from_speeds([_leader(300, 6)])
    for p in (GIPPS, HDM_FULL, FVD):
        r = simulate(lp, "1011", ConstantTimeGap(), p)
        assert r.collision_step[0] == -1 and np.all(np.isfinite(r.speed))


def test_named_errors():
    with pytest.raises(HDVModelError, match="unknown HDV model 'krauss'"):
        hdv_preset("krauss")
    with pytest.raises(HDVModelError, match="unknown gipps preset 'nope'"):
        hdv_preset("gipps", "nope")
    with pytest.raises(HDVModelError, match="unknown HDV"):
        resolve_hdv("nonsense")
    with pytest.raises(HDVModelError, match="missing reaction_time_s"):
        params_from_dict("gipps", {k: 1.0 for k in ("desired_speed_mps", "max_accel_mps2",
                                                     "comfort_decel_mps2", "min_gap_m",
                                                     "leader_decel_estimate_mps2")})
    good = dict(GIPPS.__dict__)
    with pytest.raises(HDVModelError, match="reaction_time_s = nan is not a finite number"):
        params_from_dict("gipps", {**good, "reaction_time_s": float("nan")})
    with pytest.raises(HDVModelError, match="unknown colour"):
        params_from_dict("gipps", {**good, "colour": 1.0})
    with pytest.raises(HDVModelError, match="must be finite and > 0"):
        GippsParams(desired_speed_mps=-1.0)
    with pytest.raises(HDVModelError, match="not a multiple of the time step"):
        simulate(LeaderProfiles.from_speeds([np.full(20, 5.0)]), "1", None,
                 GippsParams(reaction_time_s=0.25))
    assert params_from_dict("gipps", good) == GIPPS
    assert resolve_hdv("treiber2000") == TREIBER2000 and isinstance(
        resolve_hdv("idm:treiber2000"), IDMParams)


def test_heterogeneous_drivers_are_seeded_whole_driver_draws():
    from mixedplatoon.physics.hdv.population import DriverPopulation

    drivers = np.array([[1.0, 2.5], [2.0, 3.0], [3.5, 4.0]])  # (s0, b) of three drivers
    pop = DriverPopulation(GIPPS, ("min_gap_m", "comfort_decel_mps2"), drivers, seed=5)
    p = pop.draw(4, 6)
    v, a = np.asarray(p.min_gap_m), np.asarray(p.comfort_decel_mps2)
    assert v.shape == (4, 6) and p.reaction_time_s == GIPPS.reaction_time_s
    # every HDV is one whole driver: its (V, a) is a row of the population
    pairs = set(zip(v.ravel().tolist(), a.ravel().tolist(), strict=True))
    assert pairs <= {tuple(r) for r in drivers.tolist()} and len(pairs) > 1
    assert np.array_equal(v, np.asarray(pop.draw(4, 6).min_gap_m))
    other = DriverPopulation(GIPPS, pop.names, drivers, seed=6).draw(4, 6)
    assert not np.array_equal(v, np.asarray(other.min_gap_m))
    lp = LeaderProfiles.from_speeds([_leader(300, 7)] * 4)
    r1 = simulate(lp, "111111", None, pop)
    r2 = simulate(lp, "111111", None, p)
    assert np.array_equal(r1.speed, r2.speed)
    # the four identical leaders see different drivers
    assert not np.allclose(r1.position[0], r1.position[1])
    with pytest.raises(HDVModelError, match="suffix must be"):
        resolve_hdv("gipps:gipps1981+colour")
