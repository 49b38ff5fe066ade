"""The contract of control module M_k: what it observes, how its output becomes commands.

A frozen ``ModuleSpec`` holds k, the observation layout with its scales
(``ObservationLayout``), and the action law with its gains, the residual bound and the safety
cap (``ActionSpec``). It is written to and read from the model card (``to_card`` /
``from_card``; the card schema is module.card). Everything that observes or commands for a
module takes the spec: the training env (env.core), the evaluation controller
(controllers.rl), the ONNX export (commands.export), the reference module files
(baselines.write_linear_module) and the trainer's model card.

Observation layout (docs/modules.md), SI units divided by fixed scales, float32:

- variant 'paper' (4k numbers, paper eq. 5): for each CAV i = 1..k, head first,
  ``[v_i / 30, g_i / 30, dv_i / 5, dd_i / 10]`` (m/s, m, m/s, m);
- variant 'accels' (4k + 1 + k; older cards call it 'v2'): 'paper', then the module leader's
  current acceleration, then each CAV's previous (latest effective) acceleration, both divided
  by a_max = 3.9624 m/s^2;
- ``extra``: names of additional blocks appended after the variant's columns, in order
  (module.blocks: the extension point for e.g. a history of the leader's acceleration).

Action laws: ``direct`` (the policy output is the acceleration, Box[a_min, a_max]^k),
``direct-capped`` (the same, then capped by the braking-distance bound of module.cap when
``safety_guard``: no classical law inside) and ``residual-ctgff``
(a_i = k_s dd_i + k_v dv_i + k_a a_pred,i + clip(u_i, +-u_max), capped by the
braking-distance bound of module.cap when ``safety_guard``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mixedplatoon.arraytypes import ArrayLike
from mixedplatoon.module import ops
from mixedplatoon.module.blocks import get_block
from mixedplatoon.module.cap import capped_command
from mixedplatoon.module.card import check_action_fields, validate_card
from mixedplatoon.module.errors import (
    ACTION_VARIANTS,
    LEGACY_OBS_VARIANTS,
    MODULE_FORMAT,
    OBS_VARIANTS,
    ActionError,
    CardError,
    ModuleError,
    ObservationError,
)
from mixedplatoon.units import (
    ACCEL_MAX_MPS2,
    ACCEL_MIN_MPS2,
    MAX_MODULE_SIZE,
    OBS_GAP_SCALE_M,
    OBS_SPEED_SCALE_MPS,
)

__all__ = ["ACTION_VARIANTS", "MODULE_FORMAT", "OBS_VARIANTS", "ActionError", "ActionSpec",
           "CardError", "ModuleError", "ModuleSpec", "ObservationError", "ObservationLayout"]

PER_CAV_FIELDS = ("v", "g", "dv", "dd")  # column order inside each CAV's block of 4

SPEED_SCALE_MPS = OBS_SPEED_SCALE_MPS
GAP_SCALE_M = OBS_GAP_SCALE_M
DV_SCALE_MPS = 5.0
DD_SCALE_M = 10.0
ACCEL_SCALE_MPS2 = ACCEL_MAX_MPS2


@dataclass(frozen=True)
class ObservationLayout:
    """Columns of the policy input of M_k and their scales (module doc)."""

    variant: str = "paper"
    speed_scale_mps: float = SPEED_SCALE_MPS
    gap_scale_m: float = GAP_SCALE_M
    dv_scale_mps: float = DV_SCALE_MPS
    dd_scale_m: float = DD_SCALE_M
    accel_scale_mps2: float = ACCEL_SCALE_MPS2
    extra: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.variant in LEGACY_OBS_VARIANTS:
            object.__setattr__(self, "variant", LEGACY_OBS_VARIANTS[self.variant])
        if self.variant not in OBS_VARIANTS:
            raise ObservationError(f"unknown observation variant {self.variant!r}: use one of "
                                   f"{', '.join(OBS_VARIANTS)}")
        for name in ("speed_scale_mps", "gap_scale_m", "dv_scale_mps", "dd_scale_m",
                     "accel_scale_mps2"):
            x = getattr(self, name)
            if not (isinstance(x, (int, float)) and np.isfinite(x) and x > 0):
                raise ObservationError(f"observation scale {name} must be > 0, got {x!r}")
        if self.extra:
            for name in self.extra:
                get_block(name)

    @property
    def has_accels(self) -> bool:
        """Whether the layout holds the leader's and the CAVs' latest accelerations."""
        return self.variant == "accels"

    @property
    def scales(self) -> dict[str, float]:
        return {"v": self.speed_scale_mps, "g": self.gap_scale_m, "dv": self.dv_scale_mps,
                "dd": self.dd_scale_m, "a": self.accel_scale_mps2}

    def base_size(self, k: int) -> int:
        return 4 * k + (1 + k if self.has_accels else 0)

    def size(self, k: int) -> int:
        """Length of the observation vector of M_k."""
        n = self.base_size(k)
        if self.extra:
            n += sum(get_block(name).size(k) for name in self.extra)
        return n

    # -- the column map (the one place that knows where each quantity sits) ----------------------
    def column(self, quantity: str, i: int, k: int) -> int:
        """Column of ``quantity`` of CAV i (0-based, head first) in M_k's observation.

        quantity: 'v', 'g', 'dv', 'dd' (every layout) or 'a_pred' (layouts with accelerations:
        the latest acceleration of CAV i's predecessor; for CAV 0 the module leader's)."""
        if not 0 <= i < k:
            raise ObservationError(f"CAV index {i} outside 0..{k - 1}")
        if quantity in PER_CAV_FIELDS:
            return 4 * i + PER_CAV_FIELDS.index(quantity)
        if quantity == "a_pred" and self.has_accels:
            return 4 * k if i == 0 else 4 * k + i  # leader accel, then CAV i-1's
        raise ObservationError(f"layout {self.variant!r} has no column {quantity!r}")

    def scale_of(self, quantity: str) -> float:
        return self.scales["a" if quantity == "a_pred" else quantity]

    def to_card(self) -> dict:
        card = {"obs_variant": self.variant, "obs_scales": {
            "speed_scale_mps": self.speed_scale_mps, "gap_scale_m": self.gap_scale_m,
            "dv_scale_mps": self.dv_scale_mps, "dd_scale_m": self.dd_scale_m,
            "accel_scale_mps2": self.accel_scale_mps2}}
        if self.extra:
            card["obs_extra"] = list(self.extra)
        return card


@dataclass(frozen=True)
class ActionSpec:
    """Action law of M_k: variant, prior gains, residual bound and safety cap (module doc)."""

    variant: str = "direct"
    spacing_gain: float = 0.2  # k_s (1/s^2) on dd
    speed_gain: float = 0.6  # k_v (1/s) on dv
    feedforward_gain: float = 0.4  # k_a on the predecessor's latest acceleration
    residual_bound: float = 2.0  # u_max (m/s^2)
    safety_guard: bool = True  # cap the total by module.cap (braking-distance bound)
    guard_margin_m: float = 0.5  # its margin m (smallest worst-case bumper gap)

    def __post_init__(self) -> None:
        if self.variant not in ACTION_VARIANTS:
            raise ActionError(
                f"unknown action variant {self.variant!r}: use one of {', '.join(ACTION_VARIANTS)}"
            )
        for name in ("spacing_gain", "speed_gain", "feedforward_gain", "residual_bound",
                     "guard_margin_m"):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(x):
                raise ActionError(f"{name} must be a finite number, got {x!r}")
        if not self.residual_bound > 0:
            raise ActionError(f"residual_bound must be > 0, got {self.residual_bound}")
        if not self.guard_margin_m > 0:
            raise ActionError(f"guard_margin_m must be > 0, got {self.guard_margin_m}")
        if not isinstance(self.safety_guard, (bool, np.bool_)):
            raise ActionError(f"safety_guard must be true or false, got {self.safety_guard!r}")

    @property
    def residual(self) -> bool:
        """A classical prior inside the action (the policy output is a residual on it)."""
        return self.variant.startswith("residual")

    @property
    def uses_state(self) -> bool:
        """The command depends on the subsystem state (prior and/or cap), not only on u."""
        return self.variant != "direct"

    @property
    def capped(self) -> bool:
        """Whether commands go through the braking-distance cap."""
        return self.uses_state and bool(self.safety_guard)

    def bounds(self) -> tuple[float, float]:
        """Bounds of the policy output (the gymnasium action space), m/s^2."""
        if self.residual:
            return -self.residual_bound, self.residual_bound
        return ACCEL_MIN_MPS2, ACCEL_MAX_MPS2

    def to_card(self) -> dict:
        if not self.uses_state:
            return {"action_variant": self.variant}
        return {"action_variant": self.variant, "action_gains": {
            "spacing_gain": self.spacing_gain, "speed_gain": self.speed_gain,
            "feedforward_gain": self.feedforward_gain, "residual_bound": self.residual_bound,
            "safety_guard": self.safety_guard, "guard_margin_m": self.guard_margin_m}}

    @classmethod
    def from_card(cls, card: dict, where: str = "model card") -> ActionSpec:
        """The action law a model card records (its action fields validated: module.card)."""
        variant, gains = check_action_fields(card, where)
        try:
            return cls(variant=variant, **gains)
        except ModuleError as exc:
            from mixedplatoon.module.errors import ActionCardError

            raise ActionCardError(f"{where}: field 'action_gains': {exc}") from exc


@dataclass(frozen=True)
class ModuleSpec:
    """k, observation layout and action law of one control module M_k."""

    k: int
    observation: ObservationLayout = field(default_factory=ObservationLayout)
    action: ActionSpec = field(default_factory=ActionSpec)

    def __post_init__(self) -> None:
        if isinstance(self.k, bool) or not isinstance(self.k, (int, np.integer)) or \
                not 1 <= int(self.k) <= MAX_MODULE_SIZE:
            raise ModuleError(f"module size k must be an integer 1..{MAX_MODULE_SIZE}, "
                              f"got {self.k!r}")
        object.__setattr__(self, "k", int(self.k))

    @property
    def obs_dim(self) -> int:
        return self.observation.size(self.k)

    def with_action(self, **changes: Any) -> ModuleSpec:
        return replace(self, action=replace(self.action, **changes))

    def to_card(self) -> dict:
        """The contract fields of the model card (module.card validates them on load)."""
        return {"module_k": self.k, "obs_dim": self.obs_dim, "action_dim": self.k,
                **self.observation.to_card(), **self.action.to_card()}

    @classmethod
    def from_card(cls, card: dict, where: str = "model card") -> ModuleSpec:
        """The spec a model card records; the whole card is validated (module.card) and its
        obs_dim must be the layout's size."""
        validate_card(card, where)
        try:
            layout = ObservationLayout(card["obs_variant"], **(card.get("obs_scales") or {}),
                                       extra=tuple(card.get("obs_extra") or ()))
        except ModuleError as exc:
            raise CardError(f"{where}: field 'obs_variant'/'obs_extra': {exc}") from exc
        spec = cls(card["action_dim"], layout, ActionSpec.from_card(card, where))
        if card["obs_dim"] != spec.obs_dim:
            raise CardError(f"{where}: field 'obs_dim' = {card['obs_dim']}, but the "
                            f"{layout.variant!r} layout of M_{spec.k} has {spec.obs_dim} numbers")
        return spec

    # -- the three operations, on (B, k) arrays (env, batched evaluation) ------------------------
    def observe(self, speed: ArrayLike, gap: ArrayLike, dv: ArrayLike, dd: ArrayLike,
                leader_accel: ArrayLike | None = None,
                prev_action: ArrayLike | None = None) -> np.ndarray:
        return ops.observe(self, speed, gap, dv, dd, leader_accel, prev_action)

    def command(self, output: ArrayLike, dd: ArrayLike, dv: ArrayLike, pred_accel: ArrayLike,
                gap: ArrayLike | None = None, speed: ArrayLike | None = None,
                pred_speed: ArrayLike | None = None) -> np.ndarray:
        return ops.command(self.action, output, dd, dv, pred_accel, gap, speed, pred_speed)

    def cap(self, cmd: ArrayLike, gap: ArrayLike, speed: ArrayLike,
            pred_speed: ArrayLike) -> np.ndarray:
        return capped_command(cmd, gap, speed, pred_speed, self.action.guard_margin_m)
