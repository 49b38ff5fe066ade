"""What every HDV car-following model shares: parameter checks, per-vehicle broadcasting, a
delay line over whole time steps, and the batched stepper protocol.

A stepper is built once per rollout for B platoons of N followers and is then called every step
with the whole platoon state, arrays (B, V = N + 1), column 0 the platoon leader:
``stepper(speed_mps, gap_m, dv_mps, accel_mps2, step) -> (B, N)`` commanded accelerations of
all followers (dv = v_predecessor - v, gap bumper to bumper; column 0 of gap and dv is NaN).
The simulator bounds the command and integrates it (ballistic update), exactly as for IDM.
"""

from __future__ import annotations

from dataclasses import asdict, fields
from typing import Any, Protocol

import numpy as np


class HDVModelError(ValueError):
    """An unknown HDV model or preset, or a parameter set that is missing, of the wrong schema
    or not finite. The message names the model, the preset or file and the field."""


class HDVStepper(Protocol):
    def __call__(self, speed_mps: np.ndarray, gap_m: np.ndarray, dv_mps: np.ndarray,
                 accel_mps2: np.ndarray, step: int) -> np.ndarray: ...


def check_fields(params: Any, model: str, allow_zero: tuple[str, ...] = (),
                 integer: tuple[str, ...] = ()) -> None:
    """Every field finite and > 0 (>= 0 for ``allow_zero``; whole numbers for ``integer``)."""
    for f in fields(params):
        value = np.asarray(getattr(params, f.name), dtype=float)
        bad = ~np.isfinite(value) | (value < 0 if f.name in allow_zero else value <= 0)
        if f.name in integer:
            bad |= value != np.round(value)
        if np.any(bad):
            need = ">= 0" if f.name in allow_zero else "> 0"
            raise HDVModelError(
                f"{model} parameter {f.name} must be finite and {need}"
                + (" and a whole number" if f.name in integer else "") + f", got {value}")


def params_to_dict(params: Any) -> dict:
    return {k: np.asarray(v).tolist() for k, v in asdict(params).items()}


def steps_of(duration_s: float | np.ndarray, dt_s: float, what: str) -> np.ndarray:
    """A duration as whole time steps; refuses one that is not a multiple of dt (the models'
    update is tied to the time step)."""
    d = np.asarray(duration_s, dtype=float)
    n = np.round(d / dt_s)
    if np.any(np.abs(d - n * dt_s) > 1e-6 * max(dt_s, 1.0)):
        raise HDVModelError(f"{what} {d} s is not a multiple of the time step {dt_s} s")
    return n.astype(np.int64)


def per_follower(params: Any, b: int, n: int, scalar_fields: tuple[str, ...] = ()) -> dict:
    """Each field as a float (scalar parameter) or a (B, N) array (per follower: shape (N,) or
    (B, N)). ``scalar_fields`` must be one value for the whole platoon."""
    out: dict[str, Any] = {}
    for f in fields(params):
        arr = np.asarray(getattr(params, f.name), dtype=float)
        if arr.ndim == 0:
            out[f.name] = float(arr)
            continue
        if f.name in scalar_fields:
            raise HDVModelError(f"parameter {f.name} must be one value, got shape {arr.shape}")
        if arr.shape[-1] != n or arr.ndim > 2 or (arr.ndim == 2 and arr.shape[0] not in (1, b)):
            raise HDVModelError(
                f"HDV parameter {f.name} has shape {arr.shape}: use a float, one value per "
                f"follower ({n},) or per platoon and follower ({b}, {n})")
        out[f.name] = np.broadcast_to(arr, (b, n)).copy()
    return out


class DelayLine:
    """The last ``depth + 1`` platoon states, so a model can act on the state ``depth`` steps
    old. Before the first step the past is the initial state (a platoon in equilibrium)."""

    def __init__(self, depth: int):
        self.depth = int(depth)
        self.buffers: list[np.ndarray] | None = None

    def push(self, step: int, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        """Store this step's arrays; return those of ``step - depth`` (clamped at step 0)."""
        if self.depth == 0:
            return arrays
        size = self.depth + 1
        if self.buffers is None:
            self.buffers = [np.broadcast_to(a, (size, *a.shape)).copy() for a in arrays]
        for buf, a in zip(self.buffers, arrays, strict=True):
            buf[step % size] = a
        old = max(step - self.depth, 0) % size
        return tuple(buf[old] for buf in self.buffers)
