"""Reward of control module M_k (paper eq. 8-19, docs/spec.md §6) as pure batched functions.

All inputs are SI arrays of shape (B, k) (B sub-environments, k CAVs); the running cost is
evaluated in feet units (ft, ft/s, ft/s^2) via ``units.m_to_ft`` and fuel in ml/s, exactly as
the paper defines it (docs/spec.md §2). Variants are selected by name:

``paper``  r_o = exp(-(C l + F e(v, a)))                    (eq. 17, as written)
``v2``     r_o = exp(-(C l + F (e(v, a) - e(v, 0))))         (excess fuel over cruising)
``v3``     the project default: v2's r_o, plus terms that do not saturate and grade what the
           evaluation indexes (docs/spec.md §8) measure, and a smooth time-gap barrier:
           r = r_o - w_l l - w_a a^2 - w_e F (e(v, a) - e(v, 0))
               - w_b max(0, (g_b - g/v) / (g_b - g_t))^2  (v > 0)   + S, G, D as in the paper
           with l the same ft-unit running cost (incl. comfort), a in m/s^2 (dampening: the
           module leader's a_0 is not controllable, so penalising a_i^2 every step is the
           per-step form of the dampening ratio ||a_i|| / ||a_0||), e in ml/s, and defaults
           w_l = 0.05, w_a = 0.5, w_e = 0.05, g_b = 0.8 s, w_b = 1.

``RewardConfig.exponent_scale`` s (default 1 = the paper) divides the exponent of either:
r_o = exp(-(C l + F e) / s), a flatter reward that still grades spacing errors of metres.

Both add the penalties of eq. 18-19: S at the end of every n_d-step window in which the CAV's
cumulative dampening ratio against the module leader exceeded 1 (0/0 guarded), G when the time
gap g / v < g_t (only for v > 0), D when v > v_f.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mixedplatoon import units
from mixedplatoon.fuel import excess_fuel, vt_micro

REWARD_VARIANTS = ("paper", "v2", "v3")
STABILITY_CHECKS = ("window", "trailing")


class RewardError(ValueError):
    """An unknown reward variant or an invalid reward setting."""


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the module reward (paper Table 2 by default; F = 0 gives models M_k^0).

    stability_check: 'window' = the paper's rule (checked every n_d steps over the window just
    ended); 'trailing' = an option that checks every step over the trailing n_d steps.
    """

    variant: str = "paper"
    energy_weight: float = units.ENERGY_WEIGHT_F  # F
    cost_weight: float = units.COST_WEIGHT_C  # C
    q_spacing: float = units.Q_SPACING
    q_speed: float = units.Q_SPEED
    comfort_weight: float = units.COMFORT_WEIGHT  # M
    string_penalty: float = units.STRING_PENALTY_S  # S
    time_gap_penalty: float = units.TIME_GAP_PENALTY_G  # G
    speed_penalty: float = units.SPEED_PENALTY_D  # D
    window_steps: int = units.STABILITY_WINDOW_STEPS  # n_d
    safe_time_gap_s: float = units.SAFE_TIME_GAP_S  # g_t
    speed_limit_mps: float = units.FREE_FLOW_SPEED_MPS  # v_f
    stability_check: str = "window"
    exponent_scale: float = 1.0  # r_o = exp(-(C l + F e) / scale); 1 = the paper
    # variant 'v3' only (ignored by 'paper' and 'v2'):
    linear_cost_weight: float = 0.05  # w_l on l (ft units)
    accel_weight: float = 0.5  # w_a on a^2 (m/s^2)^2
    linear_fuel_weight: float = 0.05  # w_e on F x excess fuel (ml/s)
    barrier_time_gap_s: float = 0.8  # g_b
    barrier_weight: float = 1.0  # w_b

    def __post_init__(self) -> None:
        if self.variant not in REWARD_VARIANTS:
            raise RewardError(
                f"unknown reward variant {self.variant!r}: use one of {', '.join(REWARD_VARIANTS)}"
            )
        if self.stability_check not in STABILITY_CHECKS:
            raise RewardError(
                f"unknown stability_check {self.stability_check!r}: use "
                f"{' or '.join(STABILITY_CHECKS)}"
            )
        if self.window_steps < 1:
            raise RewardError(f"window_steps (n_d) must be >= 1, got {self.window_steps}")
        if not self.exponent_scale > 0:
            raise RewardError(f"exponent_scale must be > 0, got {self.exponent_scale}")
        if not self.barrier_time_gap_s > self.safe_time_gap_s:
            raise RewardError(f"barrier_time_gap_s ({self.barrier_time_gap_s}) must exceed "
                              f"safe_time_gap_s ({self.safe_time_gap_s})")
        if self.energy_weight < 0 or self.cost_weight < 0:
            raise RewardError(
                f"energy weight F ({self.energy_weight}) and cost weight C ({self.cost_weight}) "
                "must be >= 0"
            )


def running_cost_ft(dd_m: np.ndarray, dv_mps: np.ndarray, accel_mps2: np.ndarray,
                    q_spacing: float = units.Q_SPACING, q_speed: float = units.Q_SPEED,
                    comfort_weight: float = units.COMFORT_WEIGHT) -> np.ndarray:
    """l = q1 dd^2 + q2 dv^2 + M a^2 on feet units (eq. 8-10); SI in, ft-based cost out."""
    dd = units.m_to_ft(dd_m)
    dv = units.m_to_ft(dv_mps)
    a = units.m_to_ft(accel_mps2)
    return q_spacing * dd * dd + q_speed * dv * dv + comfort_weight * a * a


def energy_term(speed_mps: np.ndarray, accel_mps2: np.ndarray, variant: str = "paper") -> Any:
    """The fuel term of r_o in ml/s: e(v, a) ('paper') or e(v, a) - e(v, 0) ('v2')."""
    if variant == "paper":
        return vt_micro(speed_mps, accel_mps2)
    if variant in ("v2", "v3"):
        return excess_fuel(speed_mps, accel_mps2)
    raise RewardError(
        f"unknown reward variant {variant!r}: use one of {', '.join(REWARD_VARIANTS)}"
    )


def original_reward(dd_m: np.ndarray, dv_mps: np.ndarray, speed_mps: np.ndarray,
                    accel_mps2: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    """r_o = exp(-(C l + F e)) per CAV (eq. 17, or the variant's fuel term)."""
    return _original_reward(_cost_term(dd_m, dv_mps, accel_mps2, cfg),
                            _fuel_term(speed_mps, accel_mps2, cfg), cfg)


def _cost_term(dd_m: np.ndarray, dv_mps: np.ndarray, accel_mps2: np.ndarray,
               cfg: RewardConfig) -> np.ndarray:
    return running_cost_ft(dd_m, dv_mps, accel_mps2, cfg.q_spacing, cfg.q_speed,
                           cfg.comfort_weight)


def _fuel_term(speed_mps: np.ndarray, accel_mps2: np.ndarray, cfg: RewardConfig) -> Any:
    return energy_term(speed_mps, accel_mps2, cfg.variant) if cfg.energy_weight else 0.0


def _original_reward(cost: np.ndarray, fuel: Any, cfg: RewardConfig) -> np.ndarray:
    return np.exp(-(cfg.cost_weight * cost + cfg.energy_weight * fuel) / cfg.exponent_scale)


def dampening_ratio(sq_sum_cav: np.ndarray, sq_sum_leader: np.ndarray) -> tuple[np.ndarray,
                    np.ndarray]:
    """||a_i||_2 / ||a_0||_2 from window sums of squares (eq. 11), 0/0 guarded.

    Returns (ratio, checkable): ratio is 1 where both sums are 0 (and checkable False there, the
    check is skipped); inf where only the leader's is 0.
    """
    cav = np.asarray(sq_sum_cav, dtype=float)
    lead = np.broadcast_to(np.asarray(sq_sum_leader, dtype=float), cav.shape)
    both_zero = (cav == 0.0) & (lead == 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.sqrt(cav) / np.sqrt(lead)
    ratio = np.where(both_zero, 1.0, ratio)
    return ratio, ~both_zero


def stability_penalty(sq_sum_cav: np.ndarray, sq_sum_leader: np.ndarray, check_now: np.ndarray,
                      cfg: RewardConfig) -> np.ndarray:
    """S where the window's dampening ratio > 1 and a check is due (``check_now`` (B,) or (B,k))."""
    ratio, checkable = dampening_ratio(sq_sum_cav, sq_sum_leader)
    due = np.asarray(check_now, dtype=bool)
    if due.ndim == 1 and ratio.ndim == 2:
        due = due[:, None]
    fire = due & checkable & (ratio > 1.0)
    return np.where(fire, cfg.string_penalty, 0.0)


def safety_penalties(gap_m: np.ndarray, speed_mps: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    """G where v > 0 and g / v < g_t (eq. 19-b), plus D where v > v_f (eq. 19-c)."""
    gap = np.asarray(gap_m, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    moving = v > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        short = moving & (gap < cfg.safe_time_gap_s * v)  # g / v < g_t without dividing
    pen = np.where(short, cfg.time_gap_penalty, 0.0)
    return pen + np.where(v > cfg.speed_limit_mps, cfg.speed_penalty, 0.0)


def module_reward(dd_m: np.ndarray, dv_mps: np.ndarray, gap_m: np.ndarray,
                  speed_next_mps: np.ndarray, speed_mps: np.ndarray, accel_mps2: np.ndarray,
                  sq_sum_cav: np.ndarray,
                  sq_sum_leader: np.ndarray, check_now: np.ndarray,
                  cfg: RewardConfig) -> np.ndarray:
    """Per-CAV reward r = r_o + r_p (eq. 16), arrays (B, k); sum over axis 1 for eq. 15.

    Timing (one transition t -> t+1 under the effective acceleration a_t): fuel and comfort use
    (v_t, a_t); dd, dv, the time gap and the speed limit use the state reached at t+1; the
    stability sums include step t.
    """
    # the running cost and the fuel term are computed once and shared by r_o and v3's terms
    cost = _cost_term(dd_m, dv_mps, accel_mps2, cfg)
    fuel = _fuel_term(speed_mps, accel_mps2, cfg)
    r_o = _original_reward(cost, fuel, cfg)
    r_p = safety_penalties(gap_m, speed_next_mps, cfg) + stability_penalty(
        sq_sum_cav, sq_sum_leader, check_now, cfg
    )
    if cfg.variant == "v3":
        r_p = r_p + v3_terms(cost, fuel, gap_m, speed_next_mps, accel_mps2, cfg)
    return r_o + r_p


def v3_terms(cost: np.ndarray, fuel: Any, gap_m: np.ndarray, speed_next_mps: np.ndarray,
             accel_mps2: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    """The extra, non-saturating terms of variant 'v3' (see the module docstring), from the
    running cost (ft units) and the fuel term of the same step."""
    a = np.asarray(accel_mps2, dtype=float)
    out = -cfg.linear_cost_weight * cost - cfg.accel_weight * a * a
    if cfg.energy_weight:
        out = out - cfg.linear_fuel_weight * cfg.energy_weight * fuel
    v = np.asarray(speed_next_mps, dtype=float)
    gap = np.asarray(gap_m, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = np.where(v > 0.0, gap / np.where(v > 0.0, v, 1.0), np.inf)
    depth = np.clip((cfg.barrier_time_gap_s - tg)
                    / (cfg.barrier_time_gap_s - cfg.safe_time_gap_s), 0.0, None)
    return out - cfg.barrier_weight * depth * depth
