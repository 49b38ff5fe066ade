"""Raw NGSIM trajectories: the trajectory file (Vehicle_ID, Frame_ID, ..., Preceding; feet).

Feet are converted to SI here, via units.py. Cars only by default (v_Class == 2 for both
vehicles); the table is sorted by (vehicle, frame) first; a duplicated frame raises. Each
vehicle keeps its own v_Length (a truck leader is as long as the file says).
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from mixedplatoon.data import tables as T  # what the formats share
from mixedplatoon.data import validate as V
from mixedplatoon.data.model import DataError, FieldPlatoon
from mixedplatoon.data.records import records_to_platoons
from mixedplatoon.safe_read import excerpt, read_table_bytes
from mixedplatoon.units import ft_to_m

RAW_COLUMNS = (
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X",
    "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "Preceding",
    "Following", "Space_Headway", "Time_Headway",
)
RAW_REQUIRED = ("Vehicle_ID", "Frame_ID", "Local_Y", "v_Length", "v_Class", "v_Vel", "Lane_ID",
                "Preceding")


def _read_raw(path: Path) -> pd.DataFrame:
    data = read_table_bytes(path, DataError)  # regular file, bounded (gzip by content)
    end = data.find(b"\n")
    first = data[: end if end >= 0 else len(data)].decode(T.CSV_ENCODING, errors="replace")
    sep = "," if "," in first else r"\s+"
    try:
        if "Vehicle_ID" in first:
            df = pd.read_csv(io.BytesIO(data), sep=sep, usecols=lambda c: c in RAW_COLUMNS,
                             encoding=T.CSV_ENCODING)
        else:
            fields = first.split(",") if sep == "," else first.split()
            if len(fields) != len(RAW_COLUMNS):
                raise DataError(f"{path}: not a raw NGSIM trajectory file (no Vehicle_ID header "
                                f"and {len(fields)} fields instead of {len(RAW_COLUMNS)})")
            # the original headerless whitespace .txt
            df = pd.read_csv(io.BytesIO(data), sep=sep, header=None, names=list(RAW_COLUMNS),
                             encoding=T.CSV_ENCODING)
    except DataError:
        raise
    except Exception as exc:  # noqa: BLE001 - a parser failure, named with a short excerpt
        raise DataError(f"{path}: cannot be read as a table: {excerpt(exc, 200)}") from exc
    if len(df) == 0:
        raise DataError(f"{path}: no data rows (only a header)")
    return df


def raw_ngsim_records(path: str | os.PathLike[str], lanes: Sequence[int] | None = None,
                      cars_only: bool = True,
                      min_segment_s: float = T.DEFAULT_MIN_SEGMENT_S) -> T.LoadResult:
    """Raw NGSIM trajectories (feet) -> leader/follower records.

    A pair is a follower row with Preceding != 0 joined to the Preceding vehicle's row of the
    same Frame_ID in the same Lane_ID; runs of consecutive frames with the same (follower,
    preceding) form the pair (split at gaps, like every format)."""
    path = Path(path)
    df = _read_raw(path)
    V.require_columns(df.columns, RAW_REQUIRED, str(path), "raw NGSIM")
    p = str(path)
    rows = np.arange(len(df))
    c = {n: T.column(df, n, path, rows) for n in RAW_REQUIRED}
    for n in ("Local_Y", "v_Vel", "v_Length"):
        c[n] = ft_to_m(c[n])
    V.check_speed(c["v_Vel"], p, "v_Vel (converted from ft/s)", rows)
    V.time_to_frames(c["Frame_ID"], 1.0, p, "Frame_ID", rows)
    veh = c["Vehicle_ID"].astype(np.int64)
    frame = c["Frame_ID"].astype(np.int64)
    order = np.lexsort((frame, veh))
    dup = np.flatnonzero((np.diff(veh[order]) == 0) & (np.diff(frame[order]) == 0))
    if dup.size:
        r = rows[order[dup[0] + 1]]
        raise DataError(f"{p}: column 'Frame_ID', row {r}: value {frame[r]} is duplicated for "
                        f"Vehicle_ID {veh[r]}")
    t = pd.DataFrame({"veh": veh, "frame": frame, "lane": c["Lane_ID"].astype(np.int64),
                      "y": c["Local_Y"], "v": c["v_Vel"], "len": c["v_Length"],
                      "cls": c["v_Class"].astype(np.int64),
                      "pre": c["Preceding"].astype(np.int64), "row": rows})
    cars = t["cls"] == T.CAR_CLASS
    if cars.any():
        V.check_length(t["len"].to_numpy()[cars], p, "v_Length (converted from ft, cars)",
                       rows[cars.to_numpy()])
    lead = t[["veh", "frame", "lane", "y", "v", "len", "cls"]].rename(
        columns=lambda n: "pre" if n == "veh" else n if n == "frame" else f"l_{n}")
    m = t[t["pre"] != 0].merge(lead, on=["pre", "frame"], how="inner")
    m = m[m["lane"] == m["l_lane"]]
    if lanes is not None:
        m = m[m["lane"].isin(list(lanes))]
    if cars_only:
        m = m[(m["cls"] == T.CAR_CLASS) & (m["l_cls"] == T.CAR_CLASS)]
    m = m.sort_values(["veh", "pre", "frame"], kind="stable")
    result = T.LoadResult()
    min_n = T.min_samples(min_segment_s)
    for (fv, pv), g in m.groupby(["veh", "pre"], sort=True):
        fr = g["frame"].to_numpy()
        lane_vals = g["lane"].to_numpy()
        T.make_records(
            result, f"raw:{fv}-{pv}", "raw", int(np.bincount(lane_vals).argmax()), fr,
            (int(pv), g["l_y"].to_numpy(), g["l_v"].to_numpy(), float(g["l_len"].iloc[0])),
            (int(fv), g["y"].to_numpy(), g["v"].to_numpy(), float(g["len"].iloc[0])), min_n,
        )
    return result


def load_raw_ngsim(path: str | os.PathLike[str], lanes: Sequence[int] | None = None,
                   cars_only: bool = True,
                   min_segment_s: float = T.DEFAULT_MIN_SEGMENT_S) -> list[FieldPlatoon]:
    return records_to_platoons(raw_ngsim_records(path, lanes, cars_only, min_segment_s).records)
