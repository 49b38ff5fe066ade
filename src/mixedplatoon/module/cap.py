"""The braking-distance safety cap: ONE definition, evaluated in numpy, in scalar math, in torch.

Derivation and proof of invariance: docs/safety.md. In this simulator's discrete ballistic
update, full braking at b from speed u lasts n = floor(u / (b h)) full steps plus one partial
step and covers D_b(u) = h [u / 2 + n u - b h n (n + 1) / 2]. The largest next speed u* that
keeps the next state safe for every predecessor step down to -b_p (margin m) is

    R = g + (v_p + v_p') h / 2 - v h / 2 - m,   v_p' = max(0, v_p - b_p h)
    u* = min(2 R / h, F^-1(R + D_bp(v_p'))),    F(u) = u h / 2 + D_b(u)

and the cap on the command is a* = (u* - v) / h; u* < 0 means that no admissible command is
safe. ``next_speed_bound`` writes these formulas once against a small operator set (``Ops``),
so the same text runs on numpy arrays (the env, the safety filter, batched evaluation), on
Python floats (the compiled decision of one platoon: a few CAVs cost less in scalar math
than in numpy calls) and on torch tensors (the ONNX export). Every backend performs the same
IEEE double operations in the same order, so numpy and scalar results are bit-identical.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mixedplatoon.units import ACCEL_MIN_MPS2, DT_S

BRAKE_DECEL_MPS2 = -ACCEL_MIN_MPS2  # b: every simulated vehicle brakes at most at -a_min


@dataclass(frozen=True)
class Ops:
    """The element-wise operations the cap needs, for one array backend."""

    floor: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    minimum: Callable[[Any, Any], Any]  # both arguments of the backend's type
    clamp_min: Callable[[Any, float], Any]  # max(x, c) with a Python float c
    where: Callable[[Any, Any, Any], Any]  # where(cond, x, y), y may be a Python float


NUMPY = Ops(np.floor, np.sqrt, np.minimum, np.maximum, np.where)
SCALAR = Ops(math.floor, math.sqrt, lambda a, b: a if a < b else b,
             lambda x, c: x if x > c else c, lambda c, x, y: x if c else y)


def torch_ops() -> Ops:
    import torch

    return Ops(torch.floor, torch.sqrt, torch.minimum, lambda x, c: torch.clamp(x, min=c),
               torch.where)


def braking_distance(speed_mps, decel_mps2=BRAKE_DECEL_MPS2, dt_s: float = DT_S,
                     ops: Ops = NUMPY):
    """D(u) = h [u/2 + n u - b h n (n + 1) / 2], n = floor(u / (b h)): the distance covered
    braking at ``decel`` from ``speed`` to standstill in the discrete ballistic update (last
    step clipped to land on v = 0); between u^2 / (2 b) and u^2 / (2 b) + b h^2 / 8."""
    u = ops.clamp_min(speed_mps, 0.0)
    n = ops.floor(u / (decel_mps2 * dt_s))
    return dt_s * (0.5 * u + n * u - 0.5 * decel_mps2 * dt_s * n * (n + 1.0))


def inverse_reach(c, decel_mps2: float, dt_s: float, ops: Ops = NUMPY):
    """The largest u >= 0 with F(u) = u h / 2 + D(u) <= c (F continuous, strictly increasing,
    F(0) = 0); -1 where c < 0 (no admissible speed)."""
    unit = decel_mps2 * dt_s * dt_s  # F at u = n b h is unit * n (n + 1) / 2
    cc = ops.clamp_min(c, 0.0) / unit
    n = ops.floor((ops.sqrt(8.0 * cc + 1.0) - 1.0) / 2.0)
    # guard the floor against rounding: want n (n + 1) / 2 <= cc < (n + 1) (n + 2) / 2
    n = ops.where((n + 1.0) * (n + 2.0) / 2.0 <= cc, n + 1.0, n)
    n = ops.where(n * (n + 1.0) / 2.0 > cc, ops.clamp_min(n - 1.0, 0.0), n)
    u = c / (dt_s * (n + 1.0)) + 0.5 * decel_mps2 * dt_s * n
    return ops.where(c < 0.0, -1.0, u)


def next_speed_bound(gap_m, speed_mps, pred_speed_mps, margin_m: float,
                     decel_mps2: float = BRAKE_DECEL_MPS2, pred_decel_mps2=None,
                     dt_s: float = DT_S, ops: Ops = NUMPY):
    """u*: the largest next speed that keeps the state safe (module doc); < 0: none is."""
    b = float(decel_mps2)
    bp = b if pred_decel_mps2 is None else pred_decel_mps2
    h = float(dt_s)
    v = ops.clamp_min(speed_mps, 0.0)
    vp = ops.clamp_min(pred_speed_mps, 0.0)
    vp_next = ops.clamp_min(vp - bp * h, 0.0)
    r = gap_m + 0.5 * h * (vp + vp_next) - 0.5 * h * v - margin_m
    u_gap = 2.0 * r / h
    u_stop = inverse_reach(r + braking_distance(vp_next, bp, h, ops), b, h, ops)
    return ops.minimum(u_gap, u_stop), v


def capped_command(cmd, gap_m, speed_mps, pred_speed_mps, margin_m: float,
                   a_min_mps2: float = ACCEL_MIN_MPS2, dt_s: float = DT_S, ops: Ops = NUMPY):
    """min(cmd, max(a*, a_min)): the module's safety cap (a* = -inf when no command is safe,
    so the cap is then a_min, full braking)."""
    u, v = next_speed_bound(gap_m, speed_mps, pred_speed_mps, margin_m, -a_min_mps2, None,
                            dt_s, ops)
    cap = ops.where(u < 0.0, a_min_mps2, ops.clamp_min((u - v) / dt_s, a_min_mps2))
    return ops.minimum(cmd, cap)
