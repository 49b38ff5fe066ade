"""Evaluation indexes of a rollout (paper Sec. 4.2, docs/spec.md §8), per vehicle and per platoon.

Every index is computed over the *valid steps* of a platoon, t = 0 .. L-1 with
L = ``Rollout.valid_steps`` (the data end, or the first sample with a gap <= 0): the state at
sample t together with the acceleration ``accel[:, t]`` that acts from t to t+1. A platoon that
collides is flagged ``collided`` and its indexes stop before the collision. All arrays are
(B platoons, T samples, V vehicles), vehicle 0 the platoon leader; the computation is a few
masked whole-array operations, no loop over vehicles or platoons.

The cost indexes use the paper's units (docs/spec.md §2): spacing deviation and relative speed in
ft and ft/s, acceleration in ft/s^2, fuel in ml/s (VT-Micro). Everything else is SI.
See docs/metrics.md for the definitions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from mixedplatoon.fileio import json_safe
from mixedplatoon.fuel import vt_micro
from mixedplatoon.physics.equilibrium import predecessor_lengths_m, spacing_error_m
from mixedplatoon.physics.rollout import Rollout
from mixedplatoon.topology import decompose, vehicle_roles
from mixedplatoon.units import (
    COMFORT_WEIGHT,
    Q_SPACING,
    Q_SPEED,
    SAFE_TIME_GAP_S,
    m_to_ft,
)

MIN_SPEED_FOR_TIME_GAP_MPS = 0.1  # time gap g / v is only taken where v > 0.1 m/s
# An acceleration series whose RMS is below this counts as "no acceleration" in the 0/0 guard
# of the dampening ratio (float round-off of a steady platoon is ~1e-15 m/s^2).
ZERO_ACCEL_RMS_MPS2 = 1e-9

# The per-vehicle indexes averaged over a platoon's followers (and, later, over platoons),
# and those whose platoon value is the minimum over followers.
_MEAN_INDEXES = ("dampening_ratio", "control_efficiency_cost", "comfort_cost", "running_cost",
                 "fuel_ml_per_s", "mean_speed_mps")
MIN_COLUMNS = ("min_speed_mps", "min_gap_m", "min_time_gap_s")
# Per-vehicle record keys (the JSON contract of `mixedplatoon simulate`), in order.
VEHICLE_KEYS = ("index", "role", *_MEAN_INDEXES, *MIN_COLUMNS, "collisions")
EXTRA_VEHICLE_KEYS = ("share_time_gap_below_0_6",)
MEAN_COLUMNS = (*_MEAN_INDEXES, *EXTRA_VEHICLE_KEYS)


def reference_indices(topology: Sequence[int],
                      reference: str | Sequence[int] = "platoon") -> np.ndarray:
    """Reference vehicle of each vehicle's dampening ratio, an int array (V,).

    'platoon': vehicle 0 (the platoon leader) for every vehicle (the paper's cumulative ratio
    through the platoon). 'module': each CAV's subsystem leader (docs/spec.md §5 decomposition); the
    leader and the HDVs keep the platoon leader. Or an explicit sequence of V indices.
    """
    n_vehicles = len(topology) + 1
    if isinstance(reference, str):
        key = reference.strip().lower()
        ref = np.zeros(n_vehicles, dtype=np.int64)
        if key == "platoon":
            return ref
        if key == "module":
            for sub in decompose(topology):
                ref[list(sub.cavs)] = sub.leader
            return ref
        raise ValueError(f"unknown dampening reference {reference!r}: use 'platoon' or 'module'")
    ref = np.asarray(reference, dtype=np.int64)
    if ref.shape != (n_vehicles,) or np.any(ref < 0) or np.any(ref >= n_vehicles):
        raise ValueError(
            f"reference indices must be {n_vehicles} vehicle indices in 0..{n_vehicles - 1}, "
            f"got {list(ref.ravel())}"
        )
    return ref


def _masked_mean(x: np.ndarray, mask: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Mean over axis 1 of x (B, T, V) where mask (B, T, 1|V); NaN where count == 0."""
    total = np.where(mask, x, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _masked_min(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = np.where(mask, x, np.inf).min(axis=1)
    return np.where(np.isinf(out), np.nan, out)


def vehicle_metrics_arrays(
    rollout: Rollout, reference: str | Sequence[int] = "platoon"
) -> dict[str, np.ndarray]:
    """All per-vehicle indexes as arrays (B, V). See the module doc and docs/metrics.md."""
    x, v, a, g = rollout.position, rollout.speed, rollout.accel, rollout.gap
    b, horizon, n_vehicles = v.shape
    steps = np.asarray(rollout.valid_steps, dtype=np.int64)
    mask = (np.arange(horizon)[None, :] < steps[:, None])[:, :, None]  # (B, T, 1)
    count = steps[:, None].astype(float)  # (B, 1)

    # Dampening ratio ||a_i||_2 / ||a_ref||_2 over the valid steps (eq. 11), 0/0 -> 1.
    norm = np.sqrt(np.where(mask, a * a, 0.0).sum(axis=1))  # (B, V)
    norm = np.where(norm > ZERO_ACCEL_RMS_MPS2 * np.sqrt(count), norm, 0.0)
    ref = reference_indices(rollout.topology, reference)
    ref_norm = norm[:, ref]
    with np.errstate(invalid="ignore", divide="ignore"):
        damp = np.where(
            ref_norm > 0, norm / np.where(ref_norm > 0, ref_norm, 1.0),
            np.where(norm > 0, np.inf, 1.0),
        )
    damp = np.where(count > 0, damp, np.nan)

    # Control efficiency (eq. 8-9) in ft units; the leader has no predecessor (NaN).
    spacing = np.full_like(x, np.nan)
    spacing[:, :, 1:] = x[:, :, :-1] - x[:, :, 1:]
    # dd against the length-aware policy, as the CAVs see it (physics.equilibrium): the data
    # leader's length behind it, l_v behind simulated vehicles (exactly eq. 3 for l_v)
    pred_len = predecessor_lengths_m(np.asarray(rollout.leader_length_m, float),
                                     n_vehicles - 1)[:, None, :]
    dd_ft = m_to_ft(spacing_error_m(spacing, v, pred_len))
    dv_ft = np.full_like(v, np.nan)
    dv_ft[:, :, 1:] = m_to_ft(v[:, :, :-1] - v[:, :, 1:])
    control = _masked_mean(Q_SPACING * dd_ft**2 + Q_SPEED * dv_ft**2, mask, count)
    control[:, 0] = np.nan
    comfort = _masked_mean(COMFORT_WEIGHT * m_to_ft(a) ** 2, mask, count)
    fuel = _masked_mean(np.asarray(vt_micro(v, a)), mask, count)

    mean_speed = _masked_mean(v, mask, count)
    min_speed = _masked_min(v, mask)
    min_gap = _masked_min(g, mask)
    min_gap[:, 0] = np.nan
    moving = mask & (v > MIN_SPEED_FOR_TIME_GAP_MPS)
    with np.errstate(invalid="ignore", divide="ignore"):
        time_gap = np.where(moving, g / np.where(moving, v, 1.0), np.nan)
    min_time_gap = _masked_min(time_gap, moving)
    min_time_gap[:, 0] = np.nan
    below = np.where(moving, time_gap < SAFE_TIME_GAP_S, False).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(count > 0, below / np.maximum(count, 1), np.nan)
    share[:, 0] = np.nan

    # Collisions: vehicles whose gap is <= 0 at the platoon's first collision sample.
    cstep = np.asarray(rollout.collision_step, dtype=np.int64)
    at_hit = g[np.arange(b), np.clip(cstep, 0, horizon - 1), :]  # (B, V)
    collisions = ((cstep[:, None] >= 0) & (at_hit <= 0.0)).astype(np.int64)
    collisions[:, 0] = 0

    return {
        "dampening_ratio": damp,
        "control_efficiency_cost": control,
        "comfort_cost": comfort,
        "running_cost": control + comfort,
        "fuel_ml_per_s": fuel,
        "mean_speed_mps": mean_speed,
        "min_speed_mps": min_speed,
        "min_gap_m": min_gap,
        "min_time_gap_s": min_time_gap,
        "share_time_gap_below_0_6": share,
        "collisions": collisions,
        "reference_index": np.broadcast_to(ref, (b, n_vehicles)).copy(),
    }


@dataclass
class RunMetrics:
    """Indexes of one rollout: ``vehicles`` has one row per (platoon, vehicle); ``platoons``
    one row per platoon (aggregates over followers, leader values in ``leader_*`` columns)."""

    vehicles: pd.DataFrame
    platoons: pd.DataFrame
    reference: str

    def vehicle_records(self, platoon: int = 0) -> list[dict]:
        """Per-vehicle JSON records of one platoon (keys VEHICLE_KEYS + extras)."""
        rows = self.vehicles[self.vehicles["platoon"] == platoon]
        keys = VEHICLE_KEYS + EXTRA_VEHICLE_KEYS
        return [{k: json_safe(row[k]) for k in keys} for _, row in rows.iterrows()]

    def platoon_record(self, platoon: int = 0) -> dict:
        row = self.platoons.loc[self.platoons["platoon"] == platoon].iloc[0]
        return {k: json_safe(row[k]) for k in self.platoons.columns}

    def summary(self, include_collided: bool = False) -> dict:
        """Aggregate over platoons. Collided platoons are counted and listed, and by default left
        out of the means (``include_collided=True`` averages them in, and says so)."""
        return aggregate_platoons(self, include_collided=include_collided)


def evaluate(rollout: Rollout, reference: str | Sequence[int] = "platoon") -> RunMetrics:
    """Per-vehicle and per-platoon indexes of a rollout (docs/spec.md §8)."""
    arrays = vehicle_metrics_arrays(rollout, reference)
    b, _, n_vehicles = rollout.speed.shape
    ids = list(rollout.leader_ids) if rollout.leader_ids else [str(i) for i in range(b)]
    role = np.array(vehicle_roles(rollout.topology))
    steps = np.asarray(rollout.valid_steps, dtype=np.int64)
    collided = np.asarray(rollout.collision_step) >= 0
    columns = {
        "platoon": np.repeat(np.arange(b), n_vehicles),
        "leader_id": np.repeat(np.array(ids, dtype=object), n_vehicles),
        "index": np.tile(np.arange(n_vehicles), b),
        "role": np.tile(role, b),
    }
    for key, arr in arrays.items():
        columns[key] = arr.reshape(-1)
    columns["collided"] = np.repeat(collided, n_vehicles)
    columns["valid_steps"] = np.repeat(steps, n_vehicles)
    vehicles = pd.DataFrame(columns)

    followers = slice(1, None)
    is_cav = role[1:] == "cav"
    plat = {
        "platoon": np.arange(b),
        "leader_id": np.array(ids, dtype=object),
        "collided": collided,
        "collision_step": np.asarray(rollout.collision_step, dtype=np.int64),
        "valid_steps": steps,
        "n_followers": np.full(b, n_vehicles - 1),
        "n_cavs": np.full(b, int(is_cav.sum())),
    }
    with np.errstate(invalid="ignore"), _quiet_nan_warnings():
        for key in MEAN_COLUMNS:
            plat[key] = np.nanmean(arrays[key][:, followers], axis=1)
        for key in MIN_COLUMNS:
            plat[key] = np.nanmin(arrays[key][:, followers], axis=1)
        plat["collisions"] = arrays["collisions"].sum(axis=1)
        plat["last_dampening_ratio"] = arrays["dampening_ratio"][:, -1]
        for key in ("dampening_ratio", "running_cost", "fuel_ml_per_s", "mean_speed_mps"):
            cav = arrays[key][:, 1:][:, is_cav]
            hdv = arrays[key][:, 1:][:, ~is_cav]
            plat[f"cav_{key}"] = np.nanmean(cav, axis=1) if cav.shape[1] else np.full(b, np.nan)
            plat[f"hdv_{key}"] = np.nanmean(hdv, axis=1) if hdv.shape[1] else np.full(b, np.nan)
        for key in ("comfort_cost", "fuel_ml_per_s", "mean_speed_mps", "min_speed_mps"):
            plat[f"leader_{key}"] = arrays[key][:, 0]
    platoons = pd.DataFrame(plat)
    name = reference if isinstance(reference, str) else "custom"
    return RunMetrics(vehicles=vehicles, platoons=platoons, reference=name)


class _quiet_nan_warnings:
    """Silence 'mean of empty slice' for platoons whose indexes are all NaN (0 valid steps)."""

    def __enter__(self) -> None:
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc: Any) -> None:
        return self._ctx.__exit__(*exc)


def aggregate_platoons(metrics: RunMetrics, include_collided: bool = False) -> dict:
    """Means of the platoon aggregates over platoons, and per vehicle index (Fig. 15 style).

    Returns n_platoons, n_collided, collided (list of leader ids), averaged_over ('non-collided'
    or 'all'), n_averaged, means (dict), per_vehicle (dict column -> list over vehicle index).
    """
    plat = metrics.platoons
    collided = plat["collided"].to_numpy(bool)
    keep = np.ones(len(plat), bool) if include_collided else ~collided
    skip = ("platoon", "leader_id", "collided", "collision_step")
    numeric = [c for c in plat.columns if c not in skip]
    with _quiet_nan_warnings():
        means = {c: json_safe(np.nanmean(plat.loc[keep, c].to_numpy(float)))
                 if keep.any() else None for c in numeric}
        veh = metrics.vehicles[np.repeat(keep, len(metrics.vehicles) // max(len(plat), 1))]
        per_vehicle = {}
        for c in VEHICLE_KEYS[2:] + EXTRA_VEHICLE_KEYS:
            by_index = veh.groupby("index")[c].apply(lambda s: np.nanmean(s.to_numpy(float)))
            per_vehicle[c] = [json_safe(x) for x in by_index.to_numpy()]
    return {
        "n_platoons": int(len(plat)),
        "n_collided": int(collided.sum()),
        "collided": [str(x) for x in plat.loc[collided, "leader_id"]],
        "averaged_over": "all" if include_collided else "non-collided",
        "n_averaged": int(keep.sum()),
        "means": means,
        "per_vehicle": per_vehicle,
    }


def improvement_ratios(run: RunMetrics, reference: RunMetrics) -> dict:
    """Travel and energy efficiency of ``run`` against ``reference`` (same leaders, Sec. 4.3).

    Per platoon p, over the followers' platoon means: travel efficiency = 100 (vbar - vbar_ref) /
    vbar_ref (% increase of mean speed), energy efficiency = 100 (e_ref - e) / e_ref (% decrease
    of mean fuel). Averaged over platoons where neither run collided; the others are listed.
    """
    a, r = run.platoons, reference.platoons
    if len(a) != len(r):
        raise ValueError(f"runs have {len(a)} and {len(r)} platoons: compare the same leaders")
    if list(a["leader_id"]) != list(r["leader_id"]):
        raise ValueError("runs were made behind different leaders; compare the same leader ids")
    v, v_ref = a["mean_speed_mps"].to_numpy(float), r["mean_speed_mps"].to_numpy(float)
    e, e_ref = a["fuel_ml_per_s"].to_numpy(float), r["fuel_ml_per_s"].to_numpy(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        travel = 100.0 * (v - v_ref) / v_ref
        energy = 100.0 * (e_ref - e) / e_ref
    bad = a["collided"].to_numpy(bool) | r["collided"].to_numpy(bool)
    keep = ~bad
    return {
        "travel_efficiency_pct": [json_safe(x) for x in travel],
        "energy_efficiency_pct": [json_safe(x) for x in energy],
        "mean_travel_efficiency_pct": json_safe(travel[keep].mean()) if keep.any() else None,
        "mean_energy_efficiency_pct": json_safe(energy[keep].mean()) if keep.any() else None,
        "n_compared": int(keep.sum()),
        "excluded_collided": [str(x) for x in a.loc[bad, "leader_id"]],
    }


def reduction_pct(value: float | None, reference: float | None) -> float | None:
    """100 (reference - value) / reference: % reduction of a cost against a reference (None
    where either is missing or not finite, or the reference is 0)."""
    if value is None or reference is None:
        return None
    value, reference = float(value), float(reference)
    if not (math.isfinite(value) and math.isfinite(reference)) or reference == 0:
        return None
    return 100.0 * (reference - value) / reference
