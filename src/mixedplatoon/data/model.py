"""Data model of recorded trajectories, in SI, on a 0.1 s grid."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mixedplatoon.units import DT_S

if TYPE_CHECKING:
    from mixedplatoon.physics.rollout import LeaderProfiles


class DataError(ValueError):
    """Input data that cannot be used; the message names file, column, row and value."""


@dataclass(frozen=True)
class VehicleTrack:
    """One recorded vehicle over a platoon's common frames (SI, dt = 0.1 s).

    position_m is the front bumper along the lane; speed_mps and accel_mps2 are kinematically
    consistent with it under the ballistic update (see docs/data.md for how they are derived).
    """

    vehicle_id: str
    position_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    length_m: float


@dataclass(frozen=True)
class FieldPlatoon:
    """A recorded leader and 0..n recorded followers over the same frames, head first.

    id: stable identifier (e.g. 'A:1003-996' for a set-A pair, 'A:chain:...' for chains);
    source: 'A', 'B', 'raw' or 'user'; lane: NGSIM lane or None; start_frame: first frame.
    """

    id: str
    source: str
    vehicles: tuple[VehicleTrack, ...]
    lane: int | None = None
    start_frame: int | None = None
    dt_s: float = DT_S

    @property
    def leader(self) -> VehicleTrack:
        return self.vehicles[0]

    @property
    def followers(self) -> tuple[VehicleTrack, ...]:
        return self.vehicles[1:]

    @property
    def n_samples(self) -> int:
        return len(self.leader.speed_mps)

    @property
    def duration_s(self) -> float:
        return (self.n_samples - 1) * self.dt_s

    @property
    def time_s(self) -> np.ndarray:
        return np.arange(self.n_samples) * self.dt_s


def leader_profiles(platoons: Sequence[FieldPlatoon]) -> LeaderProfiles:
    """Stack the leaders of field platoons into the simulator's LeaderProfiles (padded)."""
    from mixedplatoon.physics.rollout import LeaderProfiles

    return LeaderProfiles.from_speeds(
        [p.leader.speed_mps for p in platoons],
        initial_positions_m=[float(p.leader.position_m[0]) for p in platoons],
        lengths_m=[p.leader.length_m for p in platoons],
        ids=[p.id for p in platoons],
        dt_s=platoons[0].dt_s,
    )
