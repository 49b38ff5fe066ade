"""The step of a simulated vehicle (docs/spec.md §4): the bounded ballistic update and the
first-order actuator lag. This is the one implementation every engine and the training
environment use; ``physics.reference`` is an independent scalar oracle for tests.

All functions are element-wise over arrays of any shape (platoons x vehicles) and take optional
``out`` buffers, so the batched rollout runs them in place without allocating; with or without
buffers the numbers are the same, bit for bit. The order of floating-point operations is fixed
here (multiplication by 1 / dt), and SUMO's CAV side applies the same function.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixedplatoon.units import ACCEL_MAX_MPS2, ACCEL_MIN_MPS2, DT_S

# Physical top speed of a simulated vehicle (180 km/h). Not the speed limit v_f: exceeding
# v_f is penalised by the reward, not prevented by physics.
MAX_VEHICLE_SPEED_MPS = 50.0


@dataclass(frozen=True)
class StepBounds:
    """Step length and the bounds of the update: a in [a_min, a_max], 0 <= v' <= v_max."""

    dt_s: float = DT_S
    a_min_mps2: float = ACCEL_MIN_MPS2
    a_max_mps2: float = ACCEL_MAX_MPS2
    max_speed_mps: float = MAX_VEHICLE_SPEED_MPS


DEFAULT_BOUNDS = StepBounds()


def bound_acceleration(
    speed_mps: np.ndarray,
    accel_cmd_mps2: np.ndarray,
    dt_s: float = DT_S,
    a_min: float = ACCEL_MIN_MPS2,
    a_max: float = ACCEL_MAX_MPS2,
    max_speed_mps: float = MAX_VEHICLE_SPEED_MPS,
    out: np.ndarray | None = None,
    work: np.ndarray | None = None,
) -> np.ndarray:
    """Clip a commanded acceleration to [a_min, a_max] and so that 0 <= v + a dt <= v_max.

    ``out`` receives the bounded acceleration (it may be the command itself); ``work`` is a
    scratch buffer of the same shape."""
    inv_dt = 1.0 / dt_s
    shape = np.broadcast(speed_mps, accel_cmd_mps2).shape
    a = np.empty(shape) if out is None else out
    bound = np.empty(shape) if work is None else work
    np.clip(accel_cmd_mps2, a_min, a_max, out=a)
    np.multiply(speed_mps, -inv_dt, out=bound)
    np.maximum(a, bound, out=a)
    np.subtract(max_speed_mps, speed_mps, out=bound)
    bound *= inv_dt
    np.minimum(a, bound, out=a)
    return a


def ballistic_step(
    position_m: np.ndarray,
    speed_mps: np.ndarray,
    accel_mps2: np.ndarray,
    dt_s: float = DT_S,
    out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    work: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One ballistic step: v' = max(0, v + a dt), x' = x + (v + v') dt / 2.

    Returns (x', v', a_eff) where a_eff = (v' - v) / dt is the acceleration every index uses.
    This is SUMO's ``--step-method.ballistic`` update. ``out`` = (x', v', a_eff) buffers: x'
    may be ``position_m`` itself (updated in place); v' and a_eff must not alias the inputs,
    except a_eff may be ``accel_mps2``; ``work`` is a scratch buffer."""
    inv_dt = 1.0 / dt_s
    shape = np.broadcast(speed_mps, accel_mps2).shape
    if out is None:
        out = (np.empty(np.broadcast_shapes(np.shape(position_m), shape)), np.empty(shape),
               np.empty(shape))
    x_new, v_new, a_eff = out
    travel = np.empty(shape) if work is None else work
    np.multiply(accel_mps2, dt_s, out=v_new)
    v_new += speed_mps
    np.maximum(v_new, 0.0, out=v_new)
    np.subtract(v_new, speed_mps, out=a_eff)
    a_eff *= inv_dt
    np.add(speed_mps, v_new, out=travel)
    travel *= 0.5 * dt_s
    np.add(position_m, travel, out=x_new)
    return x_new, v_new, a_eff


def bounded_ballistic_step(
    position_m: np.ndarray,
    speed_mps: np.ndarray,
    accel_cmd_mps2: np.ndarray,
    bounds: StepBounds = DEFAULT_BOUNDS,
    out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    work: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The whole step of simulated vehicles from their commands: bound_acceleration, then
    ballistic_step. Returns (x', v', a_eff). With ``out`` = (x', v', a_eff) buffers the command
    is bounded inside a_eff's buffer (so ``accel_cmd_mps2`` may be that buffer); ``work`` is a
    scratch buffer of the speeds' shape."""
    a_buf = out[2] if out is not None else None
    if work is None:
        work = np.empty(np.broadcast(speed_mps, accel_cmd_mps2).shape)
    bounded = bound_acceleration(speed_mps, accel_cmd_mps2, bounds.dt_s, bounds.a_min_mps2,
                                 bounds.a_max_mps2, bounds.max_speed_mps, out=a_buf, work=work)
    return ballistic_step(position_m, speed_mps, bounded, bounds.dt_s, out=out, work=work)


def lag_factor(time_constant_s: np.ndarray | float, dt_s: float = DT_S) -> np.ndarray:
    """alpha = 1 - exp(-dt / T_a) of the exact discretisation (1 where T_a <= 0: no lag)."""
    t = np.asarray(time_constant_s, dtype=float)
    with np.errstate(divide="ignore"):
        return np.where(t > 0, 1.0 - np.exp(-dt_s / np.where(t > 0, t, 1.0)), 1.0)


def first_order_lag(actual_mps2: np.ndarray, commanded_mps2: np.ndarray,
                    time_constant_s: float, dt_s: float = DT_S) -> np.ndarray:
    """Actuator lag T_a da/dt = a_cmd - a, discretised exactly for a piecewise-constant command."""
    if time_constant_s <= 0.0:
        return np.asarray(commanded_mps2, dtype=float)
    return lagged_command(actual_mps2, commanded_mps2, 1.0 - np.exp(-dt_s / time_constant_s))


def lagged_command(actual_mps2: np.ndarray, commanded_mps2: np.ndarray,
                   alpha: np.ndarray | float) -> np.ndarray:
    """a + alpha (a_cmd - a): the actuator's acceleration after one step (alpha = lag_factor)."""
    return actual_mps2 + alpha * (commanded_mps2 - actual_mps2)
