"""Receding-horizon MPC of a CAV subsystem as a sparse QP solved by OSQP (docs/spec.md §6, §11).

Model: each of the subsystem's k CAVs is a double integrator over H steps of h seconds
(default H = 50, h = 0.1 s: a 5 s horizon), state (x_j, v_j), input a_j held over a step:
x' = x + h v + h^2 / 2 a, v' = v + h a (exact for piecewise-constant accelerations; the same
positions as the simulator's ballistic update while v stays >= 0).

Stage cost (the paper's running cost l_i, eq. 8-10, docs/spec.md §6), summed over the k CAVs, for
t = 1..H on the states and t = 0..H-1 on the inputs:
    dd^2 + 0.5 dv^2 + 0.5 a^2,   dd = x_p - x_j - (tau* v_j + l_i),  dv = v_p - v_j,
where p is the CAV's predecessor (the subsystem leader for the first CAV). The paper states the
cost in feet; in SI it is the same cost divided by 0.3048^2, so the same weights in SI give the
same minimiser. Fuel (VT-Micro) is omitted: it is not convex, and its linearisation about the
current speed adds a term ~ a that mostly duplicates the comfort weight (documented choice).

Constraints: a in [a_min, a_max]; v in [0, v_f] for t = 1..H; the safe time gap
(docs/spec.md §3, g_t = 0.6 s), linear in the state: gap_j = x_p - x_j - L_p >= g_t v_j + m
(m = 1 m margin, so that the equilibrium of eq. 2 is strictly inside for every v >= 0).
By default this constraint is soft: a slack s >= 0 per CAV over the horizon
(``slack_per_step=True``: per CAV and step) with cost
1e4 s^2 + 1e3 s (the linear term makes it an exact penalty: s = 0 when the hard problem is
feasible, unless a constraint multiplier exceeds 1e3), so the QP is always feasible (the rest
is: from any v in [0, v_f], a = 0 keeps the speed bounds). With ``soft_time_gap=False`` an
unreachable time gap makes OSQP report "primal infeasible".

Leader's future (assumption): ``leader_prediction="constant-speed"`` (default) holds the
subsystem leader at its current speed over the horizon; ``"constant-accel"`` extrapolates its
latest acceleration, speed clipped to [0, v_f]. No V2X plan of an HDV / data leader is assumed.
When the leader is a CAV of the previous subsystem (runs longer than 5 CAVs), subsystems are
solved head first and, with ``use_upstream_plan`` (default), that CAV's plan of this step is
the forecast (its last-CAV trajectory, shared over V2X); on its fallback, the rule above.

Fallback (solver status not "solved" / "solved inaccurate", e.g. infeasible hard constraints or
the iteration limit): the subsystem's CAVs get the linear ctg law 0.2 dd + 0.6 dv, replaced by
a_min for a CAV whose current gap is below g_t v + m (safe braking). ``n_fallbacks`` counts them.

One OSQP problem per (platoon, subsystem), set up once in ``reset``; each step only q, l, u change,
built for all platoons at once with numpy (q = M r0, M = 2 R^T W precomputed, r0 the leader's
predicted trajectory), then each problem is updated and solved warm-started from its previous
solution. The Python loop over platoons is unavoidable (one solver each).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from mixedplatoon.arraytypes import ArrayLike
from mixedplatoon.physics.rollout import Observation
from mixedplatoon.topology import Subsystem, decompose, parse_topology
from mixedplatoon.units import (
    ACCEL_MAX_MPS2,
    ACCEL_MIN_MPS2,
    DT_S,
    FREE_FLOW_SPEED_MPS,
    SAFE_TIME_GAP_S,
    STANDSTILL_SPACING_M,
    TIME_GAP_S,
    VEHICLE_LENGTH_M,
)

LEADER_PREDICTIONS = ("constant-speed", "constant-accel")
OK_STATUSES = ("solved", "solved inaccurate")
INF = 1e30  # OSQP's infinity


@dataclass(frozen=True)
class QPLayout:
    """Index maps of the sparse QP of one k-CAV subsystem (variables and constraint rows)."""

    k: int
    horizon: int
    soft: bool
    slack_per_step: bool = False  # one slack per (CAV, step), else one per CAV over the horizon

    def x(self, j: Any, t: Any) -> Any:  # ints or index arrays
        return j * (self.horizon + 1) + t

    def v(self, j: Any, t: Any) -> Any:  # ints or index arrays
        return self.k * (self.horizon + 1) + j * (self.horizon + 1) + t

    def u(self, j: Any, t: Any) -> Any:  # ints or index arrays
        return 2 * self.k * (self.horizon + 1) + j * self.horizon + t

    def s(self, j: Any, t: Any) -> Any:  # t = 1..H; ints or index arrays
        base = 2 * self.k * (self.horizon + 1) + self.k * self.horizon
        if self.slack_per_step:
            return base + j * self.horizon + t - 1
        return base + j + 0 * np.asarray(t)

    @property
    def n_slack(self) -> int:
        if not self.soft:
            return 0
        return self.k * self.horizon if self.slack_per_step else self.k

    @property
    def n(self) -> int:
        return 2 * self.k * (self.horizon + 1) + self.k * self.horizon + self.n_slack


class _SubsystemQP:
    """The QP template of one subsystem: matrices, constant vector parts and row indices."""

    def __init__(self, k: int, ctrl: MPCController):
        H, h = ctrl.horizon, ctrl.step_s
        lay = QPLayout(k, H, ctrl.soft_time_gap, ctrl.slack_per_step)
        self.layout = lay
        n = lay.n
        jj, tt = np.meshgrid(np.arange(k), np.arange(H), indexing="ij")  # (k, H)
        j, t = jj.ravel(), tt.ravel()  # t = 0..H-1; state times t + 1

        # --- cost residuals r = R z + r0: dd (k H), dv (k H), a (k H) ---
        rows, cols, vals = [], [], []

        def add(r: ArrayLike, c: ArrayLike, val: ArrayLike) -> None:
            rows.append(np.asarray(r).ravel())
            cols.append(np.asarray(c).ravel())
            vals.append(np.broadcast_to(np.asarray(val, dtype=float), np.shape(r)).ravel())

        kh = k * H
        r_dd = np.arange(kh)
        r_dv = kh + np.arange(kh)
        r_a = 2 * kh + np.arange(kh)
        has_pred = j > 0
        add(r_dd, lay.x(j, t + 1), -1.0)
        add(r_dd, lay.v(j, t + 1), -ctrl.time_gap_s)
        add(r_dd[has_pred], lay.x(j[has_pred] - 1, t[has_pred] + 1), 1.0)
        add(r_dv, lay.v(j, t + 1), -1.0)
        add(r_dv[has_pred], lay.v(j[has_pred] - 1, t[has_pred] + 1), 1.0)
        add(r_a, lay.u(j, t), 1.0)
        R = sp.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(3 * kh, n),
        )
        w = np.concatenate(
            [
                np.full(kh, ctrl.spacing_weight),
                np.full(kh, ctrl.speed_weight),
                np.full(kh, ctrl.accel_weight),
            ]
        )
        W = sp.diags(w)
        P = 2.0 * (R.T @ W @ R)
        q_const = np.zeros(n)
        if lay.soft:
            s_idx = np.arange(n - lay.n_slack, n)
            P = P + sp.csr_matrix(
                (np.full(s_idx.size, 2.0 * ctrl.slack_quadratic), (s_idx, s_idx)), shape=(n, n)
            )
            q_const[s_idx] = ctrl.slack_linear
        self.P = sp.triu(P, format="csc")
        self.M = sp.csr_matrix(2.0 * (R.T @ W))  # q = M r0 + q_const
        self.q_const = q_const
        self.r0_const = np.zeros(3 * kh)
        self.r0_const[r_dd] = -ctrl.standstill_m
        first = j == 0
        self.r0_dd_lead = r_dd[first]  # rows whose r0 holds the leader's predicted x (t = 1..H)
        self.r0_dv_lead = r_dv[first]

        # --- constraints ---
        rows, cols, vals = [], [], []
        row = 0
        # dynamics
        dyn_x = row + np.arange(kh)
        add(dyn_x, lay.x(j, t + 1), 1.0)
        add(dyn_x, lay.x(j, t), -1.0)
        add(dyn_x, lay.v(j, t), -h)
        add(dyn_x, lay.u(j, t), -0.5 * h * h)
        row += kh
        dyn_v = row + np.arange(kh)
        add(dyn_v, lay.v(j, t + 1), 1.0)
        add(dyn_v, lay.v(j, t), -1.0)
        add(dyn_v, lay.u(j, t), -h)
        row += kh
        # initial state
        self.init_x = row + np.arange(k)
        add(self.init_x, lay.x(np.arange(k), 0), 1.0)
        row += k
        self.init_v = row + np.arange(k)
        add(self.init_v, lay.v(np.arange(k), 0), 1.0)
        row += k
        # inputs, speeds
        rows_u = row + np.arange(kh)
        add(rows_u, lay.u(j, t), 1.0)
        row += kh
        rows_v = row + np.arange(kh)
        add(rows_v, lay.v(j, t + 1), 1.0)
        row += kh
        # time gap: x_p - x_j - g_t v_j (+ s) >= L_p + m   (x_p = leader prediction for j = 0)
        rows_g = row + np.arange(kh)
        add(rows_g, lay.x(j, t + 1), -1.0)
        add(rows_g, lay.v(j, t + 1), -ctrl.safe_time_gap_s)
        add(rows_g[has_pred], lay.x(j[has_pred] - 1, t[has_pred] + 1), 1.0)
        if lay.soft:
            add(rows_g, lay.s(j, t + 1), 1.0)
        row += kh
        if lay.soft:
            rows_s = row + np.arange(lay.n_slack)
            add(rows_s, np.arange(n - lay.n_slack, n), 1.0)
            row += lay.n_slack
        m = row
        self.A = sp.csc_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(m, n)
        )
        self.l_const = np.zeros(m)
        self.u_const = np.zeros(m)
        self.l_const[rows_u], self.u_const[rows_u] = ctrl.a_min_mps2, ctrl.a_max_mps2
        self.l_const[rows_v], self.u_const[rows_v] = 0.0, ctrl.v_max_mps
        self.l_const[rows_g], self.u_const[rows_g] = ctrl.min_gap_margin_m, INF
        if lay.soft:
            self.l_const[rows_s], self.u_const[rows_s] = 0.0, INF
        self.rows_g = rows_g.reshape(k, H)  # (CAV, t - 1)
        self.u0 = lay.u(np.arange(k), 0)  # first inputs in the solution
        self.n, self.m = n, m


@dataclass
class MPCController:
    """Receding-horizon MPC per CAV subsystem (see the module docstring).

    ``subsystems``: a list of topology.Subsystem (e.g. decompose(topology, strategy=...)),
    fixed at construction or given to ``reset``; by default decompose(topology, strategy).
    """

    horizon: int = 50
    step_s: float = DT_S  # QP step h; a coarser h (e.g. 0.2 s) lengthens the horizon cheaply
    time_gap_s: float = TIME_GAP_S  # tau* of the cost's spacing policy (eq. 2)
    standstill_m: float = STANDSTILL_SPACING_M  # l_i
    safe_time_gap_s: float = SAFE_TIME_GAP_S  # g_t of the constraint
    min_gap_margin_m: float = 1.0  # m in gap >= g_t v + m
    spacing_weight: float = 1.0  # on dd^2 (docs/spec.md §6 Q_i)
    speed_weight: float = 0.5  # on dv^2
    accel_weight: float = 0.5  # on a^2 (comfort M_i)
    a_min_mps2: float = ACCEL_MIN_MPS2
    a_max_mps2: float = ACCEL_MAX_MPS2
    v_max_mps: float = FREE_FLOW_SPEED_MPS
    leader_prediction: str = "constant-speed"
    soft_time_gap: bool = True
    slack_per_step: bool = False
    slack_quadratic: float = 1e4
    slack_linear: float = 1e3
    use_upstream_plan: bool = True  # a CAV leading the next subsystem: forecast = its plan
    subsystems: Sequence[Subsystem] | None = None
    strategy: str | None = None
    osqp_settings: dict = field(default_factory=dict)
    name: str = "mpc"

    def __post_init__(self) -> None:
        key = self.leader_prediction.strip().lower()
        if key not in LEADER_PREDICTIONS:
            raise ValueError(
                f"leader_prediction {self.leader_prediction!r}: use one of "
                f"{', '.join(LEADER_PREDICTIONS)}"
            )
        self.leader_prediction = key
        if int(self.horizon) < 1 or self.step_s <= 0:
            raise ValueError(f"horizon {self.horizon} and step_s {self.step_s} must be > 0")
        if not self.a_min_mps2 < 0 < self.a_max_mps2:
            raise ValueError(f"need a_min < 0 < a_max, got [{self.a_min_mps2}, {self.a_max_mps2}]")
        self.horizon = int(self.horizon)
        self._subsystems: list[Subsystem] = []
        self._qps: dict[int, _SubsystemQP] = {}
        self._solvers: list[list] = []
        self.n_fallbacks = 0
        self.last_status: list[list[str]] = []
        self.last_solution: list[list[np.ndarray | None]] = []
        self.max_slack = 0.0

    # ---- set-up ----
    def settings(self) -> dict:
        base = dict(
            verbose=False,
            eps_abs=1e-4,
            eps_rel=1e-4,
            max_iter=4000,
            polishing=False,
            warm_starting=True,
        )
        base.update(self.osqp_settings)
        return base

    def reset(
        self,
        n_platoons: int,
        topology: tuple[int, ...],
        subsystems: Sequence[Subsystem] | None = None,
    ) -> None:
        import osqp

        topo = parse_topology(topology)
        subs = subsystems if subsystems is not None else self.subsystems
        if subs is None:
            subs = decompose(topo, strategy=self.strategy)
        subs = list(subs)
        for s in subs:
            bad = [c for c in s.cavs if not 1 <= c <= len(topo) or topo[c - 1] != 0]
            if bad or not 0 <= s.leader < (s.cavs[0] if s.cavs else 1):
                raise ValueError(
                    f"subsystem {s} does not fit topology {''.join(map(str, topo))}: "
                    f"vehicles {bad or [s.leader]} are not CAVs / not ahead"
                )
            if list(s.cavs) != list(range(s.cavs[0], s.cavs[0] + len(s.cavs))) or (
                s.leader != s.cavs[0] - 1
            ):
                raise ValueError(f"subsystem {s}: leader and CAVs must be consecutive vehicles")
        self._subsystems = subs
        self._qps = {}
        for s in subs:
            if s.size not in self._qps:
                self._qps[s.size] = _SubsystemQP(s.size, self)
        cfg = self.settings()
        self._solvers = []
        for s in subs:
            qp = self._qps[s.size]
            row = []
            for _ in range(n_platoons):
                solver = osqp.OSQP()
                solver.setup(
                    qp.P, qp.q_const.copy(), qp.A, qp.l_const.copy(), qp.u_const.copy(), **cfg
                )
                row.append(solver)
            self._solvers.append(row)
        self.n_fallbacks = 0
        self.max_slack = 0.0
        self.last_status = [[""] * n_platoons for _ in subs]
        self.last_solution = [[None] * n_platoons for _ in subs]

    @property
    def active_subsystems(self) -> list[Subsystem]:
        return list(self._subsystems)

    def problem_size(self, k: int) -> tuple[int, int]:
        """(variables, constraints) of the QP of a k-CAV subsystem."""
        qp = self._qps.get(k) or _SubsystemQP(k, self)
        return qp.n, qp.m

    # ---- per step ----
    def leader_forecast(self, v0: np.ndarray, a0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, H+1) predicted positions (relative to now) and speeds of the subsystem leader."""
        H, h = self.horizon, self.step_s
        steps = np.arange(H + 1)
        if self.leader_prediction == "constant-speed":
            v = np.broadcast_to(v0[:, None], (v0.shape[0], H + 1))
            return v0[:, None] * (steps * h), v
        v = np.clip(v0[:, None] + a0[:, None] * (steps * h), 0.0, self.v_max_mps)
        x = np.zeros_like(v)
        np.cumsum((v[:, 1:] + v[:, :-1]) * (0.5 * h), axis=1, out=x[:, 1:])
        return x, v

    def qp_vectors(self, obs: Observation, s: Subsystem, upstream: Any = None) -> tuple[np.ndarray,
                   np.ndarray, np.ndarray]:
        """q, l, u (B, n / m) of subsystem ``s`` for all platoons, built with numpy.

        ``upstream``: (x_abs, v, ok) of the leader's own plan this step, (B, H+1) each and
        (B,) validity; used where ok, else the ``leader_prediction`` forecast.
        """
        qp = self._qps[s.size]
        cavs = list(s.cavs)
        lead = s.leader
        x_lead = obs.position[:, lead]
        xl, vl = self.leader_forecast(obs.speed[:, lead], obs.accel[:, lead])
        if upstream is not None:
            ux, uv, ok = upstream
            xl = np.where(ok[:, None], ux - x_lead[:, None], xl)
            vl = np.where(ok[:, None], uv, vl)
        b = obs.speed.shape[0]
        r0 = np.broadcast_to(qp.r0_const, (b, qp.r0_const.size)).copy()
        r0[:, qp.r0_dd_lead] += xl[:, 1:]
        r0[:, qp.r0_dv_lead] = vl[:, 1:]
        pred_len = obs.spacing[:, cavs] - obs.gap[:, cavs]  # (B, k) predecessor lengths
        excess = pred_len - VEHICLE_LENGTH_M  # the length-aware policy (physics.equilibrium)
        if np.any(excess != 0.0):
            k, h = len(cavs), self.horizon
            r0[:, :k * h] -= np.repeat(excess, h, axis=1)  # dd rows are CAV-major
        q = np.ascontiguousarray((qp.M @ r0.T).T) + qp.q_const  # OSQP needs contiguous rows
        lo = np.broadcast_to(qp.l_const, (b, qp.m)).copy()
        up = np.broadcast_to(qp.u_const, (b, qp.m)).copy()
        x0 = obs.position[:, cavs] - x_lead[:, None]
        v0 = np.clip(obs.speed[:, cavs], 0.0, self.v_max_mps)
        lo[:, qp.init_x] = up[:, qp.init_x] = x0
        lo[:, qp.init_v] = up[:, qp.init_v] = v0
        g_lo = (pred_len + self.min_gap_margin_m)[:, :, None] + np.zeros((1, 1, self.horizon))
        g_lo[:, 0, :] -= xl[:, 1:]
        lo[:, qp.rows_g.ravel()] = g_lo.reshape(b, -1)
        return q, lo, up

    def fallback(self, obs: Observation, cavs: list[int]) -> np.ndarray:
        """(B, k) safe command: ctg law, a_min where the time gap is already violated."""
        dd, dv = obs.dd[:, cavs], obs.dv[:, cavs]
        a = np.clip(0.2 * dd + 0.6 * dv, self.a_min_mps2, self.a_max_mps2)
        unsafe = (
            obs.gap[:, cavs] < self.safe_time_gap_s * obs.speed[:, cavs] + self.min_gap_margin_m
        )
        return np.where(unsafe, self.a_min_mps2, a)

    def __call__(self, obs: Observation) -> np.ndarray:
        b, nv = obs.speed.shape
        if not self._solvers or len(self._solvers[0]) != b:
            if not self._solvers and not self._subsystems:
                self.reset(b, (0,) * (nv - 1))
            elif len(self._solvers[0]) != b:
                raise ValueError(f"MPC was reset for {len(self._solvers[0])} platoons, got {b}")
        out = np.zeros((b, nv))
        plans: dict[int, tuple] = {}  # vehicle -> (x_abs, v, ok) planned this step
        for si, s in enumerate(self._subsystems):
            qp = self._qps[s.size]
            cavs = list(s.cavs)
            upstream = plans.get(s.leader) if self.use_upstream_plan else None
            q, lo, up = self.qp_vectors(obs, s, upstream)
            cmd = np.empty((b, s.size))
            failed = np.zeros(b, dtype=bool)
            z_all = np.zeros((b, qp.n))
            for p, solver in enumerate(self._solvers[si]):
                solver.update(q=q[p], l=lo[p], u=up[p])
                res = solver.solve(raise_error=False)
                status = res.info.status
                self.last_status[si][p] = status
                if status in OK_STATUSES and res.x is not None and np.all(np.isfinite(res.x)):
                    cmd[p] = res.x[qp.u0]
                    z_all[p] = res.x
                    self.last_solution[si][p] = res.x
                    if qp.layout.soft:
                        slack = float(res.x[qp.n - qp.layout.n_slack :].max())
                        self.max_slack = max(self.max_slack, slack)
                else:
                    failed[p] = True
                    self.last_solution[si][p] = None
            if failed.any():
                self.n_fallbacks += int(failed.sum())
                cmd[failed] = self.fallback(obs, cavs)[failed]
            out[:, cavs] = np.clip(cmd, self.a_min_mps2, self.a_max_mps2)
            if self.use_upstream_plan:
                lay, last, steps = qp.layout, s.size - 1, np.arange(self.horizon + 1)
                x_abs = z_all[:, lay.x(last, steps)] + obs.position[:, s.leader][:, None]
                plans[cavs[-1]] = (x_abs, z_all[:, lay.v(last, steps)], ~failed)
        return out

    def plan(self, subsystem_index: int, platoon: int = 0) -> dict[str, np.ndarray] | None:
        """The last solved plan of one problem: x (relative), v (k, H+1), a, slack (k, H)."""
        z = self.last_solution[subsystem_index][platoon]
        if z is None:
            return None
        lay = self._qps[self._subsystems[subsystem_index].size].layout
        k, H = lay.k, lay.horizon
        out = {
            "x": z[: k * (H + 1)].reshape(k, H + 1),
            "v": z[k * (H + 1) : 2 * k * (H + 1)].reshape(k, H + 1),
            "a": z[2 * k * (H + 1) : 2 * k * (H + 1) + k * H].reshape(k, H),
        }
        if lay.soft:
            out["slack"] = z[2 * k * (H + 1) + k * H :].reshape(k, -1)
        return out


def make_mpc(**options: Any) -> MPCController:
    """Registry factory for ``mpc``."""
    return MPCController(**options)
