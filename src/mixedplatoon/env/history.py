"""Anticipation inputs of a module: the module leader's recent past (issue 11 item 4).

``HistorySpec(horizon_s=H, sample_s=s)`` appends to the module's observation the module
leader's speed and acceleration at ``s, 2 s, ..., H`` seconds before the current step (n = H / s
samples each, oldest first, scaled like the rest of the observation: speed / 30 m/s,
acceleration / a_max), so a policy can predict the leader from what it has already seen. Only
the past enters: the sample at lag j s is the value observed j s ago; before the first step of
an episode (or of a platoon run) the first observed value is held (nothing earlier is known).

``LeaderHistory`` is the batched ring buffer (B rows, one per subsystem) used by both the
training core (env.core.ModuleCore) and the platoon adapter (controllers.rl), so training and
evaluation build the same observation: ``reset(rows, v, a)`` at the first observation,
``push(v, a)`` after every transition, ``block()`` the (B, 2 n) observation block.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixedplatoon.units import ACCEL_MAX_MPS2, DT_S

SPEED_SCALE_MPS = 30.0  # as env.observation's v / 30


class HistoryError(ValueError):
    """A history setting that cannot be used (names the setting, value and unit)."""


@dataclass(frozen=True)
class HistorySpec:
    horizon_s: float = 5.0  # H: how far back (s)
    sample_s: float = 0.5  # spacing of the samples (s), a whole number of steps

    def __post_init__(self):
        h, s = float(self.horizon_s), float(self.sample_s)
        if not np.isfinite(h) or h <= 0:
            raise HistoryError(f"history length H must be > 0 s, got {self.horizon_s} s")
        if not np.isfinite(s) or s <= 0:
            raise HistoryError(f"history sample spacing must be > 0 s, got {self.sample_s} s")
        if abs(s / DT_S - round(s / DT_S)) > 1e-9 or round(s / DT_S) < 1:
            raise HistoryError(f"history sample spacing {s} s is not a whole number of "
                               f"{DT_S} s steps")
        if abs(h / s - round(h / s)) > 1e-9:
            raise HistoryError(f"history length {h} s is not a multiple of the sample spacing "
                               f"{s} s")

    @property
    def stride(self) -> int:
        return int(round(self.sample_s / DT_S))

    @property
    def n_samples(self) -> int:
        return int(round(self.horizon_s / self.sample_s))

    @property
    def size(self) -> int:
        """Observation numbers added: n speeds + n accelerations."""
        return 2 * self.n_samples

    def to_card(self) -> dict:
        return {"horizon_s": float(self.horizon_s), "sample_s": float(self.sample_s)}

    @classmethod
    def from_card(cls, card: dict | None) -> HistorySpec | None:
        """The history a model card records (``card['history']``), or None."""
        if not card:
            return None
        try:
            return cls(float(card["horizon_s"]), float(card["sample_s"]))
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, HistoryError):
                raise
            raise HistoryError(f"bad history {card!r} in model card ({exc})") from exc


class LeaderHistory:
    """Ring buffer of the module leader's speed (m/s) and acceleration (m/s^2), B rows."""

    def __init__(self, spec: HistorySpec, num_envs: int):
        self.spec = spec
        n = spec.n_samples * spec.stride + 1  # newest value + the whole horizon
        self.speed = np.zeros((int(num_envs), n))
        self.accel = np.zeros((int(num_envs), n))
        self.head = 0  # column of the newest value
        # lag j * stride behind the newest, oldest first
        self.lags = spec.stride * np.arange(spec.n_samples, 0, -1)

    def reset(self, rows, speed, accel) -> None:
        """Rows start over: the whole past is the current value (nothing earlier is known)."""
        rows = np.asarray(rows)
        self.speed[rows] = np.asarray(speed, dtype=float).reshape(-1, 1)
        self.accel[rows] = np.asarray(accel, dtype=float).reshape(-1, 1)

    def push(self, speed, accel) -> None:
        """The values observed after one more transition (every row)."""
        self.head = (self.head + 1) % self.speed.shape[1]
        self.speed[:, self.head] = speed
        self.accel[:, self.head] = accel

    def block(self) -> np.ndarray:
        """(B, 2 n): speeds / 30 then accelerations / a_max, at lags H ... s (oldest first)."""
        cols = (self.head - self.lags) % self.speed.shape[1]
        return np.concatenate([self.speed[:, cols] / SPEED_SCALE_MPS,
                               self.accel[:, cols] / ACCEL_MAX_MPS2], axis=1)

    def get_state(self) -> dict[str, np.ndarray]:
        return {"lhist_speed": self.speed.copy(), "lhist_accel": self.accel.copy(),
                "lhist_head": np.array(self.head)}

    def set_state(self, state: dict) -> None:
        self.speed[...] = state["lhist_speed"]
        self.accel[...] = state["lhist_accel"]
        self.head = int(state["lhist_head"])
