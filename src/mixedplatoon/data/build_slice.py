"""Rebuild the shipped data slice and split from the shared NGSIM folder.

    mixedplatoon data build-slice SHARED_DIR [--out DIR]

SHARED_DIR may be the shared root, its data/ or its data/ngsim/ folder. Writes
resources/ngsim_slice.npz and resources/split.json (by default inside the installed package).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from mixedplatoon.data.model import DataError
from mixedplatoon.data.set_a import set_a_records
from mixedplatoon.data.set_b import set_b_records
from mixedplatoon.data.shipped import SPLIT_NAME, make_split
from mixedplatoon.data.slice_io import SLICE_NAME, write_slice
from mixedplatoon.data.tables import DEFAULT_MIN_SEGMENT_S


class NgsimFolderError(DataError, FileNotFoundError):
    """The folder holds no NGSIM set A file and set B folder (a FileNotFoundError too)."""


SET_A_FILE = "i80_0400_0415_emd_cf_pairs_lanes123_metric.parquet"
SET_B_DIR = "zhang_reconstructed_cf_pairs_ft"


def find_ngsim_dir(shared: Path) -> Path:
    for cand in (shared, shared / "ngsim", shared / "data" / "ngsim"):
        if (cand / SET_A_FILE).exists() and (cand / SET_B_DIR).is_dir():
            return cand
    raise NgsimFolderError(f"{shared}: no {SET_A_FILE} and {SET_B_DIR}/ found under it")


def build(shared: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None) -> dict:
    ngsim = find_ngsim_dir(Path(shared))
    a = set_a_records(ngsim / SET_A_FILE, lanes=(1, 2, 3), cars_only=True,
                      min_segment_s=DEFAULT_MIN_SEGMENT_S)
    b = set_b_records(ngsim / SET_B_DIR, min_segment_s=DEFAULT_MIN_SEGMENT_S)
    records = a.records + b.records
    if out_dir is None:
        out_dir = Path(__file__).resolve().parent.parent / "resources"
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = {
        "set_A": {"file": SET_A_FILE, "lanes": [1, 2, 3], "cars_only": True,
                  "min_segment_s": DEFAULT_MIN_SEGMENT_S, "n_records": len(a.records),
                  "dropped": a.dropped},
        "set_B": {"dir": SET_B_DIR, "n_records": len(b.records), "dropped": b.dropped,
                  "units_in_source": "ft, converted to SI"},
        "built_by": "mixedplatoon data build-slice",
    }
    write_slice(records, out_dir / SLICE_NAME, meta)
    split = make_split(records)
    (out_dir / SPLIT_NAME).write_text(json.dumps(split, indent=1) + "\n")
    return {"slice": str(out_dir / SLICE_NAME), "split": str(out_dir / SPLIT_NAME),
            "n_A": len(a.records), "n_B": len(b.records), "dropped": a.dropped + b.dropped,
            "n_train": len(split["train"]), "n_heldout": len(split["heldout"])}

