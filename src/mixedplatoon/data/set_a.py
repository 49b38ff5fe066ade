"""Set A: the EMD-smoothed I-80 pairs table (parquet or csv[.gz], metric), one pair per pair_id.

Cars only by default: rows with follower or leader class != 2 are removed before splitting.
The table is sorted by (pair_id, frame_id) first. Column table: docs/data.md.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mixedplatoon.data import tables as T  # what the formats share
from mixedplatoon.data import validate as V
from mixedplatoon.data.model import FieldPlatoon
from mixedplatoon.data.records import records_to_platoons
from mixedplatoon.units import DT_S

SET_A_COLUMNS = (
    "pair_id", "frame_id", "vehicle_id", "preceding", "lane_id", "local_y", "v_vel", "v_length",
    "v_class", "preceding_local_y", "preceding_vel", "preceding_length", "preceding_class",
)


def set_a_records(path: str | os.PathLike[str], lanes: Sequence[int] | None = None,
                  cars_only: bool = True,
                  min_segment_s: float = T.DEFAULT_MIN_SEGMENT_S) -> T.LoadResult:
    """Set A (EMD I-80 pairs table, metric) -> records, one per pair_id piece."""
    path = Path(path)
    V.require_columns(T.columns_of(path), SET_A_COLUMNS, str(path), "set A")
    df = T.read_table(path, SET_A_COLUMNS)
    rows = np.arange(len(df))
    c = {n: T.column(df, n, path, rows) for n in SET_A_COLUMNS if n != "pair_id"}
    p = str(path)
    for n in ("v_vel", "preceding_vel"):
        V.check_speed(c[n], p, n, rows)
    for n in ("v_length", "preceding_length"):
        V.check_length(c[n], p, n, rows)
    V.time_to_frames(c["frame_id"], 1.0, p, "frame_id", rows)
    keep = np.ones(len(df), bool)
    if lanes is not None:
        keep &= np.isin(c["lane_id"], list(lanes))
    if cars_only:
        keep &= (c["v_class"] == T.CAR_CLASS) & (c["preceding_class"] == T.CAR_CLASS)
    pair = np.asarray(df["pair_id"].astype(str))
    order = np.lexsort((c["frame_id"], pair))
    result = T.LoadResult()
    if cars_only:
        trucks = sorted(set(pair[~keep & ((c["v_class"] != T.CAR_CLASS)
                                          | (c["preceding_class"] != T.CAR_CLASS))]))
        result.dropped.extend((f"A:{t}", "not a car pair (class != 2 on some rows)")
                              for t in trucks)
    order = order[keep[order]]
    pair_s = pair[order]
    starts = np.flatnonzero(np.r_[True, pair_s[1:] != pair_s[:-1]])
    ends = np.r_[starts[1:], len(order)]
    min_n = T.min_samples(min_segment_s)
    for a, b in zip(starts, ends, strict=True):
        idx = order[a:b]
        frames = c["frame_id"][idx].astype(np.int64)
        V.check_frames(frames, p, "frame_id", rows[idx])
        for n in ("local_y", "preceding_local_y"):
            spd = "v_vel" if n == "local_y" else "preceding_vel"
            V.check_position_speed_units(c[n][idx], c[spd][idx], DT_S, p, n, spd, rows[idx])
        fid, lid = int(c["vehicle_id"][idx[0]]), int(c["preceding"][idx[0]])
        T.make_records(
            result, f"A:{pair_s[a]}", "A", int(c["lane_id"][idx[0]]), frames,
            (lid, c["preceding_local_y"][idx], c["preceding_vel"][idx],
             c["preceding_length"][idx[0]]),
            (fid, c["local_y"][idx], c["v_vel"][idx], c["v_length"][idx[0]]), min_n,
        )
    return result


def load_set_a(path: str | os.PathLike[str], lanes: Sequence[int] | None = None,
               cars_only: bool = True,
               min_segment_s: float = T.DEFAULT_MIN_SEGMENT_S) -> list[FieldPlatoon]:
    return records_to_platoons(set_a_records(path, lanes, cars_only, min_segment_s).records)
