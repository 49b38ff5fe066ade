"""MPC baseline: closed-form and brute-force QP checks, equilibrium, braking, infeasibility."""

import numpy as np
import pytest
from scipy.optimize import minimize

from mixedplatoon.controllers.mpc import MPCController, make_mpc
from mixedplatoon.engines.internal import simulate
from mixedplatoon.physics.idm import TREIBER2000
from mixedplatoon.physics.observe import observe_platoon
from mixedplatoon.physics.rollout import LeaderProfiles
from mixedplatoon.topology import Subsystem, decompose
from mixedplatoon.units import (
    ACCEL_MAX_MPS2,
    ACCEL_MIN_MPS2,
    FREE_FLOW_SPEED_MPS,
    STANDSTILL_SPACING_M,
    VEHICLE_LENGTH_M,
)

L = VEHICLE_LENGTH_M
TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=200000)


def obs_from_gaps(speeds, gaps, accels=None):
    speeds = np.asarray(speeds, float)
    x = np.zeros(len(speeds))
    for i, g in enumerate(gaps, start=1):
        x[i] = x[i - 1] - g - L
    lengths = np.full((1, len(speeds)), L)
    lengths[0, 0] = np.nan
    a = np.zeros(len(speeds)) if accels is None else np.asarray(accels, float)
    return observe_platoon(x[None], speeds[None], a[None], lengths)


def eq_gap(v):
    return v * 1.0 + STANDSTILL_SPACING_M - L


def test_one_step_closed_form():
    """H = 1: u* = (2 c D + h E) / (2 c^2 + h^2 + 1), c = h^2/2 + tau h (then clipped)."""
    h, tau, l_i = 0.1, 1.0, STANDSTILL_SPACING_M
    for v0, vl, gap in ((15.0, 16.0, 18.0), (20.0, 10.0, 40.0), (12.0, 12.5, 15.0)):
        mpc = MPCController(horizon=1, osqp_settings=TIGHT)
        mpc.reset(1, "0")
        a = mpc(obs_from_gaps([vl, v0], [gap]))[0, 1]
        x0 = -(gap + L)  # follower position relative to the leader
        D = vl * h - x0 - h * v0 - tau * v0 - l_i
        E = vl - v0
        c = h * h / 2 + tau * h
        u = np.clip((2 * c * D + h * E) / (2 * c * c + h * h + 1), ACCEL_MIN_MPS2, ACCEL_MAX_MPS2)
        assert a == pytest.approx(u, abs=1e-6)
        assert mpc.last_status[0][0] == "solved"


def brute_force(v0, vl, gap, H, h=0.1, tau=1.0, g_t=0.6, margin=1.0, w_s=1.0):
    """The same QP written independently in the inputs only, solved by SLSQP (hard gaps)."""
    l_i = STANDSTILL_SPACING_M

    def rollout(u):
        v = v0 + h * np.cumsum(u)
        v_prev = np.concatenate([[v0], v[:-1]])
        x = -(gap + L) + np.cumsum(h * v_prev + 0.5 * h * h * u)
        xl = vl * h * np.arange(1, H + 1)
        return x, v, xl

    def cost(u):
        x, v, xl = rollout(u)
        dd = xl - x - tau * v - l_i
        return np.sum(w_s * dd**2 + 0.5 * (vl - v) ** 2) + 0.5 * np.sum(u**2)

    cons = [
        {"type": "ineq", "fun": lambda u: rollout(u)[1]},
        {"type": "ineq", "fun": lambda u: FREE_FLOW_SPEED_MPS - rollout(u)[1]},
        {
            "type": "ineq",
            "fun": lambda u: (lambda x, v, xl: xl - x - L - g_t * v - margin)(*rollout(u)),
        },
    ]
    best = None
    for start in (np.zeros(H), np.full(H, ACCEL_MIN_MPS2), np.full(H, 1.0)):
        res = minimize(
            cost,
            start,
            method="SLSQP",
            bounds=[(ACCEL_MIN_MPS2, ACCEL_MAX_MPS2)] * H,
            constraints=cons,
            options={"ftol": 1e-14, "maxiter": 1000},
        )
        if res.success and (best is None or res.fun < best.fun):
            best = res
    return best


CASES = [
    (15.0, 16.0, 18.0, 1.0),  # interior optimum
    (20.0, 16.0, 13.6, 1.0),  # strong braking: a_min binds
    (3.0, 0.0, 3.5, 1.0),  # stopped leader ahead
    (15.0, 12.0, 10.2, 0.0),  # no spacing weight: only the time-gap constraint keeps distance
]


@pytest.mark.parametrize("v0, vl, gap, w_s", CASES)
def test_short_horizon_matches_brute_force(v0, vl, gap, w_s):
    H = 4
    ref = brute_force(v0, vl, gap, H, w_s=w_s)
    assert ref is not None
    mpc = MPCController(horizon=H, spacing_weight=w_s, osqp_settings=TIGHT)
    mpc.reset(1, "0")
    a = mpc(obs_from_gaps([vl, v0], [gap]))[0, 1]
    plan = mpc.plan(0)
    assert plan["slack"].max() < 1e-6  # the hard problem is feasible: no slack used
    assert np.allclose(plan["a"][0], ref.x, atol=2e-4)
    assert a == pytest.approx(ref.x[0], abs=2e-4)


def test_brute_force_cases_really_bind():
    """Sanity of the parametrised cases: one optimum on a_min, one on the time-gap bound."""
    assert brute_force(20.0, 16.0, 13.6, 4).x.min() == pytest.approx(ACCEL_MIN_MPS2, abs=1e-6)
    u, h, v0, vl, gap = brute_force(15.0, 12.0, 10.2, 4, w_s=0.0).x, 0.1, 15.0, 12.0, 10.2
    v = v0 + h * np.cumsum(u)
    x = -(gap + L) + np.cumsum(h * np.concatenate([[v0], v[:-1]]) + 0.5 * h * h * u)
    slack = vl * h * np.arange(1, 5) - x - L - 0.6 * v - 1.0
    assert slack.min() == pytest.approx(0.0, abs=1e-6)


def test_equilibrium_is_kept():
    v = 15.0
    leaders = LeaderProfiles.from_speeds([np.full(120, v)])
    mpc = MPCController()
    r = simulate(leaders, "00000", mpc, TREIBER2000)
    assert np.abs(r.accel[0, :-1, 1:]).max() < 1e-3
    assert np.abs(r.speed[0, :, 1:] - v).max() < 1e-3
    assert mpc.n_fallbacks == 0
    # one step from equilibrium by hand: all commands ~0
    mpc.reset(1, "00000")
    a = mpc(obs_from_gaps([v] * 6, [eq_gap(v)] * 5))
    assert np.abs(a).max() < 1e-3


def test_braking_leader_no_collision_and_time_gap():
    speeds = np.concatenate([np.full(50, 20.0), np.maximum(20.0 - 0.35 * np.arange(1, 151), 0.0)])
    leaders = LeaderProfiles.from_speeds([speeds, np.full(200, 20.0)])
    mpc = MPCController(horizon=30)
    r = simulate(leaders, "0000", mpc, TREIBER2000)
    assert np.all(r.collision_step == -1)
    gap, v = r.gap[:, :, 1:], r.speed[:, :, 1:]
    assert np.all(gap >= 0.6 * v + 1.0 - 0.05)  # g_t v + margin, to solver tolerance
    assert mpc.n_fallbacks == 0
    assert r.speed[0, -1, 1:].max() < 0.5  # the platoon behind the stopping leader stops too


def test_subsystems_from_strategy_and_explicit():
    topo = "0010000000"
    mpc = MPCController(strategy="non-cooperative", horizon=10)
    mpc.reset(2, topo)
    assert [s.size for s in mpc.active_subsystems] == [1] * 9
    subs = decompose("1" * 3 + "0" * 7, strategy="2-2-3")  # the run of 7 CAVs cut 2-2-3
    mpc = MPCController(horizon=10)
    mpc.reset(1, topo, subsystems=[Subsystem(0, (1, 2))] + subs)
    assert [s.size for s in mpc.active_subsystems] == [2, 2, 2, 3]
    assert mpc.problem_size(5) == (2 * 5 * 11 + 5 * 10 + 5, 5 * 5 * 10 + 3 * 5)
    a = mpc(obs_from_gaps([15.0] * 11, [eq_gap(15.0)] * 10))
    assert a[0, 3] == 0.0 and np.abs(a).max() < 1e-3  # HDV 3 untouched
    with pytest.raises(ValueError, match="not CAVs"):
        mpc.reset(1, topo, subsystems=[Subsystem(2, (3,))])
    with pytest.raises(ValueError, match="leader_prediction"):
        MPCController(leader_prediction="oracle")
    with pytest.raises(ValueError, match="horizon 0"):
        MPCController(horizon=0)
    with pytest.raises(ValueError, match="a_min < 0 < a_max"):
        MPCController(a_min_mps2=1.0)


def test_constant_accel_prediction_anticipates():
    """A braking leader predicted as braking gives a harder brake than constant speed."""
    obs = obs_from_gaps([15.0, 15.0], [eq_gap(15.0)], accels=[-3.0, 0.0])
    cmds = {}
    for pred in ("constant-speed", "constant-accel"):
        mpc = make_mpc(leader_prediction=pred, horizon=30, osqp_settings=TIGHT)
        mpc.reset(1, "0")
        cmds[pred] = mpc(obs)[0, 1]
    assert cmds["constant-accel"] < cmds["constant-speed"] - 0.3


@pytest.mark.parametrize("per_step", [False, True])
def test_infeasible_time_gap_soft_slack_brakes(per_step):
    # 3 m gap at 20 m/s behind a 20 m/s leader: g_t v + m = 13 m cannot be reached in time
    obs = obs_from_gaps([20.0, 20.0], [3.0])
    mpc = MPCController(horizon=20, slack_per_step=per_step)
    mpc.reset(1, "0")
    a = mpc(obs)[0, 1]
    assert mpc.last_status[0][0] in ("solved", "solved inaccurate")
    assert mpc.n_fallbacks == 0 and mpc.max_slack > 1.0
    assert a < -2.0  # it brakes to reopen the gap


def test_infeasible_hard_constraint_falls_back_to_braking():
    obs = obs_from_gaps([20.0, 20.0], [3.0])
    mpc = MPCController(horizon=20, soft_time_gap=False)
    mpc.reset(1, "0")
    a = mpc(obs)[0, 1]
    assert mpc.last_status[0][0] == "primal infeasible"
    assert mpc.n_fallbacks == 1
    assert a == pytest.approx(ACCEL_MIN_MPS2)


def test_solver_failure_uses_ctg_fallback():
    # iteration limit: status "maximum iterations reached" -> ctg law when the gap is safe
    obs = obs_from_gaps([16.0, 15.0], [eq_gap(15.0) + 2.0])
    mpc = MPCController(osqp_settings=dict(max_iter=1, check_termination=1))
    mpc.reset(1, "0")
    a = mpc(obs)[0, 1]
    assert mpc.n_fallbacks == 1
    assert a == pytest.approx(0.2 * 2.0 + 0.6 * 1.0)


def test_batch_equals_single_platoons():
    """Each platoon's QP is independent: the batched call equals one call per platoon."""
    states = [
        ([16.0, 15.0, 15.5], [eq_gap(15.0) + 2.0, eq_gap(15.5)]),
        ([12.0, 14.0, 13.0], [10.0, 12.0]),
    ]
    singles = []
    for speeds, gaps in states:
        mpc = MPCController(horizon=20, osqp_settings=TIGHT)
        mpc.reset(1, "00")
        singles.append(mpc(obs_from_gaps(speeds, gaps))[0])
    o = [obs_from_gaps(s, g) for s, g in states]
    both = observe_platoon(
        np.vstack([x.position for x in o]),
        np.vstack([x.speed for x in o]),
        np.vstack([x.accel for x in o]),
        np.array([[np.nan, L, L]] * 2),
    )
    mpc = MPCController(horizon=20, osqp_settings=TIGHT)
    mpc.reset(2, "00")
    assert np.allclose(mpc(both), np.vstack(singles), atol=1e-6)
    assert np.abs(singles[0] - singles[1]).max() > 0.1  # the two states really differ


def test_long_cav_run_two_subsystems_dampens():
    """7 CAVs = M_5 + M_2 (CAV 5 leads the second QP): no collision, oscillation dampened."""
    t = np.arange(300) * 0.1
    leaders = LeaderProfiles.from_speeds([15.0 + 2.0 * np.sin(2 * np.pi * t / 10.0)])
    mpc = MPCController(horizon=30)
    r = simulate(leaders, "0000000", mpc, TREIBER2000)
    assert [s.size for s in mpc.active_subsystems] == [5, 2]
    assert r.collision_step[0] == -1 and mpc.n_fallbacks == 0
    a = r.accel[0, :-1]
    assert np.linalg.norm(a[:, 7]) / np.linalg.norm(a[:, 0]) < 0.7


def test_upstream_plan_is_the_next_subsystems_forecast():
    """With use_upstream_plan the second QP's leader forecast is the first QP's plan of CAV 2."""
    obs = obs_from_gaps([15.0, 16.0, 15.0, 15.5], [eq_gap(16.0) - 3.0, eq_gap(15.0) + 2.0, 20.0])
    subs = [Subsystem(0, (1, 2)), Subsystem(2, (3,))]
    mpc = MPCController(horizon=20, subsystems=subs, osqp_settings=TIGHT)
    mpc.reset(1, "000")
    a = mpc(obs)
    plan = mpc.plan(0)
    # rebuild the second subsystem's vectors with the first plan as an explicit upstream
    x_abs = plan["x"][1] + obs.position[0, 0]
    q_up, lo_up, up_up = mpc.qp_vectors(
        obs, subs[1], (x_abs[None], plan["v"][1][None], np.ones(1, bool))
    )
    q_cs, lo_cs, _ = mpc.qp_vectors(obs, subs[1])
    assert np.abs(q_up - q_cs).max() > 1.0  # CAV 2 plans to change speed: forecasts differ
    solo = MPCController(horizon=20, subsystems=subs, osqp_settings=TIGHT, use_upstream_plan=False)
    solo.reset(1, "000")
    b = solo(obs)
    assert np.allclose(a[0, :3], b[0, :3], atol=1e-6)  # the first subsystem is unaffected
    assert abs(a[0, 3] - b[0, 3]) > 1e-3  # the second one uses the plan
    # and the command equals a solve of the QP built from that upstream forecast
    import osqp

    qp = mpc._qps[1]
    s = osqp.OSQP()
    s.setup(qp.P, q_up[0], qp.A, lo_up[0], up_up[0], **mpc.settings())
    assert s.solve(raise_error=False).x[qp.u0][0] == pytest.approx(a[0, 3], abs=1e-6)
