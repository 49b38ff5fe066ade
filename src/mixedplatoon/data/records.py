"""Recorded pairs as loaded (SI, raw recorded position and speed), and the consistent tracks.

A PairRecord holds what a file says about one leader and (optionally) one recorded follower over
a run of contiguous 0.1 s frames: recorded front-bumper positions and recorded speeds, in SI.
FieldPlatoons are built from records by ONE rule (docs/data.md, "Consistency rule"):

    speed    = the recorded speed (not smoothed further, not re-derived from position);
    position = the first recorded position, then the ballistic update x' = x + (v + v') dt / 2;
    accel    = diff(speed) / dt (accel[t] takes speed[t] to speed[t+1]); the last sample 0.

That is exactly what the simulator's leader replay (LeaderProfiles.from_speeds) does, so
``leader_profiles([platoon])`` reproduces the platoon's leader track, and the recorded followers
(the "field" baseline) obey the same kinematics as every simulated vehicle.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mixedplatoon.data.model import FieldPlatoon, VehicleTrack
from mixedplatoon.units import DT_S, VEHICLE_LENGTH_M


@dataclass(frozen=True)
class PairRecord:
    """One leader (+ optional recorded follower) over contiguous frames, as recorded, in SI."""

    id: str  # e.g. 'A:1003-996' (':k' appended when a frame gap split the pair)
    source: str  # 'A', 'B', 'raw', 'user'
    lane: int | None
    start_frame: int
    leader_id: str
    leader_position_m: np.ndarray
    leader_speed_mps: np.ndarray
    leader_length_m: float
    follower_id: str | None = None
    follower_position_m: np.ndarray | None = None
    follower_speed_mps: np.ndarray | None = None
    follower_length_m: float | None = None
    upstream_split: str | None = None  # set B's own split ('train' / 'test'), else None
    dt_s: float = DT_S

    @property
    def n_samples(self) -> int:
        return len(self.leader_speed_mps)

    @property
    def duration_s(self) -> float:
        return (self.n_samples - 1) * self.dt_s

    @property
    def has_follower(self) -> bool:
        return self.follower_speed_mps is not None

    @property
    def frames(self) -> np.ndarray:
        return self.start_frame + np.arange(self.n_samples)

    def follower(self) -> tuple[str, np.ndarray, np.ndarray, float]:
        """(id, positions, speeds, length) of the recorded follower; ValueError if none."""
        fid, fx, fv = self.follower_id, self.follower_position_m, self.follower_speed_mps
        if fid is None or fx is None or fv is None:
            raise ValueError(f"record {self.id} has no recorded follower")
        length = VEHICLE_LENGTH_M if self.follower_length_m is None else self.follower_length_m
        return fid, fx, fv, float(length)

    def recorded_gap_m(self) -> np.ndarray:
        """Bumper gap from the recorded positions: x_leader - x_follower - leader length."""
        return self.leader_position_m - self.follower()[1] - self.leader_length_m


def integrate_positions(x0_m: np.ndarray | float, speed_mps: np.ndarray,
                        dt_s: float = DT_S) -> np.ndarray:
    """Ballistic positions from a speed series (last axis = time) and initial positions."""
    speed = np.asarray(speed_mps, dtype=float)
    x0 = np.asarray(x0_m, dtype=float)
    inc = (speed[..., 1:] + speed[..., :-1]) * (0.5 * dt_s)
    cum = np.concatenate([np.zeros(speed.shape[:-1] + (1,)), np.cumsum(inc, axis=-1)], axis=-1)
    return x0[..., None] + cum if x0.ndim else x0 + cum


def consistent_track(vehicle_id: str, x0_m: float, speed_mps: np.ndarray, length_m: float,
                     dt_s: float = DT_S) -> VehicleTrack:
    """A VehicleTrack driven by speed (the project's consistency rule, module docstring)."""
    speed = np.asarray(speed_mps, dtype=float).copy()
    accel = np.zeros_like(speed)
    accel[:-1] = np.diff(speed) / dt_s
    return VehicleTrack(str(vehicle_id), integrate_positions(float(x0_m), speed, dt_s), speed,
                        accel, float(length_m))


def record_to_platoon(rec: PairRecord, lo: int = 0, hi: int | None = None,
                      with_follower: bool = True) -> FieldPlatoon:
    """The FieldPlatoon of samples [lo, hi) of a record (leader + recorded follower)."""
    hi = rec.n_samples if hi is None else hi
    sl = slice(lo, hi)
    vehicles = [consistent_track(rec.leader_id, rec.leader_position_m[lo],
                                 rec.leader_speed_mps[sl], rec.leader_length_m, rec.dt_s)]
    if with_follower and rec.has_follower:
        fid, fx, fv, fl = rec.follower()
        vehicles.append(consistent_track(fid, fx[lo], fv[sl], fl, rec.dt_s))
    rid = rec.id if (lo, hi) == (0, rec.n_samples) else f"{rec.id}@{rec.start_frame + lo}"
    return FieldPlatoon(rid, rec.source, tuple(vehicles), rec.lane, rec.start_frame + lo,
                        rec.dt_s)


def records_to_platoons(records: Sequence[PairRecord]) -> list[FieldPlatoon]:
    return [record_to_platoon(r) for r in records]


def integrated_gap_m(platoon: FieldPlatoon, i: int = 1) -> np.ndarray:
    """Bumper gap of follower i behind vehicle i-1 from the platoon's (integrated) tracks."""
    front, back = platoon.vehicles[i - 1], platoon.vehicles[i]
    return front.position_m - back.position_m - front.length_m
