"""Ballistic point-mass kinematics with acceleration and speed bounds (docs/spec.md §4).

All functions are pure and element-wise over arrays of any shape (platoons x vehicles).
"""

from __future__ import annotations

import numpy as np

from mixedplatoon.units import ACCEL_MAX_MPS2, ACCEL_MIN_MPS2, DT_S

# Physical top speed of a simulated vehicle (180 km/h). Not the speed limit v_f: exceeding
# v_f is penalised by the reward, not prevented by physics.
MAX_VEHICLE_SPEED_MPS = 50.0


def bound_acceleration(
    speed_mps,
    accel_cmd_mps2,
    dt_s: float = DT_S,
    a_min: float = ACCEL_MIN_MPS2,
    a_max: float = ACCEL_MAX_MPS2,
    max_speed_mps: float = MAX_VEHICLE_SPEED_MPS,
):
    """Clip a commanded acceleration to [a_min, a_max] and so that 0 <= v + a dt <= v_max."""
    a = np.clip(accel_cmd_mps2, a_min, a_max)
    a = np.maximum(a, -speed_mps / dt_s)
    return np.minimum(a, (max_speed_mps - speed_mps) / dt_s)


def ballistic_step(position_m, speed_mps, accel_mps2, dt_s: float = DT_S):
    """One ballistic step: v' = max(0, v + a dt), x' = x + (v + v') dt / 2.

    Returns (x', v', a_eff) where a_eff = (v' - v) / dt is the acceleration every index uses.
    This is SUMO's ``--step-method.ballistic`` update.
    """
    new_speed = np.maximum(0.0, speed_mps + accel_mps2 * dt_s)
    new_position = position_m + (speed_mps + new_speed) * (0.5 * dt_s)
    return new_position, new_speed, (new_speed - speed_mps) / dt_s


def first_order_lag(actual_mps2, commanded_mps2, time_constant_s: float, dt_s: float = DT_S):
    """Actuator lag T_a da/dt = a_cmd - a, discretised exactly for a piecewise-constant command."""
    if time_constant_s <= 0.0:
        return np.asarray(commanded_mps2, dtype=float)
    alpha = 1.0 - np.exp(-dt_s / time_constant_s)
    return actual_mps2 + alpha * (commanded_mps2 - actual_mps2)
