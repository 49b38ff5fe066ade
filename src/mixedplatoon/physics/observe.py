"""What controllers observe (docs/spec.md §4): spacing, gap, relative speed and spacing
deviation of every follower, computed into preallocated buffers."""

from __future__ import annotations

import numpy as np

from mixedplatoon.physics.rollout_types import Observation
from mixedplatoon.units import STANDSTILL_SPACING_M, TIME_GAP_S, VEHICLE_LENGTH_M

OBSERVATION_FIELDS = ("position", "speed", "accel", "spacing", "gap", "dv", "dd")


def vehicle_major(b: int, v: int) -> np.ndarray:
    """A zero (B, V) array stored vehicle-major, so follower slices [:, 1:] are contiguous."""
    return np.zeros((v, b)).T


class ObservationBuffers:
    """One Observation's (B, V) buffers, refilled in place by ``observe`` at every step.

    lengths: (B, V) length of each vehicle's predecessor (column 0 unused)."""

    def __init__(self, b: int, v_count: int, lengths: np.ndarray):
        self.lengths = lengths
        # dd's correction for predecessors longer or shorter than l_v (physics.equilibrium)
        self.length_excess = lengths[:, 1:] - VEHICLE_LENGTH_M
        self.any_excess = bool(np.any(self.length_excess != 0.0))
        self.obs = Observation(0, *(vehicle_major(b, v_count) for _ in OBSERVATION_FIELDS))
        for name in ("spacing", "gap", "dv", "dd"):
            getattr(self.obs, name)[:, 0] = np.nan

    def observe(self, position: np.ndarray, speed: np.ndarray, accel: np.ndarray,
                step: int) -> Observation:
        """The observation of state (x, v, a) at ``step``, in the buffers (valid until the next
        call)."""
        o = self.obs
        o.step = step
        o.position[:] = position
        o.speed[:] = speed
        o.accel[:] = accel
        np.subtract(position[:, :-1], position[:, 1:], out=o.spacing[:, 1:])
        np.subtract(o.spacing[:, 1:], self.lengths[:, 1:], out=o.gap[:, 1:])
        np.subtract(speed[:, :-1], speed[:, 1:], out=o.dv[:, 1:])
        np.multiply(speed[:, 1:], TIME_GAP_S, out=o.dd[:, 1:])
        o.dd[:, 1:] += STANDSTILL_SPACING_M
        np.subtract(o.spacing[:, 1:], o.dd[:, 1:], out=o.dd[:, 1:])
        if self.any_excess:
            o.dd[:, 1:] -= self.length_excess
        return o


def copy_observation(o: Observation) -> Observation:
    """A copy that owns its arrays."""
    return Observation(o.step, *(getattr(o, n).copy() for n in OBSERVATION_FIELDS))


def observe_platoon(position: np.ndarray, speed: np.ndarray, accel: np.ndarray,
                    lengths: np.ndarray) -> Observation:
    """The observation (step 0) of one state (B, V), in arrays of its own."""
    ws = ObservationBuffers(position.shape[0], position.shape[1], lengths)
    return copy_observation(ws.observe(position, speed, accel, 0))
