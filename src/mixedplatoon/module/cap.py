"""The residual prior and the braking-distance safety cap: ONE text, several backends.

Derivation and proof of invariance: docs/safety.md. In this simulator's discrete ballistic
update, full braking at b from speed u lasts n = floor(u / (b h)) full steps plus one partial
step and covers D_b(u) = h [u / 2 + n u - b h n (n + 1) / 2]. The largest next speed u* that
keeps the next state safe for every predecessor step down to -b_p (margin m) is

    R = g + (v_p + v_p') h / 2 - v h / 2 - m,   v_p' = max(0, v_p - b_p h)
    u* = min(2 R / h, F^-1(R + D_bp(v_p'))),    F(u) = u h / 2 + D_b(u)

and the cap on the command is a* = (u* - v) / h; u* < 0 means that no admissible command is
safe.

The functions below are written once against five element-wise names (``floor``, ``sqrt``,
``minimum``, ``clamp_min``, ``where``). As defined in this file they run on numpy arrays (the
env, the safety filter, batched evaluation). ``backend(name)`` recompiles the same code objects
against another namespace: 'scalar' (Python floats, math), 'numba' (the same scalar code
compiled by numba: the per-platoon decision) and 'torch' (tensors: the ONNX export). Every
backend performs the same IEEE double operations in the same order, so numpy, scalar and
numba results are bit-identical (tests/test_module.py). ``decide_rows``, the whole action
law element by element, is the 'scalar' / 'numba' backend of module.ops.command.
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable
from typing import Any

import numpy as np

from mixedplatoon.units import ACCEL_MIN_MPS2, DT_S

BRAKE_DECEL_MPS2 = -ACCEL_MIN_MPS2  # b: every simulated vehicle brakes at most at -a_min
NAN = float("nan")

# the numpy namespace of the formulas (the other backends rebind these names)
floor, sqrt, minimum, clamp_min, where = np.floor, np.sqrt, np.minimum, np.maximum, np.where


def braking_distance(speed_mps: Any, decel_mps2: Any = BRAKE_DECEL_MPS2,
                     dt_s: float = DT_S) -> Any:
    """D(u) = h [u/2 + n u - b h n (n + 1) / 2], n = floor(u / (b h)): the distance covered
    braking at ``decel`` from ``speed`` to standstill in the discrete ballistic update (last
    step clipped to land on v = 0); between u^2 / (2 b) and u^2 / (2 b) + b h^2 / 8."""
    u = clamp_min(speed_mps, 0.0)
    n = floor(u / (decel_mps2 * dt_s))
    return dt_s * (0.5 * u + n * u - 0.5 * decel_mps2 * dt_s * n * (n + 1.0))


def inverse_reach(c: Any, decel_mps2: float, dt_s: float) -> Any:
    """The largest u >= 0 with F(u) = u h / 2 + D(u) <= c (F continuous, strictly increasing,
    F(0) = 0); -1 where c < 0 (no admissible speed)."""
    unit = decel_mps2 * dt_s * dt_s  # F at u = n b h is unit * n (n + 1) / 2
    cc = clamp_min(c, 0.0) / unit
    n = floor((sqrt(8.0 * cc + 1.0) - 1.0) / 2.0)
    # guard the floor against rounding: want n (n + 1) / 2 <= cc < (n + 1) (n + 2) / 2
    n = where((n + 1.0) * (n + 2.0) / 2.0 <= cc, n + 1.0, n)
    n = where(n * (n + 1.0) / 2.0 > cc, clamp_min(n - 1.0, 0.0), n)
    u = c / (dt_s * (n + 1.0)) + 0.5 * decel_mps2 * dt_s * n
    return where(c < 0.0, -1.0, u)


def next_speed_bound(gap_m: Any, speed_mps: Any, pred_speed_mps: Any, margin_m: float,
                     decel_mps2: float = BRAKE_DECEL_MPS2, pred_decel_mps2: Any = None,
                     dt_s: float = DT_S) -> tuple[Any, Any]:
    """(u*, max(v, 0)): the largest next speed that keeps the state safe (module doc; < 0:
    none is) and the CAV's speed."""
    b = float(decel_mps2)
    bp = b if pred_decel_mps2 is None else pred_decel_mps2
    h = float(dt_s)
    v = clamp_min(speed_mps, 0.0)
    vp = clamp_min(pred_speed_mps, 0.0)
    vp_next = clamp_min(vp - bp * h, 0.0)
    r = gap_m + 0.5 * h * (vp + vp_next) - 0.5 * h * v - margin_m
    u_gap = 2.0 * r / h
    u_stop = inverse_reach(r + braking_distance(vp_next, bp, h), b, h)
    return minimum(u_gap, u_stop), v


def capped_command(cmd: Any, gap_m: Any, speed_mps: Any, pred_speed_mps: Any, margin_m: float,
                   a_min_mps2: float = ACCEL_MIN_MPS2, dt_s: float = DT_S) -> Any:
    """min(cmd, max(a*, a_min)): the module's safety cap (a* = -inf when no command is safe,
    so the cap is then a_min, full braking)."""
    u, v = next_speed_bound(gap_m, speed_mps, pred_speed_mps, margin_m, -a_min_mps2, None,
                            dt_s)
    cap = where(u < 0.0, a_min_mps2, clamp_min((u - v) / dt_s, a_min_mps2))
    return minimum(cmd, cap)


def residual_command(u: Any, dd_m: Any, dv_mps: Any, pred_accel_mps2: Any, k_s: float,
                     k_v: float, k_a: float, u_min: float, u_max: float) -> Any:
    """The residual-ctgff law before the cap: k_s dd + k_v dv + k_a a_pred + clip(u)."""
    return (k_s * dd_m + k_v * dv_mps + k_a * pred_accel_mps2
            + minimum(clamp_min(u, u_min), u_max))


# decide_rows' law parameters (module.ops.kernel_law_arguments packs them, float64)
COL, PRED_COL, OUT_COL, RESIDUAL, CAPPED, K_S, K_V, K_A, U_MIN, U_MAX, MARGIN, A_MIN, DT = \
    range(13)


def decide_rows(u: Any, dd: Any, dv: Any, pred_accel: Any, gap: Any, speed: Any,
                pred_speed: Any, law: Any, out: Any) -> int:
    """The action law element by element (the scalar backends' loop); returns the number of
    non-finite commands written.

    u (B, k): the policy output. CAV i of row r reads dd, dv, gap and speed at
    [r][law[COL] + i], pred_accel and pred_speed at [r][law[PRED_COL] + i] and writes its
    command to out[r][law[OUT_COL] + i]: (B, k) arrays with the offsets 0, or the platoon's
    (B, V) arrays with the subsystem's columns, sliced by no one. gap, speed and pred_speed
    are read only by the cap (any array of the shape without it). ``law``: the law's
    parameters after the offsets (module.ops.kernel_law_arguments: residual, capped, gains,
    output bounds, margin, a_min, h), indexed by the names above. A non-finite input the law
    reads gives NaN (scalar min/max would hide it, numpy's propagate it), which the caller
    reports."""
    col, pcol, ocol = int(law[COL]), int(law[PRED_COL]), int(law[OUT_COL])
    residual, capped = law[RESIDUAL] != 0.0, law[CAPPED] != 0.0
    k_s, k_v, k_a, u_min, u_max = law[K_S], law[K_V], law[K_A], law[U_MIN], law[U_MAX]
    margin_m, a_min_mps2, dt_s = law[MARGIN], law[A_MIN], law[DT]
    bad = 0
    for row in range(len(u)):
        ur, ddr, dvr, par = u[row], dd[row], dv[row], pred_accel[row]
        gr, sr, psr, outr = gap[row], speed[row], pred_speed[row], out[row]
        for i in range(len(ur)):
            c, p = col + i, pcol + i
            x = (ur[i], ddr[c], dvr[c], par[p], gr[c], sr[c], psr[p])
            total = x[0] + x[1] + x[2] + x[3]
            if capped:
                total = total + x[4] + x[5] + x[6]
            if not total - total == 0.0:  # NaN or inf among the inputs
                outr[ocol + i] = NAN
                bad += 1
                continue
            if residual:
                a = residual_command(x[0], x[1], x[2], x[3], k_s, k_v, k_a, u_min, u_max)
            else:  # direct-capped: the policy's own acceleration, clipped to its bounds
                a = minimum(clamp_min(x[0], u_min), u_max)
            if capped:
                a = capped_command(a, x[4], x[5], x[6], margin_m, a_min_mps2, dt_s)
            if not a - a == 0.0:
                bad += 1
            outr[ocol + i] = a
    return bad


_FORMULAS = ("braking_distance", "inverse_reach", "next_speed_bound", "capped_command",
             "residual_command", "decide_rows")
_BACKENDS: dict[str, types.SimpleNamespace] = {}


def _scalar_ops() -> dict:
    def _min(a: float, b: float) -> float:
        return a if a < b else b

    def _clamp(x: float, c: float) -> float:
        return x if x > c else c

    def _where(cond: bool, x: float, y: float) -> float:
        return x if cond else y

    return {"floor": math.floor, "sqrt": math.sqrt, "minimum": _min, "clamp_min": _clamp,
            "where": _where}


def _rebind(ops: dict, wrap: Callable[[Callable], Callable] | None = None
            ) -> types.SimpleNamespace:
    namespace = dict(globals())
    namespace.update(ops)
    for name in _FORMULAS:
        f = globals()[name]
        g = types.FunctionType(f.__code__, namespace, name, f.__defaults__)
        namespace[name] = wrap(g) if wrap is not None else g
    return types.SimpleNamespace(**{n: namespace[n] for n in _FORMULAS})


def numba_jit() -> Callable[[Callable], Callable]:
    """numba's njit as the decision's kernels are compiled: no fastmath (the IEEE order is
    kept), no on-disk cache (compiled code is never loaded from a file), bounds checked (a
    state array of the wrong shape raises IndexError instead of reading past its end)."""
    try:
        import numba
    except ImportError as exc:
        from mixedplatoon.extras import MissingExtraError

        raise MissingExtraError("numba", "the numba decision backend") from exc
    return numba.njit(cache=False, nogil=True, boundscheck=True)


def backend(name: str) -> types.SimpleNamespace:
    """The formulas compiled for 'numpy', 'scalar', 'numba' or 'torch' (built once)."""
    if name not in _BACKENDS:
        if name == "numpy":
            ns = types.SimpleNamespace(**{n: globals()[n] for n in _FORMULAS})
        elif name == "scalar":
            ns = _rebind(_scalar_ops())
        elif name == "numba":
            jit = numba_jit()
            ops = {n: jit(f) for n, f in _scalar_ops().items() if n not in ("floor", "sqrt")}
            ns = _rebind({"floor": math.floor, "sqrt": math.sqrt, **ops}, jit)
        elif name == "torch":
            import torch

            ns = _rebind({"floor": torch.floor, "sqrt": torch.sqrt, "minimum": torch.minimum,
                          "clamp_min": lambda x, c: torch.clamp(x, min=c),
                          "where": torch.where})
        else:
            raise ValueError(f"unknown backend {name!r}: numpy, scalar, numba or torch")
        _BACKENDS[name] = ns
    return _BACKENDS[name]
