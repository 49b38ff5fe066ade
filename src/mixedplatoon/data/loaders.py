"""Loaders of field data, all returning FieldPlatoons in SI (feet converted here, via units.py).

Formats (docs/data.md has the column tables):
- set A: the EMD-smoothed I-80 pairs table (parquet or csv[.gz], metric), one pair per pair_id;
- set B: a directory of per-pair CSVs in feet (Zhang et al. reconstruction), manifest optional;
- raw NGSIM: the trajectory file (Vehicle_ID, Frame_ID, ..., Preceding, Following; feet);
- plain: the project's per-pair CSV (time_s, leader_position_m, ...), leader-only allowed.
``load_any(path)`` detects the format. Each ``*_records`` function returns a LoadResult with the
validated PairRecords and the pieces it dropped (and why); the ``load_*`` functions return the
FieldPlatoons built from the records by the consistency rule (records.py).

Policies (the same for every format):
- frame gaps: a pair is SPLIT at every missing frame; pieces shorter than ``min_segment_s``
  (default 10 s) are dropped; a split pair's pieces get ids '<id>:0', '<id>:1', ...;
- cars only (where the format has a class): rows with follower or leader class != 2 are removed
  before splitting (set A, raw NGSIM); set B has no class column (its leaders are 3.4-5.7 m);
- overlap: a piece whose RECORDED bumper gap is <= 0 at any sample is dropped (an artefact: two
  vehicles cannot overlap), see docs/data.md for the measurement;
- duplicated frames raise; tables (set A, raw) are sorted by (pair or vehicle, frame) first,
  per-pair files (set B, plain) must already be in time order (a reversal raises).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mixedplatoon.data import validate as V
from mixedplatoon.data.model import DataError, FieldPlatoon
from mixedplatoon.data.records import PairRecord, records_to_platoons
from mixedplatoon.units import DT_S, VEHICLE_LENGTH_M, ft_to_m

DEFAULT_MIN_SEGMENT_S = 10.0
CAR_CLASS = 2

SET_A_COLUMNS = (
    "pair_id", "frame_id", "vehicle_id", "preceding", "lane_id", "local_y", "v_vel", "v_length",
    "v_class", "preceding_local_y", "preceding_vel", "preceding_length", "preceding_class",
)
SET_B_COLUMNS = ("t", "x_follower", "v_follower", "x_leader", "v_leader", "leader_length")
RAW_COLUMNS = (
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X",
    "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "Preceding",
    "Following", "Space_Headway", "Time_Headway",
)
RAW_REQUIRED = ("Vehicle_ID", "Frame_ID", "Local_Y", "v_Length", "v_Class", "v_Vel", "Lane_ID",
                "Preceding")
PLAIN_REQUIRED = ("time_s", "leader_position_m", "leader_speed_mps")
PLAIN_FOLLOWER = ("follower_position_m", "follower_speed_mps")
# lengths default to the simulated vehicle length l_v = 4.572 m when absent
PLAIN_OPTIONAL = ("leader_length_m", "leader_accel_mps2", "follower_accel_mps2",
                  "follower_length_m")


@dataclass
class LoadResult:
    records: list[PairRecord] = field(default_factory=list)
    dropped: list[tuple[str, str]] = field(default_factory=list)  # (id, reason)

    def extend(self, other: LoadResult) -> None:
        self.records.extend(other.records)
        self.dropped.extend(other.dropped)


def _min_samples(min_segment_s: float, dt_s: float = DT_S) -> int:
    return max(2, int(round(min_segment_s / dt_s)) + 1)


def _make_records(result: LoadResult, base_id: str, source: str, lane, frames: np.ndarray,
                  leader: tuple, follower: tuple | None, min_samples: int,
                  upstream_split: str | None = None) -> None:
    """Split one pair at frame gaps, apply the overlap policy, append records to ``result``.

    leader / follower: (vehicle_id, position array, speed array, length)."""
    segments = V.contiguous_segments(frames, min_samples)
    n_runs = 1 + int(np.count_nonzero(np.diff(frames) != 1)) if frames.size else 0
    if n_runs > len(segments):
        result.dropped.append((base_id, f"{n_runs - len(segments)} piece(s) shorter than "
                                        f"{min_samples} samples after splitting at frame gaps"))
    multi = n_runs > 1
    for k, sl in enumerate(segments):
        rid = f"{base_id}:{k}" if multi else base_id
        lid, lx, lv, ll = leader
        kw: dict[str, Any] = {}
        if follower is not None:
            fid, fx, fv, fl = follower
            kw = dict(follower_id=str(fid), follower_position_m=np.asarray(fx[sl], float),
                      follower_speed_mps=np.asarray(fv[sl], float), follower_length_m=float(fl))
        rec = PairRecord(rid, source, None if lane is None else int(lane), int(frames[sl][0]),
                         str(lid), np.asarray(lx[sl], float), np.asarray(lv[sl], float),
                         float(ll), upstream_split=upstream_split, **kw)
        if rec.has_follower:
            gap = rec.recorded_gap_m()
            if np.any(gap <= 0):
                i = int(np.argmin(gap))
                result.dropped.append((rid, f"recorded bumper gap <= 0 (min {gap[i]:.2f} m at "
                                            f"frame {rec.start_frame + i})"))
                continue
        result.records.append(rec)


def _read_table(path: Path, columns=None) -> pd.DataFrame:
    name = path.name.lower()
    try:
        if name.endswith(".parquet"):
            return pd.read_parquet(path, columns=list(columns) if columns else None)
        return pd.read_csv(path, usecols=(lambda c: c in columns) if columns else None)
    except DataError:
        raise
    except Exception as exc:  # noqa: BLE001 - turn any parser failure into a DataError
        raise DataError(f"{path}: cannot be read as a table: {exc}") from exc


def _columns_of(path: Path) -> list[str]:
    try:
        if path.name.lower().endswith(".parquet"):
            import pyarrow.parquet as pq

            return list(pq.read_schema(path).names)
        return list(pd.read_csv(path, nrows=0).columns)
    except Exception as exc:  # noqa: BLE001
        raise DataError(f"{path}: cannot be read as a table: {exc}") from exc


def _col(df: pd.DataFrame, name: str, path, rows) -> np.ndarray:
    s = df[name]
    values = np.asarray(s.astype(object) if isinstance(s.dtype, pd.CategoricalDtype) else s)
    out = V.to_float(values, str(path), name, rows)
    V.check_finite(out, str(path), name, rows)
    return out


# --------------------------------------------------------------------------------------- set A
def set_a_records(path, lanes=None, cars_only: bool = True,
                  min_segment_s: float = DEFAULT_MIN_SEGMENT_S) -> LoadResult:
    """Set A (EMD I-80 pairs table, metric) -> records, one per pair_id piece."""
    path = Path(path)
    V.require_columns(_columns_of(path), SET_A_COLUMNS, str(path), "set A")
    df = _read_table(path, SET_A_COLUMNS)
    rows = np.arange(len(df))
    c = {n: _col(df, n, path, rows) for n in SET_A_COLUMNS if n != "pair_id"}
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
        keep &= (c["v_class"] == CAR_CLASS) & (c["preceding_class"] == CAR_CLASS)
    pair = np.asarray(df["pair_id"].astype(str))
    order = np.lexsort((c["frame_id"], pair))
    result = LoadResult()
    if cars_only:
        trucks = sorted(set(pair[~keep & ((c["v_class"] != CAR_CLASS)
                                          | (c["preceding_class"] != CAR_CLASS))]))
        result.dropped.extend((f"A:{t}", "not a car pair (class != 2 on some rows)")
                              for t in trucks)
    order = order[keep[order]]
    pair_s = pair[order]
    starts = np.flatnonzero(np.r_[True, pair_s[1:] != pair_s[:-1]])
    ends = np.r_[starts[1:], len(order)]
    min_n = _min_samples(min_segment_s)
    for a, b in zip(starts, ends, strict=True):
        idx = order[a:b]
        frames = c["frame_id"][idx].astype(np.int64)
        V.check_frames(frames, p, "frame_id", rows[idx])
        for n in ("local_y", "preceding_local_y"):
            spd = "v_vel" if n == "local_y" else "preceding_vel"
            V.check_position_speed_units(c[n][idx], c[spd][idx], DT_S, p, n, spd)
        fid, lid = int(c["vehicle_id"][idx[0]]), int(c["preceding"][idx[0]])
        _make_records(
            result, f"A:{pair_s[a]}", "A", int(c["lane_id"][idx[0]]), frames,
            (lid, c["preceding_local_y"][idx], c["preceding_vel"][idx],
             c["preceding_length"][idx[0]]),
            (fid, c["local_y"][idx], c["v_vel"][idx], c["v_length"][idx[0]]), min_n,
        )
    return result


def load_set_a(path, lanes=None, cars_only: bool = True,
               min_segment_s: float = DEFAULT_MIN_SEGMENT_S) -> list[FieldPlatoon]:
    return records_to_platoons(set_a_records(path, lanes, cars_only, min_segment_s).records)


# --------------------------------------------------------------------------------------- set B
_B_NAME = re.compile(r"_f(\d+)_l(\d+)_")


def _set_b_entry(f: Path) -> dict:
    m = _B_NAME.search(f.name)
    fol, lead = (int(m.group(1)), int(m.group(2))) if m else (f.stem.split(".")[0], None)
    split = f.parent.name if f.parent.name in ("train", "test") else None
    return dict(file=f, follower=fol, leader=lead, lane=None, split=split)


def _set_b_files(directory: Path) -> list[dict]:
    if directory.is_file():
        return [_set_b_entry(directory)]
    manifest = directory / "manifest.csv"
    if manifest.exists():
        m = pd.read_csv(manifest)
        V.require_columns(m.columns, ("follower", "leader", "path"), str(manifest), "set B")
        out = []
        for i, r in m.iterrows():
            f = directory / str(r["path"])
            if not f.exists():
                raise DataError(f"{manifest}: column 'path', row {i}: file {r['path']!r} "
                                f"does not exist")
            lane = r.get("lane")
            out.append(dict(file=f, follower=int(r["follower"]), leader=int(r["leader"]),
                            lane=None if pd.isna(lane) else int(lane),
                            split=None if pd.isna(r.get("split")) else str(r.get("split"))))
        return out
    out = [_set_b_entry(f) for f in sorted(directory.rglob("*.csv"))]
    if not out:
        raise DataError(f"{directory}: no manifest.csv and no *.csv pair files")
    return out


def set_b_records(directory, min_segment_s: float = DEFAULT_MIN_SEGMENT_S) -> LoadResult:
    """Set B (a directory of per-pair CSVs in feet, or one such file) -> records.

    Follower lengths are not in the files: a follower that leads another pair of the set
    takes that pair's leader_length, else the simulated vehicle length 4.572 m."""
    directory = Path(directory)
    entries = _set_b_files(directory)
    tables = []
    for e in entries:
        f = e["file"]
        df = _read_table(f)
        V.require_columns(df.columns, SET_B_COLUMNS, str(f), "set B")
        rows = np.arange(len(df))
        c = {n: _col(df, n, f, rows) for n in SET_B_COLUMNS}
        for n in ("x_follower", "x_leader"):
            c[n] = ft_to_m(c[n])
        for n in ("v_follower", "v_leader"):
            c[n] = ft_to_m(c[n])
            V.check_speed(c[n], str(f), n + " (converted from ft/s)", rows)
        c["leader_length"] = ft_to_m(c["leader_length"])
        V.check_length(c["leader_length"], str(f), "leader_length (converted from ft)", rows)
        V.check_frames(c["t"], str(f), "t", rows)
        frames = V.time_to_frames(c["t"], DT_S, str(f), "t", rows)
        for n, s in (("x_follower", "v_follower"), ("x_leader", "v_leader")):
            V.check_position_speed_units(c[n], c[s], DT_S, str(f), n, s)
        leader = e["leader"] if e["leader"] is not None else f"{e['follower']}-leader"
        tables.append((e, c, frames, str(leader)))
    lead_len = {str(t[3]): float(t[1]["leader_length"][0]) for t in tables}
    result = LoadResult()
    min_n = _min_samples(min_segment_s)
    for e, c, frames, leader in tables:
        fol = str(e["follower"])
        _make_records(
            result, f"B:{fol}-{leader}", "B", e["lane"], frames,
            (leader, c["x_leader"], c["v_leader"], c["leader_length"][0]),
            (fol, c["x_follower"], c["v_follower"], lead_len.get(fol, VEHICLE_LENGTH_M)),
            min_n, upstream_split=e["split"],
        )
    return result


def load_set_b(directory, min_segment_s: float = DEFAULT_MIN_SEGMENT_S) -> list[FieldPlatoon]:
    return records_to_platoons(set_b_records(directory, min_segment_s).records)


# --------------------------------------------------------------------------------- raw NGSIM
def _read_raw(path: Path) -> pd.DataFrame:
    opener = __import__("gzip").open if path.name.lower().endswith(".gz") else open
    with opener(path, "rt") as fh:
        first = fh.readline()
    sep = "," if "," in first else r"\s+"
    if "Vehicle_ID" in first:
        return pd.read_csv(path, sep=sep, usecols=lambda c: c in RAW_COLUMNS)
    fields = first.split(",") if sep == "," else first.split()
    if len(fields) == len(RAW_COLUMNS):  # the original headerless whitespace .txt
        return pd.read_csv(path, sep=sep, header=None, names=list(RAW_COLUMNS))
    raise DataError(f"{path}: not a raw NGSIM trajectory file (no Vehicle_ID header and "
                    f"{len(fields)} fields instead of {len(RAW_COLUMNS)})")


def raw_ngsim_records(path, lanes=None, cars_only: bool = True,
                      min_segment_s: float = DEFAULT_MIN_SEGMENT_S) -> LoadResult:
    """Raw NGSIM trajectories (feet) -> leader/follower records.

    A pair is a follower row with Preceding != 0 joined to the Preceding vehicle's row of the
    same Frame_ID in the same Lane_ID; runs of consecutive frames with the same (follower,
    preceding) form the pair (split at gaps, like every format)."""
    path = Path(path)
    df = _read_raw(path)
    V.require_columns(df.columns, RAW_REQUIRED, str(path), "raw NGSIM")
    p = str(path)
    rows = np.arange(len(df))
    c = {n: _col(df, n, path, rows) for n in RAW_REQUIRED}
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
    cars = t["cls"] == CAR_CLASS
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
        m = m[(m["cls"] == CAR_CLASS) & (m["l_cls"] == CAR_CLASS)]
    m = m.sort_values(["veh", "pre", "frame"], kind="stable")
    result = LoadResult()
    min_n = _min_samples(min_segment_s)
    for (fv, pv), g in m.groupby(["veh", "pre"], sort=True):
        fr = g["frame"].to_numpy()
        lane_vals = g["lane"].to_numpy()
        _make_records(
            result, f"raw:{fv}-{pv}", "raw", int(np.bincount(lane_vals).argmax()), fr,
            (int(pv), g["l_y"].to_numpy(), g["l_v"].to_numpy(), float(g["l_len"].iloc[0])),
            (int(fv), g["y"].to_numpy(), g["v"].to_numpy(), float(g["len"].iloc[0])), min_n,
        )
    return result


def load_raw_ngsim(path, lanes=None, cars_only: bool = True,
                   min_segment_s: float = DEFAULT_MIN_SEGMENT_S) -> list[FieldPlatoon]:
    return records_to_platoons(raw_ngsim_records(path, lanes, cars_only, min_segment_s).records)


# ------------------------------------------------------------------------------ plain format
def plain_records(path, min_segment_s: float = DEFAULT_MIN_SEGMENT_S) -> LoadResult:
    """The project's per-pair CSV (SI); leader-only if the follower columns are absent."""
    path = Path(path)
    df = _read_table(path)
    p = str(path)
    V.require_columns(df.columns, PLAIN_REQUIRED, p, "the plain pair format")
    has_f = [n in df.columns for n in PLAIN_FOLLOWER]
    if any(has_f) and not all(has_f):
        missing = [n for n, h in zip(PLAIN_FOLLOWER, has_f, strict=True) if not h]
        raise DataError(f"{p}: missing column {missing[0]!r}: give both follower_position_m "
                        f"and follower_speed_mps, or neither (leader-only file)")
    rows = np.arange(len(df))
    names = list(PLAIN_REQUIRED) + [n for n in PLAIN_FOLLOWER + PLAIN_OPTIONAL if n in df.columns]
    c = {n: _col(df, n, path, rows) for n in names}
    for n in names:
        if n.endswith("_speed_mps"):
            V.check_speed(c[n], p, n, rows)
        elif n.endswith("_length_m"):
            V.check_length(c[n], p, n, rows)
        elif n.endswith("_accel_mps2"):
            V.check_accel(c[n], p, n, rows)
    V.check_frames(c["time_s"], p, "time_s", rows)
    frames = V.time_to_frames(c["time_s"] - c["time_s"][0], DT_S, p, "time_s", rows)
    V.check_position_speed_units(c["leader_position_m"], c["leader_speed_mps"], DT_S, p,
                                 "leader_position_m", "leader_speed_mps")
    follower = None
    if all(has_f):
        V.check_position_speed_units(c["follower_position_m"], c["follower_speed_mps"], DT_S, p,
                                     "follower_position_m", "follower_speed_mps")
        fl = c["follower_length_m"][0] if "follower_length_m" in c else VEHICLE_LENGTH_M
        follower = ("follower", c["follower_position_m"], c["follower_speed_mps"], fl)
    result = LoadResult()
    stem = path.name.split(".")[0]
    _make_records(result, f"user:{stem}", "user", None, frames,
                  ("leader", c["leader_position_m"], c["leader_speed_mps"],
                   c["leader_length_m"][0] if "leader_length_m" in c else VEHICLE_LENGTH_M),
                  follower, _min_samples(min_segment_s))
    if not result.records:
        raise DataError(f"{p}: no usable piece: {'; '.join(r for _, r in result.dropped)}")
    return result


def load_plain(path, min_segment_s: float = DEFAULT_MIN_SEGMENT_S) -> list[FieldPlatoon]:
    return records_to_platoons(plain_records(path, min_segment_s).records)


def write_plain(platoon: FieldPlatoon, path) -> Path:
    """Write a FieldPlatoon's leader (and first follower) in the plain format."""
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


# ------------------------------------------------------------------------------ auto-detect
def detect_format(path) -> str:
    """'A', 'B', 'raw', 'plain' or 'slice' for a file or directory; DataError if none fits."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file or directory")
    if path.is_dir():
        if (path / "manifest.csv").exists():
            return "B"
        files = sorted(path.rglob("*.csv"))
        if not files:
            raise DataError(f"{path}: directory holds no manifest.csv and no *.csv files")
        kinds = {detect_format(f) for f in files}
        if len(kinds) == 1 and kinds <= {"B", "plain"}:
            return "B" if kinds == {"B"} else "plain-dir"
        raise DataError(f"{path}: directory mixes formats {sorted(kinds)}")
    name = path.name.lower()
    if name.endswith(".npz"):
        return "slice"
    try:
        if name.endswith(".parquet"):
            cols = set(pd.read_parquet(path).columns)
        elif name.endswith((".csv", ".csv.gz", ".txt", ".txt.gz", ".gz")):
            first = pd.read_csv(path, nrows=2, sep=None, engine="python")
            cols = set(map(str, first.columns))
            if len(cols) == len(RAW_COLUMNS) and not cols & set(RAW_COLUMNS):
                return "raw"  # headerless raw NGSIM text
        else:
            raise DataError(f"{path}: unknown file type (expected .parquet, .csv, .csv.gz, "
                            f".txt or a directory)")
    except DataError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise DataError(f"{path}: cannot be read: {exc}") from exc
    if set(SET_A_COLUMNS) <= cols:
        return "A"
    if set(SET_B_COLUMNS) <= cols:
        return "B"
    if {"Vehicle_ID", "Frame_ID", "Preceding"} <= cols:
        return "raw"
    if set(PLAIN_REQUIRED) <= cols:
        return "plain"
    raise DataError(
        f"{path}: format not recognised from its columns ({', '.join(sorted(cols))}); expected "
        f"set A ({', '.join(SET_A_COLUMNS[:4])}, ...), set B (t, x_follower, ...), raw NGSIM "
        f"(Vehicle_ID, Frame_ID, Preceding, ...) or plain ({', '.join(PLAIN_REQUIRED)})"
    )


def load_records(path, min_segment_s: float = DEFAULT_MIN_SEGMENT_S) -> LoadResult:
    """Records of any supported file or directory (format detected)."""
    path = Path(path)
    kind = detect_format(path)
    if kind == "A":
        return set_a_records(path, min_segment_s=min_segment_s)
    if kind == "B":
        return set_b_records(path, min_segment_s)
    if kind == "raw":
        return raw_ngsim_records(path, min_segment_s=min_segment_s)
    if kind == "plain":
        return plain_records(path, min_segment_s)
    if kind == "plain-dir":
        out = LoadResult()
        for f in sorted(path.rglob("*.csv")):
            out.extend(plain_records(f, min_segment_s))
        return out
    if kind == "slice":
        from mixedplatoon.data.shipped import read_slice

        return LoadResult(read_slice(path))
    raise DataError(f"{path}: unsupported format {kind!r}")  # pragma: no cover


def load_any(path, min_segment_s: float = DEFAULT_MIN_SEGMENT_S) -> list[FieldPlatoon]:
    """FieldPlatoons from any supported file or directory; DataError naming the file if the
    format cannot be recognised or the content is invalid."""
    return records_to_platoons(load_records(path, min_segment_s).records)
