"""A deliberately plain, scalar, per-vehicle Python implementation of the rollout.

It exists as an independent second implementation: tests compare the batched engine against it,
and the throughput benchmark measures the batched engine against it. Never use it for work.
Supports IDM HDVs and a linear constant-time-gap CAV law (a = k_s dd + k_v dv + k_a a_pred).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from mixedplatoon.physics.idm import IDMParams
from mixedplatoon.units import (
    ACCEL_MAX_MPS2,
    ACCEL_MIN_MPS2,
    DT_S,
    STANDSTILL_SPACING_M,
    TIME_GAP_S,
    VEHICLE_LENGTH_M,
)


def reference_rollout(
    leader_speed: Sequence[float],
    leader_x0: float,
    leader_length: float,
    topology: Sequence[int],
    idm: IDMParams,
    ctg_gains: tuple[float, float, float] = (0.2, 0.6, 0.0),
    dt: float = DT_S,
    a_min: float = ACCEL_MIN_MPS2,
    a_max: float = ACCEL_MAX_MPS2,
    v_max: float = 50.0,
) -> tuple[list[list[float]], list[list[float]], list[list[float]]]:
    """One platoon: lists of per-step [x], [v], [a] (a of step t acts from t to t+1)."""
    v0, T, s0, am, b, delta = (
        float(idm.desired_speed_mps),
        float(idm.time_gap_s),
        float(idm.min_gap_m),
        float(idm.max_accel_mps2),
        float(idm.comfort_decel_mps2),
        float(idm.delta),
    )
    ks, kv, ka = ctg_gains
    n = len(topology)
    # leader positions by ballistic integration of its speed
    lx = [leader_x0]
    for t in range(1, len(leader_speed)):
        lx.append(lx[-1] + (leader_speed[t - 1] + leader_speed[t]) * dt / 2)
    la = [(leader_speed[t + 1] - leader_speed[t]) / dt for t in range(len(leader_speed) - 1)] + [
        0.0
    ]
    x = [lx[0]]
    v = [leader_speed[0]] * (n + 1)
    for i in range(1, n + 1):
        pred_len = leader_length if i == 1 else VEHICLE_LENGTH_M
        if topology[i - 1] == 0:
            spacing = v[i] * TIME_GAP_S + STANDSTILL_SPACING_M + (pred_len - VEHICLE_LENGTH_M)
        else:
            spacing = (s0 + v[i] * T) / math.sqrt(1 - (v[i] / v0) ** delta) + pred_len
        x.append(x[i - 1] - spacing)
    a = [la[0]] + [0.0] * n
    xs, vs, as_ = [], [], []
    for t in range(len(leader_speed)):
        xs.append(list(x))
        vs.append(list(v))
        if t == len(leader_speed) - 1:
            as_.append(list(a))
            break
        new_x, new_v, new_a = [lx[t + 1]], [leader_speed[t + 1]], [la[t]]
        for i in range(1, n + 1):
            pred_len = leader_length if i == 1 else VEHICLE_LENGTH_M
            gap = x[i - 1] - x[i] - pred_len
            if topology[i - 1] == 1:
                s_star = s0 + max(
                    0.0, v[i] * T + v[i] * (v[i] - v[i - 1]) / (2 * math.sqrt(am * b))
                )
                cmd = am * (1 - (v[i] / v0) ** delta - (s_star / max(gap, 1e-3)) ** 2)
            else:
                # the policy keeps the 6 ft standstill bumper gap behind any predecessor length
                dd = (x[i - 1] - x[i]) - (v[i] * TIME_GAP_S + STANDSTILL_SPACING_M) - (
                    pred_len - VEHICLE_LENGTH_M)
                cmd = ks * dd + kv * (v[i - 1] - v[i]) + ka * a[i - 1]
            cmd = min(max(cmd, a_min), a_max)
            cmd = max(cmd, -v[i] / dt)
            cmd = min(cmd, (v_max - v[i]) / dt)
            vn = max(0.0, v[i] + cmd * dt)
            new_x.append(x[i] + (v[i] + vn) * dt / 2)
            new_v.append(vn)
            new_a.append((vn - v[i]) / dt)
        as_.append(new_a)
        a = list(new_a)
        a[0] = la[t + 1]
        x, v = new_x, new_v
    return xs, vs, as_
