"""DeeP-LCC: data-enabled predictive leading cruise control (Wang, Zheng, Li, Xu, IEEE TCST 2023,
arXiv 2203.10639), centralised over the whole mixed platoon behind a data leader.

Signals of the mixed platoon (head vehicle = the platoon leader, vehicle 0), per sample k:
- input u_k: the CAVs' effective accelerations over step k-1 -> k (m/s^2), m = n_CAV;
- external input e_k: the head vehicle's velocity error v_0(k) - v* (m/s);
- output y_k: the velocity errors v_i(k) - v* of all N followers, then the spacing errors
  s_i(k) - s*(v*) of the CAVs (front-to-front spacing, the spacing policy of docs/spec.md eq. 2,
  s* = v* tau* + l_i for a predecessor of length l_v; physics.equilibrium).
Pairing u_k = a(k-1) with y_k makes the current measurement part of the past window and the
command of this step the first future input (the published code uses y up to the previous step).

Offline (``collect_data``): one platoon of the given topology at the data speed v*_d, the HDVs
the project's HDV model (optionally with uniform acceleration noise), the CAVs driven by
u = 0.2 dd + 0.6 dv + U[-a_u, a_u] (the weak feedback keeps long records from drifting; the
uniform term makes u persistently exciting), the head vehicle v*_d + U[-a_e, a_e]. Its Hankel
matrices of depth L = T_ini + N are split into U_p, U_f, E_p, E_f, Y_p, Y_f. The rank condition
of the fundamental lemma: the Hankel matrix of (u, e) of depth L + n (n = 2 N state variables)
has full row rank (m + 1)(L + n), which needs T >= T_min = (m + 2)(L + n) - 1; ``check_rank``
raises RankConditionError otherwise. ``collect_data`` defaults to T_min; the controller to
3 T_min (``data_length_factor``): at T_min the published lambda_g over-regularises behind
nonlinear, noisy HDVs (docs/deep_lcc.md, measured).

Online, each step and platoon, the regularised QP over g (sigma_y = Y_p g - y_ini substituted):
    min ||Y_f g||_Q^2 + ||U_f g||_R^2 + lambda_g ||g||^2 + lambda_y ||Y_p g - y_ini||^2   (x 1/2)
    s.t. U_p g = u_ini, E_p g = e_ini, E_f g = 0 (the head's future velocity error),
         a_min <= U_f g <= a_max,
         spacing rows of every CAV over the horizon: s~ - g_t v~ >= l_p + g_t v* + m - s*(v*)
         (the safe time gap, linear in the outputs) and s~ <= spacing_max_error_m.
lambda_y = inf gives the exact-data formulation (Y_p g = y_ini as equalities). v* is the mean
head-vehicle speed over the past window; the outputs of the past are recomputed with it. P and
A are built once per topology and each platoon's OSQP problem is set up once in ``reset``; per
step only q, l and u change. Each step first takes the optimum of the QP without its inequality
rows, in closed form (the KKT inverse is built with P; one batched product for all platoons).
Where it satisfies the inequality rows it is the QP's exact optimum and OSQP is not called;
elsewhere a primal-dual active set on the same inverse, taken only with a KKT certificate, and
OSQP, warm-started from the closed form, where it has none (``closed_form=False``: OSQP
always). On the
15-follower platoons OSQP's default tolerance moves commands by metres per second squared
(docs/deep_lcc.md, measured), so the exact optimum is also the faithful one. Where a solve
fails (infeasible, iteration limit) the CAVs get ctg 0.2 dd + 0.6 dv, a_min where the gap is
already below g_t v + m (the MPC's fallback); ``n_fallbacks`` counts them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.linalg import cho_factor, cho_solve

from mixedplatoon.physics.rollout import Observation
from mixedplatoon.topology import parse_topology
from mixedplatoon.units import (
    ACCEL_MAX_MPS2,
    ACCEL_MIN_MPS2,
    DT_S,
    SAFE_TIME_GAP_S,
    STANDSTILL_SPACING_M,
    TIME_GAP_S,
    VEHICLE_LENGTH_M,
)

INF = 1e30  # OSQP's infinity
OK_STATUSES = ("solved", "solved inaccurate")

# The published case (0.05 s step): T_ini = 20, N = 50, weights 1 / 0.5 / 0.1, lambda_g = 100,
# lambda_y = 1e4, a in [-5, 2] m/s^2, spacing in [5, 40] m, data at v* = 15 m/s with inputs and
# head velocity error U[-1, 1] and HDV noise U[-0.1, 0.1] m/s^2. At 0.1 s the same durations
# (1 s of past, 2.5 s of future) are T_ini = 10, N = 25.
PAST_STEPS, HORIZON = 10, 25
DEFAULTS = {
    "past_steps": PAST_STEPS, "horizon": HORIZON, "speed_weight": 1.0, "spacing_weight": 0.5,
    "input_weight": 0.1, "lambda_g": 100.0, "lambda_y": 1e4, "data_speed_mps": 8.0,
    "input_amplitude_mps2": 1.0, "head_amplitude_mps": 1.0, "hdv_noise_mps2": 0.1,
    "spacing_max_error_m": 20.0, "data_length_factor": 3.0,
}


class RankConditionError(ValueError):
    """Pre-collected data that are not persistently exciting enough (too short, or rank
    deficient): names T, the depth and the rank found and needed."""


def hankel(signal: np.ndarray, depth: int) -> np.ndarray:
    """Block Hankel matrix of a signal (T, d) of depth L: (d L, T - L + 1), column j stacks
    w(j), ..., w(j + L - 1) (time-major blocks of d rows)."""
    w = np.asarray(signal, dtype=float)
    if w.ndim == 1:
        w = w[:, None]
    t, d = w.shape
    cols = t - depth + 1
    if cols < 1:
        raise RankConditionError(f"data of {t} samples are shorter than the depth {depth}")
    idx = np.arange(depth)[:, None] + np.arange(cols)[None, :]  # (L, cols)
    return w[idx].transpose(0, 2, 1).reshape(depth * d, cols)


def min_data_length(n_inputs: int, depth: int, n_states: int) -> int:
    """Smallest T with a square Hankel matrix of (u, e) of depth L + n: rows (m + 1)(L + n)
    need T - (L + n) + 1 columns, T = (m + 2)(L + n) - 1 (m CAV inputs plus e)."""
    order = depth + n_states
    return (n_inputs + 2) * order - 1


def check_rank(u: np.ndarray, e: np.ndarray, depth: int, n_states: int) -> int:
    """Raise RankConditionError unless the Hankel matrix of (u, e) of depth L + n has full row
    rank (the persistent excitation of the fundamental lemma); returns that rank."""
    w = np.column_stack([np.asarray(u, float).reshape(len(e), -1), np.asarray(e, float)])
    order = depth + n_states
    rows = w.shape[1] * order
    t = w.shape[0]
    need = min_data_length(w.shape[1] - 1, depth, n_states)
    if t < need:
        raise RankConditionError(
            f"rank condition: {t} data samples are too short for depth T_ini + N = {depth} "
            f"and {n_states} states: the Hankel matrix of (u, e) of depth {order} needs "
            f"rank {rows}, which needs T >= {need}")
    rank = int(np.linalg.matrix_rank(hankel(w, order)))
    if rank < rows:
        raise RankConditionError(
            f"rank condition: the Hankel matrix of (u, e) of depth {order} from {t} samples "
            f"has rank {rank} < {rows}: the inputs are not persistently exciting")
    return rank


@dataclass(frozen=True)
class DeepLCCData:
    """Pre-collected samples: u (T, m) CAV inputs, e (T,) head velocity error, y (T, p)
    outputs (velocity errors of all followers, then CAV spacing errors), around ``speed_mps``."""

    u: np.ndarray
    e: np.ndarray
    y: np.ndarray
    speed_mps: float = 0.0
    n_states: int = 0  # state dimension n used by the rank check (2 x followers)

    @property
    def length(self) -> int:
        return int(self.e.shape[0])


def collect_data(topology: Sequence[int] | str, hdv: Any = None, length: int | None = None,
                 past_steps: int = PAST_STEPS, horizon: int = HORIZON,
                 data_speed_mps: float = DEFAULTS["data_speed_mps"],
                 input_amplitude_mps2: float = DEFAULTS["input_amplitude_mps2"],
                 head_amplitude_mps: float = DEFAULTS["head_amplitude_mps"],
                 hdv_noise_mps2: float = DEFAULTS["hdv_noise_mps2"], seed: int = 0,
                 dt_s: float = DT_S) -> DeepLCCData:
    """The offline experiment of the module docstring, ``length`` samples (None: the smallest T
    of the rank condition). HDVs: ``hdv`` (a physics.hdv parameter set or spec; None: the
    project default), each stepped with the project's bounded ballistic update."""
    from mixedplatoon.physics.equilibrium import initial_spacings
    from mixedplatoon.physics.hdv.registry import make_stepper, resolve_hdv
    from mixedplatoon.physics.kinematics import bounded_ballistic_step

    topo = parse_topology(topology)
    n_f = len(topo)
    cavs = np.array([i + 1 for i, t in enumerate(topo) if t == 0], dtype=int)
    if cavs.size == 0:
        raise ValueError(f"topology {''.join(map(str, topo))} has no CAV")
    n_states = 2 * n_f
    t_len = min_data_length(cavs.size, past_steps + horizon, n_states) if length is None \
        else int(length)
    params = resolve_hdv(hdv)
    rng = np.random.default_rng(seed)
    step = make_stepper(params, 1, n_f, dt_s, (seed, 0xD1))
    lengths = np.full(n_f + 1, VEHICLE_LENGTH_M)
    v_star = float(data_speed_mps)
    spacing0 = initial_spacings(np.array([v_star]), topo, params, np.array([VEHICLE_LENGTH_M]))
    x = np.zeros((1, n_f + 1))
    x[0, 1:] = -np.cumsum(spacing0[0])
    v = np.full((1, n_f + 1), v_star)
    a = np.zeros((1, n_f + 1))
    head_err = rng.uniform(-head_amplitude_mps, head_amplitude_mps, t_len)
    head_err[0] = 0.0
    excite = rng.uniform(-input_amplitude_mps2, input_amplitude_mps2, (t_len, cavs.size))
    noise = rng.uniform(-hdv_noise_mps2, hdv_noise_mps2, (t_len, n_f)) if hdv_noise_mps2 else \
        np.zeros((t_len, n_f))
    is_hdv = np.array([t == 1 for t in topo])
    s_star = v_star * TIME_GAP_S + STANDSTILL_SPACING_M
    u = np.zeros((t_len, cavs.size))
    e = np.zeros(t_len)
    y = np.zeros((t_len, n_f + cavs.size))
    gap = np.full((1, n_f + 1), np.nan)
    dv = np.full((1, n_f + 1), np.nan)
    for k in range(t_len):
        spacing = x[0, :-1] - x[0, 1:]
        u[k] = a[0, cavs]
        e[k] = v[0, 0] - v_star
        y[k, :n_f] = v[0, 1:] - v_star
        y[k, n_f:] = spacing[cavs - 1] - s_star
        if k == t_len - 1:
            break
        gap[0, 1:] = spacing - lengths[:-1]
        dv[0, 1:] = v[0, :-1] - v[0, 1:]
        cmd = np.zeros((1, n_f))
        if is_hdv.any():
            cmd[0] = np.where(is_hdv, step(v, gap, dv, a, k)[0] + noise[k], 0.0)
        dd = spacing[cavs - 1] - (v[0, cavs] * TIME_GAP_S + STANDSTILL_SPACING_M)
        cmd[0, cavs - 1] = 0.2 * dd + 0.6 * dv[0, cavs] + excite[k]
        v_next = np.empty((1, n_f))
        a_eff = np.empty((1, n_f))
        bounded_ballistic_step(x[:, 1:], v[:, 1:], cmd, out=(x[:, 1:], v_next, a_eff))
        v[:, 1:] = v_next
        a[:, 1:] = a_eff
        v0_next = v_star + head_err[k + 1]
        x[0, 0] += 0.5 * dt_s * (v[0, 0] + v0_next)
        a[0, 0] = (v0_next - v[0, 0]) / dt_s
        v[0, 0] = v0_next
    return DeepLCCData(u, e, y, v_star, n_states)


class DeepLCCProblem:
    """The QP of one topology from one data set: Hankel blocks, P and A (constant), and the
    vectors of a step. ``cav_columns``: follower indices (1-based) of the CAVs."""

    def __init__(self, data: DeepLCCData, n_followers: int, cav_columns: Sequence[int],
                 past_steps: int, horizon: int, speed_weight: float, spacing_weight: float,
                 input_weight: float, lambda_g: float, lambda_y: float,
                 a_min_mps2: float, a_max_mps2: float, safe_time_gap_s: float,
                 spacing_max_error_m: float, check: bool = True):
        self.tini, self.n_h = int(past_steps), int(horizon)
        depth = self.tini + self.n_h
        self.m = data.u.shape[1]
        self.n_f = int(n_followers)
        self.p = data.y.shape[1]
        if check:
            check_rank(data.u, data.e, depth, data.n_states or 2 * self.n_f)
        hu, he, hy = hankel(data.u, depth), hankel(data.e, depth), hankel(data.y, depth)
        # g = V z with V an orthonormal basis of the Hankel matrix's row space: the cost and
        # constraints see g only through [U; E; Y] g, and ||g||^2 = ||z||^2 + ||g_null||^2, so
        # the optimum has g_null = 0 and the reduced QP has the same solutions, in fewer
        # variables when T - L + 1 exceeds the rank
        stacked = np.vstack([hu, he, hy])
        _, sing, right = np.linalg.svd(stacked, full_matrices=False)
        basis = right[sing > sing[0] * 1e-12].T
        if basis.shape[1] < stacked.shape[1]:
            hu, he, hy = hu @ basis, he @ basis, hy @ basis
        m, p, ti = self.m, self.p, self.tini
        self.Up, self.Uf = hu[:m * ti], hu[m * ti:]
        self.Ep, self.Ef = he[:ti], he[ti:]
        self.Yp, self.Yf = hy[:p * ti], hy[p * ti:]
        self.n_g = hu.shape[1]
        q_y = np.tile(np.r_[np.full(self.n_f, speed_weight), np.full(p - self.n_f,
                                                                      spacing_weight)], self.n_h)
        r_u = np.full(m * self.n_h, input_weight)
        self.exact = math.isinf(lambda_y)
        h = self.Yf.T @ (q_y[:, None] * self.Yf) + self.Uf.T @ (r_u[:, None] * self.Uf) \
            + lambda_g * np.eye(self.n_g)
        if not self.exact:
            h = h + lambda_y * (self.Yp.T @ self.Yp)
        self.lambda_y = float(lambda_y)
        self.P = sp.triu(sp.csc_matrix(h), format="csc")
        # spacing rows per CAV and future step: s~ - g_t v~ (lower), s~ (upper)
        cav_idx = np.asarray(cav_columns, dtype=int) - 1
        n_c = cav_idx.size
        sel_lo = np.zeros((n_c * self.n_h, p * self.n_h))
        sel_hi = np.zeros((n_c * self.n_h, p * self.n_h))
        for t in range(self.n_h):
            for j in range(n_c):
                r = t * n_c + j
                sel_lo[r, t * p + self.n_f + j] = 1.0
                sel_lo[r, t * p + cav_idx[j]] = -safe_time_gap_s
                sel_hi[r, t * p + self.n_f + j] = 1.0
        eq = np.vstack([self.Up, self.Ep, self.Ef, *([self.Yp] if self.exact else [])])
        self.eq_map: np.ndarray | None = None
        if self.exact:
            # Y_p g = y_ini repeats what U_p, E_p already fix (exact data): OSQP reports a
            # consistent but redundant equality system as infeasible, so keep its row space
            # only: V_r^T g = S_r^-1 U_r^T c (the same solutions when c is consistent)
            left, sing, right = np.linalg.svd(eq, full_matrices=False)
            r = int((sing > sing[0] * 1e-9).sum())
            self.eq_map = left[:, :r].T / sing[:r, None]
            eq = right[:r]  # orthonormal rows: OSQP's scaling needs no more
        ineq = np.vstack([self.Uf, sel_lo @ self.Yf, sel_hi @ self.Yf])
        self.A = sp.csc_matrix(np.vstack([eq, ineq]))
        n_eq = eq.shape[0]
        # the optimum of the equality-constrained QP is linear in (q, c): g = -M_q q + M_c c,
        # from the KKT system [H E'; E 0] (least-squares inverse: E may be rank-deficient)
        kkt = np.block([[h, eq.T], [eq, np.zeros((n_eq, n_eq))]])
        kkt_inv = np.linalg.pinv(kkt, hermitian=True)
        self.M_q = np.ascontiguousarray(kkt_inv[:self.n_g, :self.n_g])
        self.M_c = np.ascontiguousarray(kkt_inv[:self.n_g, self.n_g:])
        self.E = eq
        self.A_ineq = ineq
        # with inequality rows W held at their bounds the optimum is g0 - S C_W' mu, with
        # (C_W S C_W') mu = C_W g0 - d_W (S = M_q): S C' and C S C' once, for the active set
        self.SC = np.ascontiguousarray(self.M_q @ ineq.T)
        self.G = ineq @ self.SC
        self.rows_u = slice(n_eq, n_eq + m * self.n_h)
        self.rows_lo = slice(self.rows_u.stop, self.rows_u.stop + n_c * self.n_h)
        self.rows_hi = slice(self.rows_lo.stop, self.rows_lo.stop + n_c * self.n_h)
        self.n_rows = self.rows_hi.stop
        self.n_eq = n_eq
        self.n_cav = n_c
        self.a_bounds = (float(a_min_mps2), float(a_max_mps2))
        self.spacing_max_error_m = float(spacing_max_error_m)

    def vectors(self, u_ini: np.ndarray, e_ini: np.ndarray, y_ini: np.ndarray,
                spacing_lo: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, l, u (B, n_g / rows) for B platoons: u_ini (B, T_ini m), e_ini (B, T_ini),
        y_ini (B, T_ini p) time-major; spacing_lo (B, n_CAV): the lower bound of s~ - g_t v~."""
        b = u_ini.shape[0]
        q = np.zeros((b, self.n_g)) if self.exact else -self.lambda_y * (y_ini @ self.Yp)
        eq = [u_ini, e_ini, np.zeros((b, self.n_h))]
        if self.exact:
            eq.append(y_ini)
        eqv = np.hstack(eq)
        if self.eq_map is not None:
            eqv = eqv @ self.eq_map.T
        lo = np.empty((b, self.n_rows))
        hi = np.empty((b, self.n_rows))
        lo[:, :self.n_eq] = hi[:, :self.n_eq] = eqv
        lo[:, self.rows_u], hi[:, self.rows_u] = self.a_bounds
        lo[:, self.rows_lo] = np.tile(spacing_lo, self.n_h)
        hi[:, self.rows_lo] = INF
        lo[:, self.rows_hi] = -INF
        hi[:, self.rows_hi] = self.spacing_max_error_m
        return np.ascontiguousarray(q), lo, hi

    def first_input(self, g: np.ndarray) -> np.ndarray:
        return g @ self.Uf[:self.m].T

    def closed_form(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float = 1e-6
                    ) -> tuple[np.ndarray, np.ndarray]:
        """(g (B, n_g), ok (B,)): the optimum of the QP without its inequality rows, and
        whether it satisfies them (and the equalities) to ``tol`` (m/s^2, m). Where it does it
        is the QP's optimum: the inequality rows are inactive, so the KKT conditions of the
        whole QP hold with zero multipliers for them."""
        c = lo[:, :self.n_eq]
        g = c @ self.M_c.T - q @ self.M_q.T
        ax = g @ self.A_ineq.T
        ok = np.all(ax >= lo[:, self.n_eq:] - tol, axis=1) \
            & np.all(ax <= hi[:, self.n_eq:] + tol, axis=1) \
            & np.all(np.abs(g @ self.E.T - c) <= tol, axis=1)
        return g, ok

    def active_set(self, g0: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float = 1e-6,
                   max_iter: int = 12) -> tuple[np.ndarray, bool]:
        """(g, ok) for one platoon whose closed form ``g0`` breaks an inequality row: a
        primal-dual active-set method on the KKT inverse (Hintermueller, Ito, Kunisch 2002);
        ``lo``, ``hi``: the bounds of the inequality rows. ok only with a certificate: every
        row within its bounds to ``tol``, every held row's multiplier of the right sign, the
        equalities kept; then g is the QP's optimum (the KKT conditions hold). Otherwise
        (no certificate in ``max_iter`` steps, or held rows that are linearly dependent) ok is
        False and the caller solves with OSQP."""
        r0 = self.A_ineq @ g0
        n = r0.size
        mu = np.zeros(n)
        r = r0
        has_lo, has_hi = lo > -INF / 2, hi < INF / 2
        w = np.zeros(0, dtype=int)
        mu_w = np.zeros(0)
        seen: set[tuple[bytes, bytes]] = set()
        for _ in range(max_iter):
            up = has_hi & (mu + (r - hi) > 0)
            low = has_lo & ~up & (-mu + (lo - r) > 0)
            w = np.flatnonzero(up | low)
            d = np.where(up, hi, lo)[w]
            key = (up.tobytes(), low.tobytes())
            if key in seen:  # the working set came back: a cycle
                return g0, False
            seen.add(key)
            try:
                # held rows that are linearly dependent (more than the horizon's free inputs)
                # make G_W singular: the method cannot go on (OSQP can)
                mu_w = cho_solve(cho_factor(self.G[np.ix_(w, w)]), r0[w] - d) if w.size \
                    else np.zeros(0)
            except np.linalg.LinAlgError:
                return g0, False
            if not np.all(np.isfinite(mu_w)):
                return g0, False
            mu = np.zeros(n)
            mu[w] = mu_w
            r = r0 - self.G[:, w] @ mu_w
            if np.all(r >= lo - tol) and np.all(r <= hi + tol) \
                    and np.all(mu[up] >= -1e-9) and np.all(mu[low] <= 1e-9):
                break
        else:
            return g0, False
        g = g0 - self.SC[:, w] @ mu_w
        ok = bool(np.all(np.abs(self.E @ g - self.E @ g0) <= tol))
        return g, ok

    def predict(self, u_ini: np.ndarray, e_ini: np.ndarray, y_ini: np.ndarray,
                u_f: np.ndarray, e_f: np.ndarray) -> np.ndarray:
        """Y_f g for the g of least norm with [U_p; E_p; Y_p; U_f; E_f] g = (u_ini, e_ini, y_ini,
        u_f, e_f): the data's prediction of the future outputs (N p,), all time-major."""
        a = np.vstack([self.Up, self.Ep, self.Yp, self.Uf, self.Ef])
        rhs = np.concatenate([u_ini, e_ini, y_ini, u_f, e_f])
        g = np.linalg.lstsq(a, rhs, rcond=None)[0]
        return self.Yf @ g


_DATA_CACHE: dict[tuple, DeepLCCData] = {}


@dataclass
class DeepLCC:
    """DeeP-LCC over the whole mixed platoon (module docstring); one OSQP problem per platoon.

    ``data``: pre-collected DeepLCCData to use for every topology (None: ``collect_data`` for
    the topology given to ``reset``, cached by its settings); ``data_length`` None: the
    smallest T of the rank condition; ``data_hdv``: the HDV model of the data (None: the
    project default)."""

    past_steps: int = PAST_STEPS
    horizon: int = HORIZON
    speed_weight: float = DEFAULTS["speed_weight"]
    spacing_weight: float = DEFAULTS["spacing_weight"]
    input_weight: float = DEFAULTS["input_weight"]
    lambda_g: float = DEFAULTS["lambda_g"]
    lambda_y: float = DEFAULTS["lambda_y"]
    data_speed_mps: float = DEFAULTS["data_speed_mps"]
    input_amplitude_mps2: float = DEFAULTS["input_amplitude_mps2"]
    head_amplitude_mps: float = DEFAULTS["head_amplitude_mps"]
    hdv_noise_mps2: float = DEFAULTS["hdv_noise_mps2"]
    spacing_max_error_m: float = DEFAULTS["spacing_max_error_m"]
    data_length: int | None = None
    data_length_factor: float = DEFAULTS["data_length_factor"]
    data_hdv: Any = None
    data_seed: int = 0
    data: DeepLCCData | None = None
    a_min_mps2: float = ACCEL_MIN_MPS2
    a_max_mps2: float = ACCEL_MAX_MPS2
    safe_time_gap_s: float = SAFE_TIME_GAP_S
    min_gap_margin_m: float = 1.0
    osqp_settings: dict = field(default_factory=dict)
    closed_form: bool = True
    name: str = "deep-lcc"

    def __post_init__(self) -> None:
        if int(self.past_steps) < 1 or int(self.horizon) < 1:
            raise ValueError(f"past_steps {self.past_steps} and horizon {self.horizon} must be "
                             ">= 1")
        if self.lambda_g < 0 or not self.lambda_y > 0:
            raise ValueError(f"need lambda_g >= 0 and lambda_y > 0, got {self.lambda_g}, "
                             f"{self.lambda_y}")
        self.problem: DeepLCCProblem | None = None
        self._solvers: list = []
        self.n_fallbacks = self.n_closed_form = self.n_active_set = self.n_osqp = 0
        self.last_status: list[str] = []

    def settings(self) -> dict:
        base = dict(verbose=False, eps_abs=1e-4, eps_rel=1e-4, max_iter=4000, polishing=False,
                    warm_starting=True)
        base.update(self.osqp_settings)
        return base

    def data_for(self, topology: tuple[int, ...]) -> DeepLCCData:
        if self.data is not None:
            return self.data
        hdv = self.data_hdv
        length = self.data_length
        if length is None:
            n_cav = sum(1 for t in topology if t == 0)
            length = math.ceil(self.data_length_factor * min_data_length(
                n_cav, self.past_steps + self.horizon, 2 * len(topology)))
        key = (topology, repr(hdv), length, self.past_steps, self.horizon,
               self.data_speed_mps, self.input_amplitude_mps2, self.head_amplitude_mps,
               self.hdv_noise_mps2, self.data_seed)
        if key not in _DATA_CACHE:
            _DATA_CACHE[key] = collect_data(
                topology, hdv, length, self.past_steps, self.horizon,
                self.data_speed_mps, self.input_amplitude_mps2, self.head_amplitude_mps,
                self.hdv_noise_mps2, self.data_seed)
        return _DATA_CACHE[key]

    def reset(self, n_platoons: int, topology: tuple[int, ...]) -> None:
        import osqp

        topo = parse_topology(topology)
        self._topology = topo
        self.cavs = [i + 1 for i, t in enumerate(topo) if t == 0]
        if not self.cavs:
            raise ValueError(f"deep-lcc: topology {''.join(map(str, topo))} has no CAV")
        data = self.data_for(topo)
        n_f = len(topo)
        if data.u.shape[1] != len(self.cavs) or data.y.shape[1] != n_f + len(self.cavs):
            raise ValueError(f"deep-lcc: the data have {data.u.shape[1]} inputs and "
                             f"{data.y.shape[1]} outputs, topology {''.join(map(str, topo))} "
                             f"needs {len(self.cavs)} and {n_f + len(self.cavs)}")
        self.problem = pr = DeepLCCProblem(
            data, n_f, self.cavs, self.past_steps, self.horizon, self.speed_weight,
            self.spacing_weight, self.input_weight, self.lambda_g, self.lambda_y,
            self.a_min_mps2, self.a_max_mps2, self.safe_time_gap_s, self.spacing_max_error_m)
        cfg = self.settings()
        q0 = np.zeros(pr.n_g)
        lo0, hi0 = np.full(pr.n_rows, -INF), np.full(pr.n_rows, INF)
        self._solvers = []
        for _ in range(n_platoons):
            s = osqp.OSQP()
            s.setup(pr.P, q0, pr.A, lo0, hi0, **cfg)
            self._solvers.append(s)
        ti, b = self.past_steps, n_platoons
        self._speed = np.zeros((b, ti, n_f + 1))  # raw past: speeds of all vehicles
        self._spacing = np.zeros((b, ti, len(self.cavs)))  # CAV spacings
        self._u = np.zeros((b, ti, len(self.cavs)))  # CAV accelerations (sample pairing)
        self._filled = False
        self.n_fallbacks = self.n_closed_form = self.n_active_set = self.n_osqp = 0
        self.last_status = [""] * n_platoons

    def equilibrium_spacing_m(self, v_star: np.ndarray, pred_len: np.ndarray) -> np.ndarray:
        """s*(v*) (B, n_CAV): the spacing policy behind each CAV's predecessor."""
        return v_star[:, None] * TIME_GAP_S + STANDSTILL_SPACING_M + (pred_len - VEHICLE_LENGTH_M)

    def _history(self, obs: Observation) -> None:
        cavs = self.cavs
        if not self._filled or obs.step == 0:
            self._speed[:] = obs.speed[:, None, :]
            self._spacing[:] = obs.spacing[:, None, cavs]
            self._u[:] = 0.0
            self._filled = True
        else:
            for buf in (self._speed, self._spacing, self._u):
                buf[:, :-1] = buf[:, 1:]
        self._speed[:, -1] = obs.speed
        self._spacing[:, -1] = obs.spacing[:, cavs]
        self._u[:, -1] = obs.accel[:, cavs] if obs.step > 0 else 0.0

    def step_vectors(self, obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, l, u (B, ...) of this step's QPs (the past window updated with ``obs``)."""
        pr = self.problem
        assert pr is not None
        self._history(obs)
        b = obs.speed.shape[0]
        cavs = self.cavs
        v_star = self._speed[:, :, 0].mean(axis=1)
        pred_len = obs.spacing[:, cavs] - obs.gap[:, cavs]
        s_star = self.equilibrium_spacing_m(v_star, pred_len)
        y = np.concatenate([self._speed[:, :, 1:] - v_star[:, None, None],
                            self._spacing - s_star[:, None, :]], axis=2)
        e = self._speed[:, :, 0] - v_star[:, None]
        lo = pred_len + self.safe_time_gap_s * v_star[:, None] + self.min_gap_margin_m - s_star
        return pr.vectors(self._u.reshape(b, -1), e, y.reshape(b, -1), lo)

    def fallback(self, obs: Observation) -> np.ndarray:
        cavs = self.cavs
        a = np.clip(0.2 * obs.dd[:, cavs] + 0.6 * obs.dv[:, cavs], self.a_min_mps2,
                    self.a_max_mps2)
        unsafe = obs.gap[:, cavs] < self.safe_time_gap_s * obs.speed[:, cavs] \
            + self.min_gap_margin_m
        return np.where(unsafe, self.a_min_mps2, a)

    def __call__(self, obs: Observation) -> np.ndarray:
        b, nv = obs.speed.shape
        if self.problem is None or len(self._solvers) != b:
            self.reset(b, getattr(self, "_topology", None) or (0,) * (nv - 1))
        pr = self.problem
        assert pr is not None
        q, lo, hi = self.step_vectors(obs)
        cmd = np.empty((b, len(self.cavs)))
        failed = np.zeros(b, dtype=bool)
        if self.closed_form:
            g, solved = pr.closed_form(q, lo, hi)
            cmd[solved] = pr.first_input(g[solved])
        else:
            g, solved = None, np.zeros(b, dtype=bool)
        self.n_closed_form += int(solved.sum())
        for p, solver in enumerate(self._solvers):
            if solved[p]:
                self.last_status[p] = "closed form"
                continue
            if g is not None:
                g_p, ok = pr.active_set(g[p], lo[p, pr.n_eq:], hi[p, pr.n_eq:])
                if ok:
                    cmd[p] = pr.first_input(g_p)
                    self.last_status[p] = "active set"
                    self.n_active_set += 1
                    continue
            solver.update(q=q[p], l=lo[p], u=hi[p])
            if g is not None:  # the constrained optimum is near the closed form
                solver.warm_start(x=g[p])
            self.n_osqp += 1
            res = solver.solve(raise_error=False)
            status = res.info.status
            self.last_status[p] = status
            if status in OK_STATUSES and res.x is not None and np.all(np.isfinite(res.x)):
                cmd[p] = pr.first_input(res.x)
            else:
                failed[p] = True
        if failed.any():
            self.n_fallbacks += int(failed.sum())
            cmd[failed] = self.fallback(obs)[failed]
        out = np.zeros((b, nv))
        out[:, self.cavs] = np.clip(cmd, self.a_min_mps2, self.a_max_mps2)
        return out


def make_deep_lcc(**options: Any) -> DeepLCC:
    """Registry factory for ``deep-lcc``."""
    return DeepLCC(**options)
