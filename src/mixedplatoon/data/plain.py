"""The project's plain per-pair CSV (time_s, leader_position_m, ...), leader-only allowed.

SI by default; ``units="ft"`` reads every position, speed, acceleration and length in feet
(ft, ft/s, ft/s^2; the column names keep their SI suffixes) and converts them via units.py.
Lengths are optional (default l_v = 4.572 m). Checks (docs/data.md "Units"): speed, length and
the acceleration derived from speed must be plausible; when they are not, but would be in
feet, the error says "values look like feet: pass --units ft". Rows must be in time order.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from mixedplatoon.data import tables as T  # what the formats share
from mixedplatoon.data import validate as V
from mixedplatoon.data.model import DataError, FieldPlatoon
from mixedplatoon.data.records import records_to_platoons
from mixedplatoon.units import DT_S, LENGTH_UNITS, VEHICLE_LENGTH_M, to_metres

PLAIN_REQUIRED = ("time_s", "leader_position_m", "leader_speed_mps")
PLAIN_FOLLOWER = ("follower_position_m", "follower_speed_mps")
# lengths default to the simulated vehicle length l_v = 4.572 m when absent
PLAIN_OPTIONAL = ("leader_length_m", "leader_accel_mps2", "follower_accel_mps2",
                  "follower_length_m")


def plain_records(path: str | os.PathLike[str], min_segment_s: float = T.DEFAULT_MIN_SEGMENT_S,
                  units: str = "m") -> T.LoadResult:
    """The project's per-pair CSV; leader-only if the follower columns are absent."""
    if units not in LENGTH_UNITS:
        raise DataError(f"unknown units {units!r}: use one of {', '.join(LENGTH_UNITS)}")
    path = Path(path)
    df = T.read_table(path)
    p = str(path)
    V.require_columns(df.columns, PLAIN_REQUIRED, p, "the plain pair format")
    has_f = [n in df.columns for n in PLAIN_FOLLOWER]
    if any(has_f) and not all(has_f):
        missing = [n for n, h in zip(PLAIN_FOLLOWER, has_f, strict=True) if not h]
        raise DataError(f"{p}: missing column {missing[0]!r}: give both follower_position_m "
                        f"and follower_speed_mps, or neither (leader-only file)")
    rows = np.arange(len(df))
    names = list(PLAIN_REQUIRED) + [n for n in PLAIN_FOLLOWER + PLAIN_OPTIONAL if n in df.columns]
    c = {n: T.column(df, n, path, rows) for n in names}
    for n in names:
        if n != "time_s":
            c[n] = to_metres(c[n], units)
    length = {who: float(c[f"{who}_length_m"][0]) if f"{who}_length_m" in c
              else VEHICLE_LENGTH_M for who in ("leader", "follower")}
    who = ("leader", "follower") if all(has_f) else ("leader",)
    motion = [(f"{w}_speed_mps", c[f"{w}_speed_mps"], f"{w}_length_m", length[w]) for w in who]
    # the time grid first: the motion checks below assume dt = 0.1 s
    V.check_frames(c["time_s"], p, "time_s", rows)
    frames = V.time_to_frames(c["time_s"] - c["time_s"][0], DT_S, p, "time_s", rows)
    V.check_time_step(c["time_s"], DT_S, p, "time_s")
    V.check_motion(motion, DT_S, p, units, feet_only=True)
    for n in names:
        if n.endswith("_speed_mps"):
            V.check_speed(c[n], p, n, rows)
        elif n.endswith("_length_m"):
            V.check_length(c[n], p, n, rows)
        elif n.endswith("_accel_mps2"):
            V.check_accel(c[n], p, n, rows)
    V.check_motion(motion, DT_S, p, units)
    V.check_position_speed_units(c["leader_position_m"], c["leader_speed_mps"], DT_S, p,
                                 "leader_position_m", "leader_speed_mps", rows)
    follower = None
    if all(has_f):
        V.check_position_speed_units(c["follower_position_m"], c["follower_speed_mps"], DT_S, p,
                                     "follower_position_m", "follower_speed_mps", rows)
        follower = ("follower", c["follower_position_m"], c["follower_speed_mps"],
                    length["follower"])
    result = T.LoadResult()
    stem = path.name.split(".")[0]
    T.make_records(result, f"user:{stem}", "user", None, frames,
                 ("leader", c["leader_position_m"], c["leader_speed_mps"], length["leader"]),
                 follower, T.min_samples(min_segment_s))
    if not result.records:
        raise DataError(f"{p}: no usable piece: {'; '.join(r for _, r in result.dropped)}")
    return result


def load_plain(path: str | os.PathLike[str], min_segment_s: float = T.DEFAULT_MIN_SEGMENT_S,
               units: str = "m") -> list[FieldPlatoon]:
    return records_to_platoons(plain_records(path, min_segment_s, units).records)


def write_plain(platoon: FieldPlatoon, path: str | os.PathLike[str]) -> Path:
    """Write a FieldPlatoon's leader (and first follower) in the plain format (SI)."""
    lead = platoon.leader
    cols = {"time_s": platoon.time_s, "leader_position_m": lead.position_m,
            "leader_speed_mps": lead.speed_mps, "leader_accel_mps2": lead.accel_mps2,
            "leader_length_m": np.full(platoon.n_samples, lead.length_m)}
    if platoon.followers:
        f = platoon.followers[0]
        cols.update(follower_position_m=f.position_m, follower_speed_mps=f.speed_mps,
                    follower_accel_mps2=f.accel_mps2,
                    follower_length_m=np.full(platoon.n_samples, f.length_m))
    path = Path(path)
    pd.DataFrame(cols).to_csv(path, index=False, float_format="%.6f")
    return path
