"""VT-Micro instantaneous fuel rate (Ahn, Rakha, Trani, Van Aerde 2002; paper eq. 13).

e(v, a) = exp(sum_ij K_ij v^i a^j) with v in km/h, a in km/h/s, result in L/s; one matrix for
a >= 0 and another for a < 0. ``vt_micro`` takes SI and returns ml/s.
"""

from __future__ import annotations

import numpy as np

from mixedplatoon.arraytypes import ArrayLike, FloatArray
from mixedplatoon.units import ACCEL_MAX_MPS2, ACCEL_MIN_MPS2, FREE_FLOW_SPEED_MPS, mps_to_kmh

# Row i = power of speed (km/h), column j = power of acceleration (km/h/s).
K_ACCEL = np.array(
    [
        [-7.73452, 0.22946, -0.00561, 9.773e-05],
        [0.02799, 0.0068, -0.00077221, 8.38e-06],
        [-0.0002228, -4.402e-05, 7.90e-07, 8.17e-07],
        [1.09e-06, 4.80e-08, 3.27e-08, -7.79e-09],
    ]
)
K_DECEL = np.array(
    [
        [-7.73452, -0.01799, -0.00427, 0.00018829],
        [0.02804, 0.00772, 0.00083744, -3.387e-05],
        [-0.00021988, -5.219e-05, -7.44e-06, 2.77e-07],
        [1.08e-06, 2.47e-07, 4.87e-08, 3.79e-10],
    ]
)


# Both matrices stacked: index 0 for a >= 0, 1 for a < 0; each element's own coefficients are
# gathered once, so one Horner evaluation serves both branches (the same operations on the same
# numbers as evaluating each branch, i.e. bit-identical, at half the cost).
_K_BY_SIGN = np.stack([K_ACCEL, K_DECEL])


def _log_rate(k: np.ndarray, v_kmh: np.ndarray, a_kmhs: np.ndarray) -> np.ndarray:
    # Horner in both variables: sum_i v^i (sum_j K_ij a^j); k is (4, 4) or (4, 4, ...) per element
    out = np.zeros_like(v_kmh)
    for i in range(3, -1, -1):
        row = ((k[i, 3] * a_kmhs + k[i, 2]) * a_kmhs + k[i, 1]) * a_kmhs + k[i, 0]
        out = out * v_kmh + row
    return out


def vt_micro(speed_mps: ArrayLike, accel_mps2: ArrayLike) -> FloatArray | float:
    """Fuel rate in ml/s for speed (m/s) and acceleration (m/s^2), element-wise.

    Speed is clipped to [0, v_f] and acceleration to [a_min, a_max] (docs/spec.md §7) before
    evaluating.
    """
    v = np.clip(np.asarray(speed_mps, dtype=float), 0.0, FREE_FLOW_SPEED_MPS)
    a = np.clip(np.asarray(accel_mps2, dtype=float), ACCEL_MIN_MPS2, ACCEL_MAX_MPS2)
    v, a = np.broadcast_arrays(v, a)
    coef = np.moveaxis(_K_BY_SIGN[(a < 0.0).astype(np.intp)], (-2, -1), (0, 1))
    out = np.exp(_log_rate(coef, mps_to_kmh(v), mps_to_kmh(a))) * 1000.0  # a: km/h/s
    return out if out.ndim else float(out)


def cruise_fuel(speed_mps: ArrayLike) -> FloatArray | float:
    """e(v, 0) in ml/s: the fuel rate cruising at the speed (equal to ``vt_micro(v, 0)``)."""
    v_kmh = mps_to_kmh(np.clip(np.asarray(speed_mps, dtype=float), 0.0, FREE_FLOW_SPEED_MPS))
    log_rate = np.zeros_like(v_kmh)
    for i in range(3, -1, -1):
        log_rate = log_rate * v_kmh + K_ACCEL[i, 0]
    out = np.exp(log_rate) * 1000.0
    return out if out.ndim else float(out)


def excess_fuel(speed_mps: ArrayLike, accel_mps2: ArrayLike) -> FloatArray | float:
    """Fuel above cruising at the same speed, e(v, a) - e(v, 0), in ml/s (reward variants)."""
    return vt_micro(speed_mps, accel_mps2) - cruise_fuel(speed_mps)
