"""IDM (physics.idm) as an HDV model of the registry: the same formula, stateless."""

from __future__ import annotations

import numpy as np

from mixedplatoon.physics.hdv.base import per_follower
from mixedplatoon.physics.idm import IDMParams, idm_acceleration, idm_equilibrium_gap

NAME = "idm"
equilibrium_gap = idm_equilibrium_gap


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
