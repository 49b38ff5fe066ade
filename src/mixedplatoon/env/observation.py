"""The policy input of control module M_k: one pure function, shared by training and evaluation.

``module_observation`` maps the state of a subsystem's k CAVs to a float32 vector per platoon.
Layout (variant 'paper', 4k numbers, eq. 5): for each CAV i = 1..k, head first,
``[v_i / 30, g_i / 30, dv_i / 5, dd_i / 10]`` (SI: m/s, m, m/s, m).
Variant 'v2' appends the module leader's current acceleration and the previous action of each
CAV (its latest effective acceleration), both divided by a_max = 3.9624 m/s^2: 4k + 1 + k
numbers. The fixed scales (OBS_SCALES) bring typical values to O(1); any running normalisation
a trainer adds on top (VecNormalize) is exported with the policy (train.export).
"""

from __future__ import annotations

import numpy as np

from mixedplatoon.units import ACCEL_MAX_MPS2

OBS_VARIANTS = ("paper", "v2")
SPEED_SCALE_MPS = 30.0
GAP_SCALE_M = 30.0
DV_SCALE_MPS = 5.0
DD_SCALE_M = 10.0
ACCEL_SCALE_MPS2 = ACCEL_MAX_MPS2
OBS_SCALES = {"v": SPEED_SCALE_MPS, "g": GAP_SCALE_M, "dv": DV_SCALE_MPS, "dd": DD_SCALE_M,
              "a": ACCEL_SCALE_MPS2}


class ObservationError(ValueError):
    """An unknown observation variant or inconsistent state arrays."""


def observation_size(k: int, variant: str = "paper") -> int:
    """Length of the observation vector of M_k under ``variant``."""
    check_variant(variant)
    return 4 * k + (1 + k if variant == "v2" else 0)


def check_variant(variant: str) -> str:
    if variant not in OBS_VARIANTS:
        raise ObservationError(
            f"unknown observation variant {variant!r}: use one of {', '.join(OBS_VARIANTS)}"
        )
    return variant


def module_observation(speed, gap, dv, dd, leader_accel=None, prev_action=None,
                       variant: str = "paper") -> np.ndarray:
    """Policy input (B, obs_size) float32 from the k CAVs' state arrays (B, k), SI units.

    leader_accel: (B,) the module leader's current acceleration; prev_action: (B, k) each CAV's
    previous (effective) acceleration. Both are required by variant 'v2' and ignored by 'paper'.
    """
    check_variant(variant)
    speed = np.asarray(speed, dtype=float)
    if speed.ndim != 2:
        raise ObservationError(f"state arrays must be (B, k), got speed of shape {speed.shape}")
    b, k = speed.shape
    parts = [np.asarray(x, dtype=float) for x in (gap, dv, dd)]
    for name, arr in zip(("gap", "dv", "dd"), parts, strict=True):
        if arr.shape != (b, k):
            raise ObservationError(f"{name} has shape {arr.shape}, expected {(b, k)}")
    per_cav = np.stack(
        [speed / SPEED_SCALE_MPS, parts[0] / GAP_SCALE_M, parts[1] / DV_SCALE_MPS,
         parts[2] / DD_SCALE_M], axis=2
    ).reshape(b, 4 * k)
    if variant == "paper":
        return per_cav.astype(np.float32)
    if leader_accel is None or prev_action is None:
        raise ObservationError("variant 'v2' needs leader_accel (B,) and prev_action (B, k)")
    lead = np.asarray(leader_accel, dtype=float).reshape(b, 1) / ACCEL_SCALE_MPS2
    prev = np.asarray(prev_action, dtype=float)
    if prev.shape != (b, k):
        raise ObservationError(f"prev_action has shape {prev.shape}, expected {(b, k)}")
    return np.concatenate([per_cav, lead, prev / ACCEL_SCALE_MPS2], axis=1).astype(np.float32)


def observation_from_platoon(obs, subsystem, variant: str = "paper", prev_action=None):
    """The same input from a physics.rollout.Observation and a topology.Subsystem.

    Columns ``subsystem.cavs`` give the CAV states, column ``subsystem.leader`` the leader's
    current acceleration (``obs.accel``: the data's for the platoon leader, the latest effective
    one for a simulated vehicle). ``prev_action`` defaults to the CAVs' latest effective
    accelerations ``obs.accel[:, cavs]``, which is what the training environment feeds.
    """
    cols = list(subsystem.cavs)
    if prev_action is None:
        prev_action = obs.accel[:, cols]
    return module_observation(
        obs.speed[:, cols], obs.gap[:, cols], obs.dv[:, cols], obs.dd[:, cols],
        leader_accel=obs.accel[:, subsystem.leader], prev_action=prev_action, variant=variant,
    )
