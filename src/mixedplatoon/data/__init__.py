"""Field data: loaders (set A, set B, raw NGSIM, plain pair CSV), validation, extraction,
the fixed train/held-out split and the slice shipped inside the package (docs/data.md).

The public functions load lazily (pandas only when a file loader is used)."""

from __future__ import annotations

import importlib
from typing import Any

from mixedplatoon.data.model import DataError, FieldPlatoon, VehicleTrack, leader_profiles

_LAZY = {
    "load_any": "detect", "load_set_a": "set_a", "load_set_b": "set_b",
    "load_raw_ngsim": "raw_ngsim", "load_plain": "plain", "write_plain": "plain",
    "detect_format": "detect",
    "shipped_platoons": "shipped", "training_leaders": "shipped", "heldout_leaders": "shipped",
    "chains": "shipped", "resolve_leaders": "shipped", "split_info": "shipped",
    "split_of": "shipped", "shipped_records": "shipped", "shipped_chains": "shipped",
    "find_chains": "extract", "chain_counts": "extract",
    "PairRecord": "records", "consistent_track": "records",
}

__all__ = ["DataError", "FieldPlatoon", "VehicleTrack", "leader_profiles", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"mixedplatoon.data.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'mixedplatoon.data' has no attribute {name!r}")
