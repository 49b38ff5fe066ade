"""Intelligent Driver Model (Treiber, Hennecke, Helbing 2000), batched, for HDVs (docs/spec.md §11):
the model's one home (physics.idm re-exports it), with its record for the registry (fit bounds,
equilibrium with its fallback, the historic preset names).

a = a_max [1 - (v/v0)^delta - (s*/s)^2],  s* = s0 + max(0, v T + v dv / (2 sqrt(a_max b)))
with s the bumper-to-bumper gap and dv = v - v_leader. Parameters may be floats or arrays that
broadcast against the state (per-vehicle heterogeneity).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields, replace
from importlib import resources
from typing import Any

import numpy as np

from mixedplatoon.arraytypes import ArrayLike, FloatArray
from mixedplatoon.physics.hdv.base import HDVModel, HDVModelError, per_follower

# what physics.idm re-exports (the names the package has always imported from there)
__all__ = ["IDM_PRESETS", "MIN_GAP_EPS_M", "SETA_LANE2_QUICKFIT", "TREIBER2000", "IDMParams",
           "heterogeneous", "idm_acceleration", "idm_acceleration_into", "idm_equilibrium_gap",
           "idm_params_by_vehicle", "idm_preset"]

MIN_GAP_EPS_M = 1e-3  # keeps (s*/s)^2 finite at contact; a gap this small is a collision anyway


@dataclass(frozen=True)
class IDMParams:
    """IDM parameters in SI. Each field is a float or an array broadcastable to the state."""

    desired_speed_mps: float | np.ndarray = 33.3  # v0
    time_gap_s: float | np.ndarray = 1.6  # T
    min_gap_m: float | np.ndarray = 2.0  # s0 (bumper to bumper)
    max_accel_mps2: float | np.ndarray = 0.73  # a
    comfort_decel_mps2: float | np.ndarray = 1.67  # b
    delta: float | np.ndarray = 4.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = np.asarray(getattr(self, f.name), dtype=float)
            if not np.all(np.isfinite(value)) or np.any(value <= 0):
                raise ValueError(f"IDM parameter {f.name} must be finite and > 0, got {value}")

    def to_dict(self) -> dict:
        return {k: (np.asarray(v).tolist()) for k, v in asdict(self).items()}

    def index(self, idx: Any) -> IDMParams:
        """Parameters of a subset of vehicles (for array-valued parameters)."""
        return IDMParams(
            **{
                f.name: (
                    np.asarray(getattr(self, f.name))[idx]
                    if np.ndim(getattr(self, f.name))
                    else getattr(self, f.name)
                )
                for f in fields(self)
            }
        )


TREIBER2000 = IDMParams(33.3, 1.6, 2.0, 0.73, 1.67, 4.0)
# Pooled gap-RMSE fit on set A lane 2 (docs/spec.md §11.1 reference; the project's own fit is
# `calibrated`).
SETA_LANE2_QUICKFIT = IDMParams(17.1, 1.49, 0.5, 2.55, 2.51, 4.0)


def _load_calibrated() -> IDMParams | None:
    try:
        text = resources.files("mixedplatoon.resources").joinpath("idm_calibrated.json").read_text()
    except (FileNotFoundError, ModuleNotFoundError):
        return None
    data = json.loads(text)["params"]
    return IDMParams(**{f.name: float(data[f.name]) for f in fields(IDMParams)})


def idm_preset(name: str = "calibrated") -> IDMParams:
    """Named IDM parameter sets: 'calibrated' (default, fitted on the training pairs),
    'treiber2000', 'seta-lane2-quickfit'."""
    key = name.strip().lower().replace("_", "-")
    if key == "treiber2000":
        return TREIBER2000
    if key in ("seta-lane2-quickfit", "seta-lane2"):
        return SETA_LANE2_QUICKFIT
    if key in ("calibrated", "default"):
        params = _load_calibrated()
        if params is None:
            raise FileNotFoundError(
                "the calibrated IDM parameters (resources/idm_calibrated.json) are missing: "
                "run `mixedplatoon calibrate-idm` or choose --idm treiber2000"
            )
        return params
    raise ValueError(
        f"unknown IDM preset {name!r}: use calibrated, treiber2000 or seta-lane2-quickfit"
    )


IDM_PRESETS = ("calibrated", "treiber2000", "seta-lane2-quickfit")


def idm_acceleration(speed_mps: ArrayLike, gap_m: ArrayLike, leader_speed_mps: ArrayLike,
                     params: IDMParams) -> FloatArray:
    """IDM acceleration (m/s^2) for arrays of follower speed, bumper gap and leader speed."""
    v0 = params.desired_speed_mps
    a = params.max_accel_mps2
    approach = speed_mps - leader_speed_mps
    s_star = params.min_gap_m + np.maximum(
        0.0,
        speed_mps * params.time_gap_s
        + speed_mps * approach / (2.0 * np.sqrt(a * params.comfort_decel_mps2)),
    )
    gap = np.maximum(gap_m, MIN_GAP_EPS_M)
    return a * (1.0 - (speed_mps / v0) ** params.delta - (s_star / gap) ** 2)


def idm_equilibrium_gap(speed_mps: ArrayLike, params: IDMParams) -> FloatArray:
    """Bumper gap s_e(v) = (s0 + v T) / sqrt(1 - (v/v0)^delta) at which IDM holds speed v."""
    v = np.asarray(speed_mps, dtype=float)
    ratio = 1.0 - (v / params.desired_speed_mps) ** params.delta
    if np.any(ratio <= 0):
        raise ValueError(
            f"no IDM equilibrium at speed {v.max():.2f} m/s >= desired speed "
            f"{np.min(params.desired_speed_mps):.2f} m/s"
        )
    return (params.min_gap_m + v * params.time_gap_s) / np.sqrt(ratio)


def heterogeneous(params: IDMParams, shape: int | tuple[int, ...], rel_std: float = 0.1,
                  seed: int = 0) -> IDMParams:
    """Per-vehicle draws: each parameter times a lognormal factor (median 1, ~rel_std spread).

    delta is kept. The draw is seeded, so the same seed gives the same drivers.
    """
    rng = np.random.default_rng(seed)
    sigma = float(np.sqrt(np.log1p(rel_std**2)))
    values = {}
    for f in fields(IDMParams):
        base = np.asarray(getattr(params, f.name), dtype=float)
        if f.name == "delta" or rel_std == 0:
            values[f.name] = np.broadcast_to(base, shape).copy()
        else:
            values[f.name] = base * rng.lognormal(0.0, sigma, size=shape)
    return replace(params, **values)


def idm_params_by_vehicle(params: IDMParams, b: int, v: int, cols: slice) -> IDMParams:
    """Broadcast IDM parameters to (B, V) and take columns ``cols``.

    Array-valued parameters are per follower: shape (N,) or (B, N) with N = V - 1 followers
    (the leader column is filled with the first follower's value and never used).
    """
    out: dict[str, float | np.ndarray] = {}
    for name, value in params.__dict__.items():
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            out[name] = float(arr)
            continue
        if arr.shape[-1] != v - 1 or arr.ndim > 2 or (arr.ndim == 2 and arr.shape[0] not in (1, b)):
            raise ValueError(
                f"IDM parameter {name} has shape {arr.shape}: use a float, one value per "
                f"follower ({v - 1},) or per platoon and follower ({b}, {v - 1})"
            )
        arr = np.broadcast_to(arr, (b, v - 1))
        out[name] = np.concatenate([arr[:, :1], arr], axis=1)[:, cols]
    return IDMParams(**out)


def idm_acceleration_into(out: np.ndarray, tmp: np.ndarray, speed: np.ndarray, gap: np.ndarray,
                          dv: np.ndarray, p: IDMParams, scalar: bool) -> np.ndarray:
    """IDM acceleration for all followers into ``out`` (dv = v_pred - v), in place; ``tmp`` is
    scratch. ``scalar``: every parameter is a float (then no temporary array is made)."""
    if not scalar:
        out[:] = idm_acceleration(speed, gap, speed + dv, p)
        return out
    v0, T, s0 = float(p.desired_speed_mps), float(p.time_gap_s), float(p.min_gap_m)
    am, b, delta = float(p.max_accel_mps2), float(p.comfort_decel_mps2), float(p.delta)
    # s* = s0 + max(0, v (T + (v - v_pred) / (2 sqrt(a b))))
    np.multiply(dv, -0.5 / np.sqrt(am * b), out=tmp)
    tmp += T
    tmp *= speed
    np.maximum(tmp, 0.0, out=tmp)
    tmp += s0
    np.divide(tmp, np.maximum(gap, MIN_GAP_EPS_M, out=out), out=tmp)
    tmp *= tmp  # (s*/s)^2
    np.multiply(speed, 1.0 / v0, out=out)
    if delta == 4.0:
        out *= out
        out *= out
    else:
        np.power(out, delta, out=out)
    out += tmp
    np.subtract(1.0, out, out=out)
    out *= am
    return out


NAME = "idm"
equilibrium_gap = idm_equilibrium_gap
# the names `--idm` took before the HDV models: a preset alone, and two older spellings
BARE_PRESETS = (*IDM_PRESETS, "default", "seta-lane2")


def idm_acceleration_scalar(speed_mps: float, gap_m: float, leader_speed_mps: float,
                            p: IDMParams) -> float:
    return float(idm_acceleration(speed_mps, gap_m, leader_speed_mps, p))


class IDMStepper:
    def __init__(self, p: IDMParams, b: int, n: int, dt_s: float,
                 seed: int | tuple[int, ...] = 0):
        self.p = IDMParams(**per_follower(p, b, n))

    def __call__(self, speed: np.ndarray, gap: np.ndarray, dv: np.ndarray, accel: np.ndarray,
                 step: int) -> np.ndarray:
        v = speed[:, 1:]
        return np.asarray(idm_acceleration(v, gap[:, 1:], v + dv[:, 1:], self.p))


def idm_initial_gap_m(speed_mps: np.ndarray, params: IDMParams) -> tuple[np.ndarray, np.ndarray]:
    """IDM's equilibrium bumper gap s_e(v) = (s0 + v T) / sqrt(1 - (v/v0)^delta), and where it
    does not exist (v >= v0) the fallback s0 + v T; returns (gap, fallback mask)."""
    v = np.asarray(speed_mps, dtype=float)
    ratio = 1.0 - (v / params.desired_speed_mps) ** params.delta
    desired = params.min_gap_m + v * params.time_gap_s
    none = ratio <= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        gap = np.where(none, desired, desired / np.sqrt(np.where(none, 1.0, ratio)))
    return gap, np.broadcast_to(none, gap.shape)


def named_set(preset: str) -> IDMParams:
    """A named IDM set (physics.idm.idm_preset; its calibrated set is resources/
    idm_calibrated.json), as an HDVModelError when unknown or missing."""
    key = str(preset).strip().lower().replace("_", "-")
    if key not in BARE_PRESETS:
        raise HDVModelError(f"unknown idm preset {preset!r}: use {', '.join(IDM_PRESETS)}")
    try:
        return idm_preset(key)
    except FileNotFoundError as exc:
        raise HDVModelError(str(exc)) from None


# Fitted fields and their bounds (SI); delta is held at 4 as in Treiber 2000.
FIT_BOUNDS = {"desired_speed_mps": (10.0, 40.0), "time_gap_s": (0.3, 3.0),
              "min_gap_m": (0.5, 6.0), "max_accel_mps2": (0.2, 4.0),
              "comfort_decel_mps2": (0.3, 5.0)}
FIT_FIXED = {"delta": 4.0}

RECORD = HDVModel(
    NAME, IDMParams, IDMStepper, idm_equilibrium_gap,
    {"treiber2000": TREIBER2000, "seta-lane2-quickfit": SETA_LANE2_QUICKFIT},
    "Intelligent Driver Model (Treiber, Hennecke, Helbing 2000)",
    label="IDM", fit_bounds=FIT_BOUNDS, fit_fixed=FIT_FIXED,
    # IDM's global set stays the historic pooled fit (calibration.pooled_idm, idm_calibrated)
    refit_global=False,
    initial_gap=idm_initial_gap_m, equilibrium_label="IDM",
    fallback_gap_text="IDM's desired gap s0 + v T",
    named_set=named_set, preset_names=IDM_PRESETS, bare_presets=BARE_PRESETS,
    idm_kernel=True,
)
