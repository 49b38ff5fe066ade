"""A safety filter for any CAV controller: a discrete-time braking-distance barrier.

Derivation and proof of invariance: docs/safety.md. The bound itself (braking distance and
the largest safe next speed) is written once, in module.cap, which the control modules' cap
and its ONNX export use too.

The filter bounds each CAV's commanded acceleration so that, in THIS simulator (ballistic update
v' = max(0, v + a dt), x' = x + (v + v') dt / 2, commands clipped to [a_min, a_max] and to
v + a dt >= 0), no collision can occur even if the vehicle ahead brakes at full force at any
time, with the CAV reacting one step later (its command for the current step is already fixed).

Notation: h = dt, b = -a_min > 0 the CAV's braking capacity, b_p >= b the predecessor's
(b for simulated predecessors, ``leader_decel_mps2`` for the data leader), m > 0 the margin
``min_gap_m``. Full braking from speed u lasts n = floor(u / (b h)) full steps and one partial
step (the simulator clips the last one so that the speed lands on 0), covering exactly

    D_b(u) = h [u / 2 + n u - b h n (n + 1) / 2]          (discrete braking distance)

The safe set is S = {g >= m and g + D_bp(v_p) - D_b(v) >= m}: its value
``safety_value = min(g, g + D_bp(v_p) - D_b(v))`` is the smallest future gap (at the samples) if
both vehicles brake fully from now on. The filter keeps the next state in S for the worst
predecessor step (v_p' = max(0, v_p - b_p h)), which gives a closed-form upper bound a* on the
command; S is invariant under it (a_min is always admissible inside S). See docs/safety.md.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from mixedplatoon.module.cap import braking_distance, next_speed_bound
from mixedplatoon.physics.rollout import Controller, Observation
from mixedplatoon.units import ACCEL_MAX_MPS2, ACCEL_MIN_MPS2, DT_S

DEFAULT_MIN_GAP_M = 0.5  # margin m: the smallest bumper gap the filter keeps in the worst case
_TARGET_EPS_M = 1e-7  # the bound aims this far inside S, so rounding never leaves it
_UNSAFE_TOL_M = 1e-9  # a state counts as outside S when its value is below m by more than this


def safety_value(
    gap_m: np.ndarray | float,
    speed_mps: np.ndarray | float,
    pred_speed_mps: np.ndarray | float,
    decel_mps2: float = -ACCEL_MIN_MPS2,
    pred_decel_mps2: np.ndarray | float | None = None,
    dt_s: float = DT_S,
) -> np.ndarray:
    """min(g, g + D_bp(v_p) - D_b(v)): the smallest sampled gap if both vehicles brake fully
    from now on (exact for pred_decel >= decel). The state is safe with margin m iff >= m."""
    bp = decel_mps2 if pred_decel_mps2 is None else pred_decel_mps2
    g = np.asarray(gap_m, dtype=float)
    final = g + braking_distance(pred_speed_mps, bp, dt_s) - braking_distance(
        speed_mps, decel_mps2, dt_s
    )
    return np.minimum(g, final)


def safe_acceleration_bound(
    gap_m: np.ndarray | float,
    speed_mps: np.ndarray | float,
    pred_speed_mps: np.ndarray | float,
    min_gap_m: float = DEFAULT_MIN_GAP_M,
    decel_mps2: float = -ACCEL_MIN_MPS2,
    pred_decel_mps2: np.ndarray | float | None = None,
    dt_s: float = DT_S,
) -> np.ndarray:
    """The largest acceleration a* for this step that keeps the next state in the safe set for
    every predecessor acceleration in [-pred_decel, +inf). Arrays broadcast.

    With u = v + a h the CAV's next speed, G0 = g + (v_p + v_p') h / 2 the gap after the worst
    predecessor step (v_p' = max(0, v_p - b_p h)) before the CAV's own advance, and
    R = G0 - v h / 2 - m, the two conditions are
        g' >= m                 <=>  u h / 2 <= R
        g' + D_bp(v_p') - D_b(u) >= m  <=>  F(u) = u h / 2 + D_b(u) <= R + D_bp(v_p'),
    so a* = (min(2 R / h, F^-1(R + D_bp(v_p'))) - v) / h. a* below max(a_min, -v/h), the
    strongest braking the simulator allows, means no admissible command is safe (-inf if even
    stopping within the step is too late).
    """
    bp = None if pred_decel_mps2 is None else np.asarray(pred_decel_mps2, dtype=float)
    u, v = next_speed_bound(np.asarray(gap_m, dtype=float), np.asarray(speed_mps, dtype=float),
                            np.asarray(pred_speed_mps, dtype=float), min_gap_m,
                            float(decel_mps2), bp, float(dt_s))
    return np.where(u < 0.0, -np.inf, (u - v) / float(dt_s))


@dataclass
class SafetyReport:
    """What the filter did since its last reset. Arrays (B, V); column 0 (leader) stays 0.

    interventions: steps where it lowered the inner command; unsafe: steps where the state was
    already outside the safe set (safety value < min_gap_m) and it commanded a_min;
    first_unsafe_step: the first such step or -1; nonfinite: steps where the inner controller
    returned NaN/inf (replaced by a_min); min_value_m: the smallest safety value seen
    (>= min_gap_m while the guarantee holds).
    """

    steps: int
    interventions: np.ndarray
    unsafe: np.ndarray
    first_unsafe_step: np.ndarray
    nonfinite: np.ndarray
    min_value_m: np.ndarray

    @property
    def n_unsafe(self) -> int:
        return int(self.unsafe.sum())

    @property
    def n_interventions(self) -> int:
        return int(self.interventions.sum())

    def to_dict(self) -> dict:
        finite = self.min_value_m[np.isfinite(self.min_value_m)]
        return {
            "steps": self.steps,
            "interventions": self.n_interventions,
            "unsafe_steps": self.n_unsafe,
            "nonfinite_commands": int(self.nonfinite.sum()),
            "platoons_with_unsafe_state": int((self.unsafe.sum(axis=1) > 0).sum()),
            "min_safety_value_m": float(finite.min()) if finite.size else None,
        }


class SafetyFilter:
    """Wrap any CAV Controller; bound its commands so no CAV can collide (docs/safety.md).

    inner: the controller to filter (reset and called as usual; its output is not modified in
    place). min_gap_m: the margin m > 0 kept in the worst case (>= b dt^2 = 0.04 m also keeps
    the ballistic paths apart between samples). a_min/a_max/dt: must equal the simulator's
    (SimulationOptions). leader_decel_mps2: braking capacity b_p assumed for the platoon leader
    (data), default -a_min; must be >= -a_min. on_unsafe: 'record' (default), 'warn' or 'raise'
    when a state is found outside the safe set.

    The guarantee assumes no actuator lag, no V2X delay and no sensor noise (SimulationOptions
    defaults), and that the data leader never brakes harder than leader_decel_mps2.
    """

    def __init__(
        self,
        inner: Controller,
        min_gap_m: float = DEFAULT_MIN_GAP_M,
        a_min_mps2: float = ACCEL_MIN_MPS2,
        a_max_mps2: float = ACCEL_MAX_MPS2,
        dt_s: float = DT_S,
        leader_decel_mps2: float | None = None,
        on_unsafe: str = "record",
        name: str | None = None,
    ):
        if not (callable(inner) and callable(getattr(inner, "reset", None))):
            raise TypeError(
                f"SafetyFilter needs a Controller with reset(n_platoons, topology) and "
                f"__call__(obs), got {type(inner).__name__}"
            )
        if not np.isfinite(min_gap_m) or min_gap_m <= 0:
            raise ValueError(f"min_gap_m must be > 0 (a collision is gap <= 0), got {min_gap_m}")
        if not (np.isfinite(a_min_mps2) and a_min_mps2 < 0):
            raise ValueError(f"a_min_mps2 must be < 0, got {a_min_mps2}")
        if not (np.isfinite(a_max_mps2) and a_max_mps2 > 0):
            raise ValueError(f"a_max_mps2 must be > 0, got {a_max_mps2}")
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        decel = -float(a_min_mps2)
        lead = decel if leader_decel_mps2 is None else float(leader_decel_mps2)
        if not np.isfinite(lead) or lead < decel:
            raise ValueError(
                f"leader_decel_mps2 = {leader_decel_mps2} must be >= -a_min = {decel}: the bound "
                "assumes the vehicle ahead brakes at least as hard as the CAV can"
            )
        if on_unsafe not in ("record", "warn", "raise"):
            raise ValueError(f"on_unsafe must be 'record', 'warn' or 'raise', got {on_unsafe!r}")
        self.inner = inner
        self.min_gap_m = float(min_gap_m)
        self.a_min = float(a_min_mps2)
        self.a_max = float(a_max_mps2)
        self.dt = float(dt_s)
        self.decel = decel
        self.leader_decel = lead
        self.on_unsafe = on_unsafe
        self.name = name or f"{getattr(inner, 'name', type(inner).__name__)}+safety"
        self._report: SafetyReport | None = None
        self._cav = np.zeros(1, dtype=bool)
        self._pred_decel = np.array([decel])

    def reset(self, n_platoons: int, topology: tuple[int, ...]) -> None:
        self.inner.reset(n_platoons, topology)
        topo = tuple(int(t) for t in topology)
        v = len(topo) + 1
        self._cav = np.array([False] + [t == 0 for t in topo])
        self._pred_decel = np.full(v - 1, self.decel)
        self._pred_decel[0] = self.leader_decel
        zeros = np.zeros((n_platoons, v), dtype=np.int64)
        self._report = SafetyReport(
            0, zeros.copy(), zeros.copy(), np.full((n_platoons, v), -1, dtype=np.int64),
            zeros.copy(), np.full((n_platoons, v), np.inf),
        )

    @property
    def report(self) -> SafetyReport:
        if self._report is None:
            raise RuntimeError("SafetyFilter.report: call reset() (or run a simulation) first")
        return self._report

    def bound(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """(a* (B, V-1), safety value (B, V-1)) of every follower column for this observation."""
        gap, v, vp = obs.gap[:, 1:], obs.speed[:, 1:], obs.speed[:, :-1]
        value = safety_value(gap, v, vp, self.decel, self._pred_decel, self.dt)
        a_star = safe_acceleration_bound(
            gap, v, vp, self.min_gap_m + _TARGET_EPS_M, self.decel, self._pred_decel, self.dt
        )
        return a_star, value

    def __call__(self, obs: Observation) -> np.ndarray:
        rep = self.report
        if obs.speed.shape != rep.unsafe.shape:
            raise ValueError(
                f"SafetyFilter: observation has shape {obs.speed.shape}, reset() was called for "
                f"{rep.unsafe.shape}"
            )
        raw = np.asarray(self.inner(obs), dtype=float)
        if raw.shape != obs.speed.shape:
            raise ValueError(
                f"inner controller {getattr(self.inner, 'name', '?')} returned shape {raw.shape}, "
                f"expected {obs.speed.shape}"
            )
        cmd = raw.copy()
        f = cmd[:, 1:]
        cav = self._cav[1:]
        bad = ~np.isfinite(f)
        a_star, value = self.bound(obs)
        # Inside the safe set a_min (full braking) always keeps it (docs/safety.md); a* below
        # a_min happens only at the boundary, within rounding of the margin's epsilon.
        unsafe = value < self.min_gap_m - _UNSAFE_TOL_M
        limited = np.where(bad, self.a_min, np.minimum(f, np.maximum(a_star, self.a_min)))
        limited = np.where(unsafe, self.a_min, limited)
        intervened = ~bad & ~unsafe & (np.minimum(f, self.a_max) > a_star)
        f[:] = np.where(cav, limited, f)
        # bookkeeping (CAV columns only)
        unsafe &= cav
        rep.interventions[:, 1:] += intervened & cav
        rep.nonfinite[:, 1:] += bad & cav
        rep.unsafe[:, 1:] += unsafe
        first = rep.first_unsafe_step[:, 1:]
        first[:] = np.where(unsafe & (first < 0), obs.step, first)
        cur = rep.min_value_m[:, 1:]
        np.minimum(cur, np.where(cav, value, np.inf), out=cur)
        rep.steps += 1
        if unsafe.any() and self.on_unsafe != "record":
            b_idx, v_idx = np.nonzero(unsafe)
            msg = (
                f"SafetyFilter: {unsafe.sum()} CAV state(s) outside the safe set at step "
                f"{obs.step} (first: platoon {b_idx[0]}, vehicle {v_idx[0] + 1}, safety value "
                f"{value[b_idx[0], v_idx[0]]:.3f} m < {self.min_gap_m} m); commanding a_min"
            )
            if self.on_unsafe == "raise":
                raise UnsafeStateError(msg)
            warnings.warn(msg, RuntimeWarning, stacklevel=2)
        return cmd


class UnsafeStateError(RuntimeError):
    """A CAV state outside the safe set (raised only with on_unsafe='raise')."""
