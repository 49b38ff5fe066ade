"""Set B: a directory of per-pair CSVs in feet (Zhang et al. reconstruction), manifest optional.

Feet are converted to SI here, via units.py. Per-pair files must be in time order (a reversal
raises). Set B has no class column (its leaders are 3.4-5.7 m). Column table: docs/data.md.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from mixedplatoon.data import tables as T  # what the formats share
from mixedplatoon.data import validate as V
from mixedplatoon.data.model import DataError, FieldPlatoon
from mixedplatoon.data.records import records_to_platoons
from mixedplatoon.safe_read import excerpt, list_files
from mixedplatoon.units import DT_S, VEHICLE_LENGTH_M, ft_to_m

SET_B_COLUMNS = ("t", "x_follower", "v_follower", "x_leader", "v_leader", "leader_length")
_B_NAME = re.compile(r"_f(\d+)_l(\d+)_")


def _set_b_entry(f: Path) -> dict:
    m = _B_NAME.search(f.name)
    fol, lead = (int(m.group(1)), int(m.group(2))) if m else (f.stem.split(".")[0], None)
    split = f.parent.name if f.parent.name in ("train", "test") else None
    return dict(file=f, follower=fol, leader=lead, lane=None, split=split)


def _manifest_int(value: object, manifest: Path, column: str, row: int,
                  optional: bool = False) -> int | None:
    """A manifest cell as an integer (vehicle id, lane); DataError naming column and row."""
    if optional and (value is None or (isinstance(value, float) and np.isnan(value))):
        return None
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return int(value)
    if isinstance(value, (float, np.floating)) and np.isfinite(value) and float(value).is_integer():
        return int(value)
    if isinstance(value, str) and re.fullmatch(r"\s*[+-]?\d{1,18}\s*", value):
        return int(value)
    raise DataError(f"{manifest}: column {column!r}, row {row}: value {excerpt(value)} is not "
                    f"an integer {'lane' if column == 'lane' else 'vehicle id'}")


def manifest_file(directory: Path, manifest: Path, value: object, row: int) -> Path:
    """The pair file a manifest row names: a relative path that stays inside the manifest's
    directory (no absolute path, no '..', no symlink leading out)."""
    where = f"{manifest}: column 'path', row {row}"
    if not isinstance(value, str) or not value.strip():
        raise DataError(f"{where}: value {excerpt(value)} is not a file path")
    rel = Path(value)
    if rel.is_absolute() or ".." in rel.parts:
        raise DataError(f"{where}: path {excerpt(value)} leaves the manifest's directory "
                        f"(absolute or '..'): paths must be relative to {directory}")
    f = directory / rel
    if not f.resolve().is_relative_to(directory.resolve()):
        raise DataError(f"{where}: path {excerpt(value)} leads outside the manifest's directory "
                        "through a symlink: refused")
    if not f.exists():
        raise DataError(f"{where}: file {excerpt(value)} does not exist")
    return f


def _set_b_files(directory: Path) -> list[dict]:
    if directory.is_file():
        return [_set_b_entry(directory)]
    manifest = directory / "manifest.csv"
    if manifest.exists():
        m = T.read_table(manifest)
        V.require_columns(m.columns, ("follower", "leader", "path"), str(manifest), "set B")
        out = []
        for i, r in enumerate(m.to_dict("records")):
            f = manifest_file(directory, manifest, r["path"], i)
            split = r.get("split")
            out.append(dict(file=f, follower=_manifest_int(r["follower"], manifest, "follower", i),
                            leader=_manifest_int(r["leader"], manifest, "leader", i),
                            lane=_manifest_int(r.get("lane"), manifest, "lane", i, optional=True),
                            split=None if pd.isna(split) else str(split)))
        return out
    out = [_set_b_entry(f) for f in list_files(directory, ".csv", DataError)]
    if not out:
        raise DataError(f"{directory}: no manifest.csv and no *.csv pair files")
    return out


def set_b_records(directory: str | os.PathLike[str],
                  min_segment_s: float = T.DEFAULT_MIN_SEGMENT_S) -> T.LoadResult:
    """Set B (a directory of per-pair CSVs in feet, or one such file) -> records.

    Follower lengths are not in the files: a follower that leads another pair of the set
    takes that pair's leader_length, else the simulated vehicle length 4.572 m."""
    directory = Path(directory)
    entries = _set_b_files(directory)
    tables = []
    for e in entries:
        f = e["file"]
        df = T.read_table(f)
        V.require_columns(df.columns, SET_B_COLUMNS, str(f), "set B")
        rows = np.arange(len(df))
        c = {n: T.column(df, n, f, rows) for n in SET_B_COLUMNS}
        for n in ("x_follower", "x_leader"):
            c[n] = ft_to_m(c[n])
        for n in ("v_follower", "v_leader"):
            c[n] = ft_to_m(c[n])
            V.check_speed(c[n], str(f), n + " (converted from ft/s)", rows)
        c["leader_length"] = ft_to_m(c["leader_length"])
        V.check_length(c["leader_length"], str(f), "leader_length (converted from ft)", rows)
        V.check_frames(c["t"], str(f), "t", rows)
        frames = V.time_to_frames(c["t"], DT_S, str(f), "t", rows)
        V.check_time_step(c["t"], DT_S, str(f), "t")
        for n, s in (("x_follower", "v_follower"), ("x_leader", "v_leader")):
            V.check_position_speed_units(c[n], c[s], DT_S, str(f), n, s, rows)
        leader = e["leader"] if e["leader"] is not None else f"{e['follower']}-leader"
        tables.append((e, c, frames, str(leader)))
    lead_len = {str(t[3]): float(t[1]["leader_length"][0]) for t in tables}
    result = T.LoadResult()
    min_n = T.min_samples(min_segment_s)
    for e, c, frames, leader in tables:
        fol = str(e["follower"])
        T.make_records(
            result, f"B:{fol}-{leader}", "B", e["lane"], frames,
            (leader, c["x_leader"], c["v_leader"], c["leader_length"][0]),
            (fol, c["x_follower"], c["v_follower"], lead_len.get(fol, VEHICLE_LENGTH_M)),
            min_n, upstream_split=e["split"],
        )
    return result


def load_set_b(directory: str | os.PathLike[str],
               min_segment_s: float = T.DEFAULT_MIN_SEGMENT_S) -> list[FieldPlatoon]:
    return records_to_platoons(set_b_records(directory, min_segment_s).records)
