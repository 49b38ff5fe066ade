"""Loaders of field data, all returning records / FieldPlatoons in SI: the public names of the
format modules in one place (docs/data.md has the column tables).

- set A: set_a.py (the EMD-smoothed I-80 pairs table, metric);
- set B: set_b.py (a directory of per-pair CSVs in feet, manifest optional);
- raw NGSIM: raw_ngsim.py (the trajectory file, feet);
- plain: plain.py (the project's per-pair CSV; ``units="ft"`` for files in feet);
- the shipped slice format: slice_io.py;
- detection and the one entry point ``load_any`` / ``load_records``: detect.py;
- what they share (load result, gap and overlap policy, table reading): tables.py.
"""

from __future__ import annotations

from mixedplatoon.data.detect import detect_format, load_any, load_records
from mixedplatoon.data.plain import (
    PLAIN_FOLLOWER,
    PLAIN_OPTIONAL,
    PLAIN_REQUIRED,
    load_plain,
    plain_records,
    write_plain,
)
from mixedplatoon.data.raw_ngsim import RAW_COLUMNS, RAW_REQUIRED, load_raw_ngsim, raw_ngsim_records
from mixedplatoon.data.set_a import SET_A_COLUMNS, load_set_a, set_a_records
from mixedplatoon.data.set_b import SET_B_COLUMNS, load_set_b, set_b_records
from mixedplatoon.data.tables import CAR_CLASS, DEFAULT_MIN_SEGMENT_S, LoadResult

__all__ = [
    "CAR_CLASS", "DEFAULT_MIN_SEGMENT_S", "PLAIN_FOLLOWER", "PLAIN_OPTIONAL", "PLAIN_REQUIRED",
    "RAW_COLUMNS", "RAW_REQUIRED", "SET_A_COLUMNS", "SET_B_COLUMNS", "LoadResult",
    "detect_format", "load_any", "load_plain", "load_raw_ngsim", "load_records", "load_set_a",
    "load_set_b", "plain_records", "raw_ngsim_records", "set_a_records", "set_b_records",
    "write_plain",
]
