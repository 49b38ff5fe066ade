"""Format detection and the one entry point for files: ``load_records`` / ``load_any``.

Formats: set A (set_a.py), set B (set_b.py), raw NGSIM (raw_ngsim.py), plain (plain.py), a
directory of plain files, and the project's .npz slice (slice_io.py). Records of the smoothed
sets A and B are trimmed of their end effects (end_effects.py), like the shipped data.
"""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from mixedplatoon.data.end_effects import trim_ends
from mixedplatoon.data.model import DataError, FieldPlatoon
from mixedplatoon.data.plain import PLAIN_REQUIRED, plain_records
from mixedplatoon.data.raw_ngsim import RAW_COLUMNS, raw_ngsim_records
from mixedplatoon.data.records import records_to_platoons
from mixedplatoon.data.set_a import SET_A_COLUMNS, set_a_records
from mixedplatoon.data.set_b import SET_B_COLUMNS, set_b_records
from mixedplatoon.data.slice_io import read_slice
from mixedplatoon.data.tables import (
    CSV_ENCODING,
    DEFAULT_MIN_SEGMENT_S,
    LoadResult,
    min_samples,
)


def detect_format(path: str | os.PathLike[str]) -> str:
    """'A', 'B', 'raw', 'plain', 'plain-dir' or 'slice' for a file or directory; DataError if
    none fits."""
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
            first = pd.read_csv(path, nrows=2, sep=None, engine="python", encoding=CSV_ENCODING)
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


def load_records(path: str | os.PathLike[str], min_segment_s: float = DEFAULT_MIN_SEGMENT_S,
                 units: str = "m",
                 trim: bool = True) -> LoadResult:
    """Records of any supported file or directory (format detected). ``units`` ('m' or 'ft')
    applies to plain files only; ``trim``: cut the end effects of sets A and B."""
    path = Path(path)
    kind = detect_format(path)
    if units != "m" and kind not in ("plain", "plain-dir"):
        raise DataError(f"{path}: --units applies to plain pair CSVs only; this is format "
                        f"{kind} (its units are known)")
    if kind == "A":
        out = set_a_records(path, min_segment_s=min_segment_s)
    elif kind == "B":
        out = set_b_records(path, min_segment_s)
    elif kind == "raw":
        out = raw_ngsim_records(path, min_segment_s=min_segment_s)
    elif kind == "plain":
        out = plain_records(path, min_segment_s, units)
    elif kind == "plain-dir":
        out = LoadResult()
        for f in sorted(path.rglob("*.csv")):
            out.extend(plain_records(f, min_segment_s, units))
    else:
        out = LoadResult(read_slice(path))
    if trim:
        kept = trim_ends(out.records, min_samples=min_samples(min_segment_s))
        gone = {r.id for r in out.records} - {r.id for r in kept}
        out = LoadResult(kept, out.dropped + [(g, "shorter than the minimum after the "
                                                  "end-effect trim") for g in sorted(gone)])
    return out


def load_any(path: str | os.PathLike[str], min_segment_s: float = DEFAULT_MIN_SEGMENT_S,
             units: str = "m") -> list[FieldPlatoon]:
    """FieldPlatoons from any supported file or directory; DataError naming the file if the
    format cannot be recognised or the content is invalid."""
    return records_to_platoons(load_records(path, min_segment_s, units).records)
