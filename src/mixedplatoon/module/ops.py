"""observe / command of a ModuleSpec on (B, k) numpy arrays (the env and batched evaluation).

The compiled per-platoon decision (module.decision) performs the same operations in the same
order, so both give bit-identical numbers (tests/test_module.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mixedplatoon.arraytypes import ArrayLike
from mixedplatoon.module.blocks import get_block
from mixedplatoon.module.cap import capped_command, residual_command
from mixedplatoon.module.errors import ActionError, ObservationError

# ``spec`` below is a module.spec.ModuleSpec and ``law`` its ActionSpec (not imported here:
# module.spec builds on this file).


def _state(speed: ArrayLike, gap: ArrayLike, dv: ArrayLike, dd: ArrayLike
           ) -> tuple[np.ndarray, list[np.ndarray]]:
    speed = np.asarray(speed, dtype=float)
    if speed.ndim != 2:
        raise ObservationError(f"state arrays must be (B, k), got speed of shape {speed.shape}")
    b, k = speed.shape
    parts = [np.asarray(x, dtype=float) for x in (gap, dv, dd)]
    for name, arr in zip(("gap", "dv", "dd"), parts, strict=True):
        if arr.shape != (b, k):
            raise ObservationError(f"{name} has shape {arr.shape}, expected {(b, k)}")
    return speed, parts


def observe_base(spec: Any, speed: ArrayLike, gap: ArrayLike, dv: ArrayLike, dd: ArrayLike,
                 leader_accel: ArrayLike | None = None,
                 prev_action: ArrayLike | None = None) -> np.ndarray:
    """The layout variant's columns (B, base_size) float32, SI inputs (B, k)."""
    lay = spec.observation
    speed_a, (gap, dv, dd) = _state(speed, gap, dv, dd)
    b, k = speed_a.shape
    if k != spec.k:
        raise ObservationError(f"state of {k} CAVs for module M_{spec.k}")
    per_cav = np.stack(
        [speed_a / lay.speed_scale_mps, gap / lay.gap_scale_m, dv / lay.dv_scale_mps,
         dd / lay.dd_scale_m], axis=2
    ).reshape(b, 4 * k)
    if not lay.has_accels:
        return per_cav.astype(np.float32)
    if leader_accel is None or prev_action is None:
        raise ObservationError(
            f"variant {lay.variant!r} needs leader_accel (B,) and prev_action (B, k)")
    lead = np.asarray(leader_accel, dtype=float).reshape(b, 1) / lay.accel_scale_mps2
    prev = np.asarray(prev_action, dtype=float)
    if prev.shape != (b, k):
        raise ObservationError(f"prev_action has shape {prev.shape}, expected {(b, k)}")
    return np.concatenate([per_cav, lead, prev / lay.accel_scale_mps2],
                          axis=1).astype(np.float32)


def observe(spec: Any, speed: ArrayLike, gap: ArrayLike, dv: ArrayLike, dd: ArrayLike,
            leader_accel: ArrayLike | None = None,
            prev_action: ArrayLike | None = None) -> np.ndarray:
    """Policy input (B, obs_dim) float32 of a layout without stateful extra blocks."""
    if spec.observation.extra:
        raise ObservationError("a layout with extra blocks is observed through "
                               "module.ops.ObservationBuilder (its blocks keep state)")
    return observe_base(spec, speed, gap, dv, dd, leader_accel, prev_action)


class ObservationBuilder:
    """Observation of B rows with the layout's extra blocks (their state lives here)."""

    def __init__(self, spec: Any, n_rows: int):
        self.spec = spec
        self.blocks = [get_block(name) for name in spec.observation.extra]
        self.states = [blk.start(int(n_rows), spec.k) for blk in self.blocks]

    def get_state(self) -> dict[str, np.ndarray]:
        """The blocks' per-row state (``<block index>.<name>``) of blocks that keep one."""
        return {f"{i}.{name}": arr for i, st in enumerate(self.states)
                if hasattr(st, "get_state") for name, arr in st.get_state().items()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        for i, st in enumerate(self.states):
            if hasattr(st, "set_state"):
                st.set_state({key.split(".", 1)[1]: arr for key, arr in state.items()
                              if key.split(".", 1)[0] == str(i)})

    def reset_rows(self, mask: np.ndarray) -> None:
        for blk, st in zip(self.blocks, self.states, strict=True):
            blk.reset_rows(st, mask)

    def __call__(self, speed: ArrayLike, gap: ArrayLike, dv: ArrayLike, dd: ArrayLike,
                 leader_accel: ArrayLike | None = None, prev_action: ArrayLike | None = None,
                 step: ArrayLike | None = None, v2x_ahead: Any = None) -> np.ndarray:
        """``v2x_ahead``: the (speed, latest accel, spacing) arrays (B,) of the connected
        vehicle ahead of the subsystem leader (module.v2x.ahead_inputs), for its block."""
        base = observe_base(self.spec, speed, gap, dv, dd, leader_accel, prev_action)
        if not self.blocks:
            return base
        q = {"speed": np.asarray(speed, float), "gap": np.asarray(gap, float),
             "dv": np.asarray(dv, float), "dd": np.asarray(dd, float),
             "leader_accel": None if leader_accel is None else np.asarray(leader_accel, float),
             "prev_accel": None if prev_action is None else np.asarray(prev_action, float),
             "step": step, "v2x_ahead": v2x_ahead}
        parts = [base]
        for blk, st in zip(self.blocks, self.states, strict=True):
            out = np.zeros((base.shape[0], blk.size(self.spec.k)), np.float32)
            blk.fill(st, out, q)
            parts.append(out)
        return np.concatenate(parts, axis=1)


def ctgff_prior(dd: ArrayLike, dv: ArrayLike, pred_accel: ArrayLike, law: Any) -> np.ndarray:
    """a_prior = k_s dd + k_v dv + k_a a_pred, arrays (B, k), SI."""
    return (law.spacing_gain * np.asarray(dd, dtype=float)
            + law.speed_gain * np.asarray(dv, dtype=float)
            + law.feedforward_gain * np.asarray(pred_accel, dtype=float))


def command(law: Any, output: ArrayLike, dd: ArrayLike, dv: ArrayLike, pred_accel: ArrayLike,
            gap: ArrayLike | None = None, speed: ArrayLike | None = None,
            pred_speed: ArrayLike | None = None) -> np.ndarray:
    """Commanded accelerations (B, k) from the policy output (B, k) and the subsystem state.

    dd, dv: (B, k) of the k CAVs; pred_accel: (B, k) latest acceleration of each CAV's
    predecessor (column 0: the module leader's current one). With the safety cap, gap, speed
    and pred_speed (B, k) give the braking-distance bound (module.cap, margin
    ``guard_margin_m``); the total is capped there (never below a_min).
    """
    u = np.asarray(output, dtype=float)
    if not law.uses_state:
        return u
    lo, hi = law.bounds()
    if law.residual:
        cmd = residual_command(u, np.asarray(dd, dtype=float), np.asarray(dv, dtype=float),
                               np.asarray(pred_accel, dtype=float), law.spacing_gain,
                               law.speed_gain, law.feedforward_gain, lo, hi)
    else:  # direct-capped: the policy's own acceleration, only capped below
        cmd = np.clip(u, lo, hi)
    if law.safety_guard:
        if gap is None or speed is None or pred_speed is None:
            raise ActionError("the safety guard needs gap, speed and pred_speed")
        cmd = capped_command(cmd, np.asarray(gap, dtype=float), np.asarray(speed, dtype=float),
                             np.asarray(pred_speed, dtype=float), law.guard_margin_m)
    return cmd
