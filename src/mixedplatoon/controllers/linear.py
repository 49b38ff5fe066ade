"""Linear car-following controllers on the modules' spacing policy (docs/spec.md §4, §6, §11).

`ctg`: a = k_s dd + k_v dv (constant time gap, tau* = 1 s, l_i = 6.4 m);
`ctg-ff`: the same plus k_a times the predecessor's latest acceleration (a CACC using V2X);
`acc`: Milanes & Shladover (2014) ACC gap control, a = k_1 (g - t_hw v - s0) + k_2 dv, with
SUMO MSCFModel_ACC gains 0.23 / 0.07 and t_hw = 1.0 s.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mixedplatoon.physics.rollout import Observation


@dataclass
class ConstantTimeGap:
    """a = k_s dd + k_v dv (+ k_a a_pred): linear constant-time-gap controller."""

    spacing_gain: float = 0.2  # k_s, 1/s^2
    speed_gain: float = 0.6  # k_v, 1/s
    feedforward_gain: float = 0.0  # k_a on the predecessor's acceleration (ctg-ff when > 0)
    name: str = "ctg"

    def reset(self, n_platoons: int, topology: tuple[int, ...]) -> None:
        return None

    def __call__(self, obs: Observation) -> np.ndarray:
        a = np.zeros_like(obs.speed)
        f = a[:, 1:]  # followers; column 0 is the platoon leader
        np.multiply(obs.dd[:, 1:], self.spacing_gain, out=f)
        f += self.speed_gain * obs.dv[:, 1:]
        if self.feedforward_gain:
            f += self.feedforward_gain * obs.accel[:, :-1]
        return a


@dataclass
class MilanesACC:
    """ACC gap-control law of Milanes & Shladover (2014), SUMO MSCFModel_ACC gains."""

    gap_gain: float = 0.23  # 1/s^2, on (gap - s0 - t_hw v)
    speed_gain: float = 0.07  # 1/s, on dv
    time_gap_s: float = 1.0
    min_gap_m: float = 2.0  # standstill bumper gap
    name: str = "acc"

    def reset(self, n_platoons: int, topology: tuple[int, ...]) -> None:
        return None

    def equilibrium_gap_m(self, speed_mps: np.ndarray, topology: Sequence[int] | str) -> np.ndarray:
        """Bumper gap (B, N) at which this law holds a steady speed: s0 + t_hw v."""
        return self.min_gap_m + self.time_gap_s * np.asarray(speed_mps)

    def __call__(self, obs: Observation) -> np.ndarray:
        a = np.zeros_like(obs.speed)
        error = obs.gap[:, 1:] - self.min_gap_m - self.time_gap_s * obs.speed[:, 1:]
        a[:, 1:] = self.gap_gain * error + self.speed_gain * obs.dv[:, 1:]
        return a
