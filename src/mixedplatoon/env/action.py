"""The action of control module M_k: how the policy output becomes k accelerations.

ONE function (``module_command``) maps a policy output to the commanded accelerations; the
training environment (env.core.ModuleCore) and the evaluation adapter (controllers.rl) both call
it, so training and evaluation apply the same law. Variants, selected by name:

``direct``          the policy output is the acceleration (paper eq. 6), Box[a_min, a_max]^k.
``direct-capped``   ``direct`` (no classical law), then capped by the braking-distance safety
                    bound of controllers.safety only (the ``scratch`` preset).
``residual-ctgff``  a_i = a_prior,i + u_i with the ctg-ff law on the modules' own spacing
                    policy (tau* = 1 s, l_i = 6.4008 m), computed from the same subsystem state:
                    a_prior,i = k_s dd_i + k_v dv_i + k_a a_pred,i, where a_pred,i is the latest
                    acceleration of CAV i's predecessor (for CAV 1 the module leader's current
                    one); u in Box[-u_max, u_max]^k is the policy output (the residual). The
                    total is capped by the braking-distance safety bound of
                    controllers.safety (option ``safety_guard``, on by default) and then
                    bounded by the simulator (physics.kinematics.bound_acceleration:
                    [a_min, a_max] and speed >= 0), as any command.

Gains default to the registry's ctg-ff (0.2 1/s^2, 0.6 1/s, 0.4) and u_max to 2 m/s^2; a model
card records the variant and its gains (``action_card``) and ``ActionSpec.from_card`` rebuilds
the same law from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixedplatoon.units import ACCEL_MAX_MPS2, ACCEL_MIN_MPS2

ACTION_VARIANTS = ("direct", "direct-capped", "residual-ctgff")


class ActionError(ValueError):
    """An unknown action variant or invalid gains."""


@dataclass(frozen=True)
class ActionSpec:
    variant: str = "direct"
    spacing_gain: float = 0.2  # k_s (1/s^2) on dd
    speed_gain: float = 0.6  # k_v (1/s) on dv
    feedforward_gain: float = 0.4  # k_a on the predecessor's latest acceleration
    residual_bound: float = 2.0  # u_max (m/s^2)
    safety_guard: bool = True  # cap the total by controllers.safety.safe_acceleration_bound
    guard_margin_m: float = 0.5  # its margin m (smallest worst-case bumper gap)

    def __post_init__(self):
        if self.variant not in ACTION_VARIANTS:
            raise ActionError(
                f"unknown action variant {self.variant!r}: use one of {', '.join(ACTION_VARIANTS)}"
            )
        if not self.residual_bound > 0:
            raise ActionError(f"residual_bound must be > 0, got {self.residual_bound}")

    @property
    def residual(self) -> bool:
        """A classical prior inside the action (the policy output is a residual on it)."""
        return self.variant.startswith("residual")

    @property
    def uses_state(self) -> bool:
        """The command depends on the subsystem state (prior or safety cap), not only u."""
        return self.variant != "direct"

    def bounds(self) -> tuple[float, float]:
        """Bounds of the policy output (the gymnasium action space), m/s^2."""
        if self.residual:
            return -self.residual_bound, self.residual_bound
        return ACCEL_MIN_MPS2, ACCEL_MAX_MPS2

    def to_card(self) -> dict:
        if self.variant == "direct":
            return {"action_variant": self.variant}
        if not self.residual:
            return {"action_variant": self.variant, "action_gains": {
                "safety_guard": self.safety_guard, "guard_margin_m": self.guard_margin_m}}
        return {"action_variant": self.variant, "action_gains": {
            "spacing_gain": self.spacing_gain, "speed_gain": self.speed_gain,
            "feedforward_gain": self.feedforward_gain, "residual_bound": self.residual_bound,
            "safety_guard": self.safety_guard, "guard_margin_m": self.guard_margin_m}}

    @classmethod
    def from_card(cls, card: dict) -> ActionSpec:
        """The action law a model card records (cards without one: 'direct')."""
        variant = card.get("action_variant", "direct")
        gains = card.get("action_gains") or {}
        try:
            return cls(variant=variant, **gains)
        except TypeError as exc:
            raise ActionError(f"bad action_gains {gains!r} in model card ({exc})") from exc


def ctgff_prior(dd, dv, pred_accel, spec: ActionSpec) -> np.ndarray:
    """a_prior = k_s dd + k_v dv + k_a a_pred, arrays (B, k), SI."""
    return (spec.spacing_gain * np.asarray(dd, dtype=float)
            + spec.speed_gain * np.asarray(dv, dtype=float)
            + spec.feedforward_gain * np.asarray(pred_accel, dtype=float))


def module_command(output, dd, dv, pred_accel, spec: ActionSpec, gap=None, speed=None,
                   pred_speed=None) -> np.ndarray:
    """Commanded accelerations (B, k) from the policy output (B, k) and the subsystem state.

    dd, dv: (B, k) of the k CAVs; pred_accel: (B, k) latest acceleration of each CAV's
    predecessor (column 0: the module leader's current acceleration). With the safety guard,
    gap, speed and pred_speed (B, k) give the braking-distance bound
    (controllers.safety.safe_acceleration_bound, predecessor and CAV braking at a_min, margin
    ``guard_margin_m``); the total is capped there (never below a_min).
    """
    u = np.asarray(output, dtype=float)
    if not spec.uses_state:
        return u
    lo, hi = spec.bounds()
    cmd = np.clip(u, lo, hi)
    if spec.residual:
        cmd = ctgff_prior(dd, dv, pred_accel, spec) + cmd
    if spec.safety_guard:
        if gap is None or speed is None or pred_speed is None:
            raise ActionError("the safety guard needs gap, speed and pred_speed")
        from mixedplatoon.controllers.safety import safe_acceleration_bound

        cap = safe_acceleration_bound(gap, speed, pred_speed, min_gap_m=spec.guard_margin_m)
        cmd = np.minimum(cmd, np.maximum(cap, ACCEL_MIN_MPS2))
    return cmd


def command_from_platoon(output, obs, subsystem, spec: ActionSpec) -> np.ndarray:
    """``module_command`` on a physics.rollout.Observation and a topology.Subsystem."""
    if not spec.uses_state:
        return np.asarray(output, dtype=float)
    cols = list(subsystem.cavs)
    preds = [subsystem.leader, *cols[:-1]]
    return module_command(output, obs.dd[:, cols], obs.dv[:, cols], obs.accel[:, preds], spec,
                          gap=obs.gap[:, cols], speed=obs.speed[:, cols],
                          pred_speed=obs.speed[:, preds])
