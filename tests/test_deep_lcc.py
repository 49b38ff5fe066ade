"""DeeP-LCC (controllers.deep_lcc) against an independent linear model of the mixed platoon.

The linear model is the linearised optimal-velocity model (OVM) of the DeeP-LCC paper: an HDV
accelerates by alpha (V'(s*) s~ - v~) + beta (v~_pred - v~), a CAV by its input, the head vehicle's
velocity error is the external input; spacings and speeds advance by the simulator's trapezoid
update. Its data are noise-free, so the fundamental lemma holds exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mixedplatoon.controllers.deep_lcc import (
    DeepLCC,
    DeepLCCData,
    DeepLCCProblem,
    RankConditionError,
    check_rank,
    collect_data,
    hankel,
    min_data_length,
)

H = 0.1
# OVM of the paper: alpha 0.6, beta 0.9, V(s) = v_max / 2 (1 - cos(pi (s - s_st) / (s_go - s_st)))
ALPHA, BETA, V_MAX, S_ST, S_GO = 0.6, 0.9, 30.0, 5.0, 35.0
V_STAR = 15.0
S_STAR = math.acos(1 - 2 * V_STAR / V_MAX) / math.pi * (S_GO - S_ST) + S_ST
A1 = ALPHA * V_MAX / 2 * math.pi / (S_GO - S_ST) * math.sin(math.pi * (S_STAR - S_ST)
                                                            / (S_GO - S_ST))


class LinearPlatoon:
    """Linearised OVM platoon in error coordinates, state (s~_i, v~_i) per follower."""

    def __init__(self, topology: str):
        self.topo = [int(c) for c in topology]
        self.n = len(self.topo)
        self.cavs = [i for i, t in enumerate(self.topo) if t == 0]

    def accel(self, s: np.ndarray, v: np.ndarray, v_head: float, u: np.ndarray) -> np.ndarray:
        v_pred = np.r_[v_head, v[:-1]]
        a = A1 * s - ALPHA * v + BETA * (v_pred - v)
        a[self.cavs] = u
        return a

    def step(self, s: np.ndarray, v: np.ndarray, e_now: float, e_next: float,
             u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = self.accel(s, v, e_now, u)
        v_new = v + H * a
        v_pred, v_pred_new = np.r_[e_now, v[:-1]], np.r_[e_next, v_new[:-1]]
        s_new = s + 0.5 * H * (v_pred + v_pred_new) - 0.5 * H * (v + v_new)
        return s_new, v_new, a[self.cavs]

    def output(self, s: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.r_[v, s[self.cavs]]

    def run(self, s: np.ndarray, v: np.ndarray, u: np.ndarray, e: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Samples k = 0..K-1 with the controller's pairing (u_k = input of step k-1; e_k,
        y_k at k): returns (u_samples, e, y, final s, final v); u (K-1, m) are the inputs."""
        k_len = len(e)
        us = np.zeros((k_len, len(self.cavs)))
        ys = np.zeros((k_len, self.n + len(self.cavs)))
        for k in range(k_len):
            ys[k] = self.output(s, v)
            if k == k_len - 1:
                break
            s, v, a = self.step(s, v, e[k], e[k + 1], u[k])
            us[k + 1] = a
        return us, e.copy(), ys, s, v


def linear_data(topology: str, length: int, seed: int = 0) -> DeepLCCData:
    lin = LinearPlatoon(topology)
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (length, len(lin.cavs)))
    e = rng.uniform(-1, 1, length)
    us, e, ys, _, _ = lin.run(np.zeros(lin.n), np.zeros(lin.n), u, e)
    return DeepLCCData(us, e, ys, V_STAR, 2 * lin.n)


def test_hankel_layout():
    w = np.arange(10.0).reshape(5, 2)  # w(k) = (2k, 2k + 1)
    hk = hankel(w, 3)
    assert hk.shape == (6, 3)
    np.testing.assert_array_equal(hk[:, 1], [2, 3, 4, 5, 6, 7])
    np.testing.assert_array_equal(hk[4:, 2], [8, 9])


@pytest.mark.parametrize("topology", ["01111", "10110"])
def test_hankel_prediction_equals_linear_system(topology):
    """Noise-free data of the linearised OVM: Y_f g reproduces the simulated future to 1e-6."""
    lin = LinearPlatoon(topology)
    tini, n_h = 10, 25
    m = len(lin.cavs)
    t_min = min_data_length(m, tini + n_h, 2 * lin.n)
    data = linear_data(topology, t_min, seed=1)
    pr = DeepLCCProblem(data, lin.n, [c + 1 for c in lin.cavs], tini, n_h, 1.0, 0.5, 0.1,
                        100.0, 1e4, -5.0, 2.0, 0.6, 20.0)
    rng = np.random.default_rng(7)
    s0, v0 = rng.normal(0, 1, lin.n), rng.normal(0, 1, lin.n)
    u = rng.uniform(-1, 1, (tini + n_h, m))
    e = rng.uniform(-1, 1, tini + n_h)
    us, e, ys, _, _ = lin.run(s0, v0, u, e)
    pred = pr.predict(us[:tini].ravel(), e[:tini], ys[:tini].ravel(), us[tini:].ravel(),
                      e[tini:])
    np.testing.assert_allclose(pred, ys[tini:].ravel(), rtol=0, atol=1e-6)
    # a prediction that ignores the past window is wrong (the test can fail)
    wrong = pr.predict(us[:tini].ravel(), e[:tini], 0 * ys[:tini].ravel(), us[tini:].ravel(),
                       e[tini:])
    assert np.abs(wrong - ys[tini:].ravel()).max() > 1e-2


def model_mpc(lin: LinearPlatoon, s: np.ndarray, v: np.ndarray, e_now: float, n_h: int,
              weights: tuple[float, float, float], a_bounds: tuple[float, float],
              spacing_lo: np.ndarray, spacing_hi: float, g_t: float) -> np.ndarray:
    """Model-based MPC with the true linear model: the same cost and constraints as DeeP-LCC,
    future head velocity error 0, decision u(t..t+N-1); returns the first input (m,)."""
    import osqp
    import scipy.sparse as sp

    m, n = len(lin.cavs), lin.n
    p = n + m
    # outputs over the horizon are affine in the inputs: y = F uf + y0 (by superposition)
    def outputs(uf: np.ndarray) -> np.ndarray:
        ss, vv, e_prev = s.copy(), v.copy(), e_now
        out = []
        for k in range(n_h):
            ss, vv, _ = lin.step(ss, vv, e_prev, 0.0, uf[k])
            e_prev = 0.0
            out.append(lin.output(ss, vv))
        return np.concatenate(out)

    y0 = outputs(np.zeros((n_h, m)))
    f = np.column_stack([outputs(np.eye(n_h * m)[j].reshape(n_h, m)) - y0
                         for j in range(n_h * m)])
    wv, ws, wu = weights
    q = np.tile(np.r_[np.full(n, wv), np.full(m, ws)], n_h)
    hess = f.T @ (q[:, None] * f) + wu * np.eye(n_h * m)
    lin_term = f.T @ (q * y0)
    rows_lo, rows_hi = [], []
    for k in range(n_h):
        for j, c in enumerate(lin.cavs):
            r = np.zeros(n_h * p)
            r[k * p + n + j] = 1.0
            rows_hi.append(r.copy())
            r[k * p + c] = -g_t
            rows_lo.append(r)
    g_lo, g_hi = np.array(rows_lo) @ f, np.array(rows_hi) @ f
    a = np.vstack([np.eye(n_h * m), g_lo, g_hi])
    lo = np.r_[np.full(n_h * m, a_bounds[0]), np.tile(spacing_lo, n_h) - np.array(rows_lo) @ y0,
               np.full(n_h * m, -1e30)]
    hi = np.r_[np.full(n_h * m, a_bounds[1]), np.full(n_h * m, 1e30),
               spacing_hi - np.array(rows_hi) @ y0]
    solver = osqp.OSQP()
    solver.setup(sp.triu(sp.csc_matrix(hess), format="csc"), lin_term, sp.csc_matrix(a), lo, hi,
                 verbose=False, eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polishing=True)
    res = solver.solve()
    assert res.info.status == "solved"
    return res.x[:m]


@pytest.mark.parametrize("topology, spacing_lo", [("01111", -0.5), ("10110", -0.8)])
def test_exact_deep_lcc_equals_model_mpc(topology, spacing_lo):
    """lambda_g = 0, lambda_y = inf on exact data: DeeP-LCC's first command is the model-based
    MPC's (same horizon, weights and constraints), to solver tolerance; the constraints bind."""
    import osqp
    import scipy.sparse as sp

    lin = LinearPlatoon(topology)
    tini, n_h = 10, 25
    m = len(lin.cavs)
    data = linear_data(topology, min_data_length(m, tini + n_h, 2 * lin.n), seed=3)
    weights, a_bounds, g_t, s_hi = (1.0, 0.5, 0.1), (-1.0, 0.3), 0.6, 3.0
    pr = DeepLCCProblem(data, lin.n, [c + 1 for c in lin.cavs], tini, n_h, *weights, 0.0,
                        math.inf, *a_bounds, g_t, s_hi)
    rng = np.random.default_rng(11)
    s0, v0 = rng.normal(0, 0.5, lin.n), rng.normal(0, 0.5, lin.n)
    us, e, ys, s_now, v_now = lin.run(s0, v0, rng.uniform(-1, 1, (tini, m)),
                                      rng.uniform(-1, 1, tini))
    lo_vec = np.full(m, spacing_lo)
    q, lo, hi = pr.vectors(us.reshape(1, -1), e[None], ys.reshape(1, -1), lo_vec[None])
    solver = osqp.OSQP()
    solver.setup(pr.P, q[0], pr.A, lo[0], hi[0], verbose=False, eps_abs=1e-8, eps_rel=1e-8,
                 max_iter=400000, polishing=True)
    res = solver.solve(raise_error=False)  # P is singular (lambda_g = 0): judged by the value
    u_data = pr.first_input(res.x)
    u_model = model_mpc(lin, s_now, v_now, e[-1], n_h, weights, a_bounds, lo_vec, s_hi, g_t)
    np.testing.assert_allclose(u_data, u_model, atol=1e-5)
    # the bounds matter here: without them the model MPC's command differs
    u_free = model_mpc(lin, s_now, v_now, e[-1], n_h, weights, (-50.0, 50.0), lo_vec - 100,
                       s_hi + 100, g_t)
    assert np.abs(u_free - u_model).max() > 1e-3
    del sp


def test_closed_form_equals_model_mpc_where_no_bound_binds():
    """The closed-form optimum (no inequality row active) against the model-based MPC written
    above, on exact data: equal where the bounds are loose, refused where they bind."""
    lin = LinearPlatoon("10110")
    tini, n_h = 10, 25
    m = len(lin.cavs)
    data = linear_data("10110", min_data_length(m, tini + n_h, 2 * lin.n), seed=3)
    weights = (1.0, 0.5, 0.1)
    rng = np.random.default_rng(11)
    s0, v0 = rng.normal(0, 0.5, lin.n), rng.normal(0, 0.5, lin.n)
    us, e, ys, s_now, v_now = lin.run(s0, v0, rng.uniform(-1, 1, (tini, m)),
                                      rng.uniform(-1, 1, tini))
    for a_bounds, spacing_lo, s_hi, binds in [((-50.0, 50.0), -100.8, 103.0, False),
                                              ((-1.0, 0.3), -0.8, 3.0, True)]:
        pr = DeepLCCProblem(data, lin.n, [c + 1 for c in lin.cavs], tini, n_h, *weights, 0.0,
                            math.inf, *a_bounds, 0.6, s_hi)
        lo_vec = np.full(m, spacing_lo)
        q, lo, hi = pr.vectors(us.reshape(1, -1), e[None], ys.reshape(1, -1), lo_vec[None])
        g, ok = pr.closed_form(q, lo, hi)
        assert bool(ok[0]) is not binds
        if not binds:
            u_model = model_mpc(lin, s_now, v_now, e[-1], n_h, weights, a_bounds, lo_vec, s_hi,
                                0.6)
            np.testing.assert_allclose(pr.first_input(g[0]), u_model, atol=1e-6)


def test_closed_form_is_the_qp_optimum_behind_a_field_leader():
    """On the states of a run behind a field leader (1 CAV + 4 HDVs, the published case), the
    closed form is taken on most steps and equals a tight OSQP solve of the whole QP there;
    with a bound made to bind, the active set equals the tight solve of that QP."""
    import osqp

    from mixedplatoon import api

    seen = []

    class Recording(DeepLCC):
        def step_vectors(self, obs):
            q, lo, hi = super().step_vectors(obs)
            seen.append((q, lo, hi))
            return q, lo, hi

    ctrl = Recording()
    api.simulate("01111", "A:1003-996", ctrl, duration_s=20.0)
    assert ctrl.n_closed_form + ctrl.n_active_set + ctrl.n_osqp == len(seen) == 200
    assert ctrl.n_closed_form >= 150 and ctrl.n_fallbacks == 0
    pr = ctrl.problem
    solver = osqp.OSQP()
    solver.setup(pr.P, seen[0][0][0], pr.A, seen[0][1][0], seen[0][2][0], verbose=False,
                 eps_abs=1e-9, eps_rel=1e-9, max_iter=200000, polishing=True)
    checked = 0
    for q, lo, hi in seen[10::19]:
        g, ok = pr.closed_form(q, lo, hi)
        if not ok[0]:
            continue
        solver.update(q=q[0], l=lo[0], u=hi[0])
        res = solver.solve(raise_error=False)
        np.testing.assert_allclose(pr.first_input(g[0]), pr.first_input(res.x), atol=1e-5)
        checked += 1
        # the first step's acceleration bound just below the optimum: the closed form is
        # refused, and the active set gives the tight solve of that QP, on its bound
        hi2 = hi.copy()
        bound = pr.first_input(g[0])[0] - 0.05
        hi2[0, pr.rows_u.start] = bound
        g2, ok2 = pr.closed_form(q, lo, hi2)
        assert not ok2[0]
        g_as, certified = pr.active_set(g2[0], lo[0, pr.n_eq:], hi2[0, pr.n_eq:])
        assert certified
        solver.update(u=hi2[0])
        res2 = solver.solve(raise_error=False)
        np.testing.assert_allclose(pr.first_input(g_as), pr.first_input(res2.x), atol=1e-5)
        assert pr.first_input(g_as)[0] == pytest.approx(bound, abs=1e-6)
    assert checked >= 5


def test_the_three_solution_paths_give_the_tight_solves_commands():
    """Tight acceleration bounds make every path run in one platoon: closed form, active set,
    OSQP. The commands equal those of OSQP alone on every step, both solved tightly."""
    from mixedplatoon import api

    tight = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=200000, polishing=True)
    runs = {}
    for closed_form in (True, False):
        ctrl = DeepLCC(a_max_mps2=0.5, a_min_mps2=-0.5, closed_form=closed_form,
                       osqp_settings=tight)
        res = api.simulate("01111", "A:1003-996", ctrl, duration_s=6.0)
        runs[closed_form] = (ctrl, res)
    paths, _ = runs[True]
    assert paths.n_closed_form > 0 and paths.n_active_set > 0 and paths.n_osqp > 0
    assert runs[False][0].n_osqp == 60 and runs[False][0].n_closed_form == 0
    for a, b in zip(runs[True][1].vehicles, runs[False][1].vehicles, strict=True):
        assert a.mean_speed_mps == pytest.approx(b.mean_speed_mps, abs=1e-6)
        assert a.comfort_cost == pytest.approx(b.comfort_cost, rel=1e-5, abs=1e-7)


def test_rank_condition_fails_by_name_on_short_data():
    lin = LinearPlatoon("01111")
    t_min = min_data_length(1, 35, 10)
    assert t_min == 3 * 45 - 1
    data = linear_data("01111", t_min - 1)
    with pytest.raises(RankConditionError, match="rank condition.*T >= 134"):
        check_rank(data.u, data.e, 35, 10)
    with pytest.raises(RankConditionError):
        DeepLCCProblem(data, lin.n, [1], 10, 25, 1.0, 0.5, 0.1, 100.0, 1e4, -5.0, 2.0, 0.6, 20.0)
    # long enough but not exciting (constant input): rank deficient, also by name
    flat = DeepLCCData(np.ones((t_min, 1)), data.e[:1].repeat(t_min), np.zeros((t_min, 6)),
                       V_STAR, 10)
    with pytest.raises(RankConditionError, match="not persistently exciting"):
        check_rank(flat.u, flat.e, 35, 10)
    check_rank(linear_data("01111", t_min).u, linear_data("01111", t_min).e, 35, 10)


def test_collected_data_meet_the_rank_condition_at_the_smallest_length():
    data = collect_data("01111", seed=2)
    assert data.length == min_data_length(1, 35, 10)
    assert data.u.shape == (134, 1) and data.y.shape == (134, 6)
    check_rank(data.u, data.e, 35, 10)
    again = collect_data("01111", seed=2)
    np.testing.assert_array_equal(again.y, data.y)  # seeded


def test_deep_lcc_controls_the_cav_on_the_linear_data_platoon():
    """The controller class end to end: commands within the bounds, the QP set up once."""
    from mixedplatoon.physics.observe import observe_platoon

    ctrl = DeepLCC(data_hdv="fvd")
    ctrl.reset(2, (0, 1, 1, 1, 1))
    p_before = ctrl.problem
    x = np.array([[0.0, -20, -40, -60, -80, -100]] * 2)
    v = np.full((2, 6), 10.0)
    v[1, 0] = 12.0
    lengths = np.full((2, 6), 4.572)
    for t in range(3):
        obs = observe_platoon(x, v, np.zeros((2, 6)), lengths)
        obs.step = t
        a = ctrl(obs)
        assert np.all(a[:, 1] >= ctrl.a_min_mps2) and np.all(a[:, 1] <= ctrl.a_max_mps2)
        assert np.all(a[:, 2:] == 0)
    assert ctrl.problem is p_before
    assert a[1, 1] > a[0, 1]  # a faster head: the CAV accelerates more


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), topology=st.sampled_from(["01111", "0", "0110"]))
def test_no_cav_collision_with_safety_filter(adversarial_leaders, seed, topology):
    from mixedplatoon.controllers.registry import make_controller
    from mixedplatoon.engines.internal import simulate
    from mixedplatoon.physics.idm import IDMParams

    hdv = IDMParams(desired_speed_mps=45.0)
    out = simulate(adversarial_leaders(seed, 3, 200), topology,
                   make_controller("deep-lcc+safety"), hdv)
    cav = np.array([t == "0" for t in topology])
    assert out.gap[:, :, 1:][:, :, cav].min() > 0
