"""The field data: the shipped slice's counts beside the paper's, its pairs and chains, the
export of leaders as plain CSV files, the rebuild of the slice, and the check of a user's
trajectory file (`mixedplatoon data ...` calls these functions)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

from mixedplatoon import paper as P
from mixedplatoon.api.base import Units
from mixedplatoon.units import MIN_LEADER_DURATION_S

__all__ = ["PAPER_COUNTS", "DataCheck", "LeaderRow", "Source", "Split", "build_data_slice",
           "check_data_file", "data_summary", "export_file_name", "export_leaders",
           "list_leaders"]

Split = Literal["train", "heldout", "all"]
Source = Literal["A", "B", "all"]

PAPER_COUNTS: Mapping[str, object] = MappingProxyType({
    "leaders_ge_30s": P.LEADERS_GE_30S, "leaders_ge_50s": P.LEADERS_GE_50S,
    "chains_ge_30s": {str(n): count for n, count in P.CHAINS_GE_30S.items()},
    "where": "Shi et al. Sec. 4.2.2 (NGSIM I-80 4:00-4:15 pm, lane 2, raw NGSIM file)",
})


def data_summary() -> dict[str, Any]:
    """Counts per split and source of the shipped slice (pairs, leaders >= 30 s and >= 50 s,
    chains of 3..6+ vehicles >= 30 s, lanes) beside the paper's (Sec. 4.2.2), and the split's
    rule (JSON-ready; `mixedplatoon data summary --json` prints it)."""
    from mixedplatoon.data import (
        SOURCES,
        SPLITS,
        chain_counts,
        shipped_chains,
        shipped_records,
        split_info,
    )

    rows = []
    for source in SOURCES:
        for split in SPLITS:
            recs = shipped_records(split, source)
            d = [r.duration_s for r in recs]
            counts = chain_counts(shipped_chains(split, source))
            rows.append({
                "source": source, "split": split, "pairs": len(recs),
                "leaders_ge_30s": sum(x >= MIN_LEADER_DURATION_S - 1e-9 for x in d),
                "leaders_ge_50s": sum(x >= 50 - 1e-9 for x in d),
                "chains_ge_30s": {str(k): counts.get(k, 0) for k in range(3, 7)}
                | {str(k): v for k, v in counts.items() if k > 6},
                "lanes": sorted({r.lane for r in recs if r.lane is not None}),
            })
    info = split_info()
    return {
        "rows": rows, "paper": dict(PAPER_COUNTS),
        "split": {"seed": info["seed"], "heldout_fraction": info["heldout_fraction"],
                  "rule": info["rule"], "n_groups": info["n_groups"]},
        "notes": [
            "leaders = pair leader trajectories (one per pair); chains count vehicles, leader "
            "included, sub-chains counted, >= 30 s of common frames",
            "source 'all' adds A and B, which are two reconstructions of the same vehicles: "
            "the same physical leader may be counted twice there",
        ],
    }


@dataclass(frozen=True)
class LeaderRow:
    """One shipped pair (or chain): its id, split, lane (None: unknown), first frame, length
    (s) and vehicles (leader included)."""

    id: str
    split: str
    lane: int | None
    start_frame: int
    duration_s: float
    n_vehicles: int


def list_leaders(split: Split = "all", source: Source = "all", *, chains: bool = False,
                 min_duration_s: float = 0.0) -> tuple[LeaderRow, ...]:
    """The shipped pairs (``chains``: the chains) of a split and source at least
    ``min_duration_s`` long."""
    from mixedplatoon.data import shipped_chains, shipped_records, split_of

    if chains:
        return tuple(LeaderRow(c.id, split_of(c.records[0].id), c.records[0].lane,
                               int(c.start_frame), float(c.duration_s), int(c.n_vehicles))
                     for c in shipped_chains(split, source) if c.duration_s >= min_duration_s)
    return tuple(LeaderRow(r.id, split_of(r.id), r.lane, int(r.start_frame),
                           float(r.duration_s), 2)
                 for r in shipped_records(split, source) if r.duration_s >= min_duration_s)


def export_file_name(platoon_id: str) -> str:
    """A portable file name for a leader id: only letters, digits, '.', '_' and '-'
    (ids of synthetic leaders carry '?', '&' and '=')."""
    import re

    return re.sub(r"[^A-Za-z0-9._-]+", "_", platoon_id).strip("_") + ".csv"


def export_leaders(spec: str, out_dir: str | Path) -> tuple[Path, ...]:
    """Write the leaders of ``spec`` (a shipped id, train/heldout, a synthetic spec, a path)
    as plain pair CSVs in ``out_dir``; returns the files."""
    from mixedplatoon.data import resolve_leaders, write_plain

    platoons = resolve_leaders(spec)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = [export_file_name(p.id) for p in platoons]
    if len(set(names)) != len(names):
        names = [f"{i:04d}_{n}" for i, n in enumerate(names)]
    for p, name in zip(platoons, names, strict=True):
        write_plain(p, out / name)
    return tuple(out / n for n in names)


def build_data_slice(shared_dir: str | Path, out_dir: str | Path | None = None
                     ) -> dict[str, Any]:
    """Rebuild the shipped data slice and split from an NGSIM folder (``shared_dir``, its
    data/ or its data/ngsim/ folder): writes ngsim_slice.npz and split.json into ``out_dir``
    (default: the package's resources/); returns what was built."""
    from mixedplatoon.data import build_shipped_slice

    return dict(build_shipped_slice(str(shared_dir), out_dir))


@dataclass(frozen=True)
class DataCheck:
    """What a trajectory file gives: its format, the pieces read (with a recorded follower),
    their shortest and longest length (s) and the pieces dropped, with why."""

    path: str
    format: str
    n_pieces: int
    n_with_follower: int
    min_duration_s: float
    max_duration_s: float
    dropped: tuple[tuple[str, str], ...]

    def summary(self) -> str:
        """The lines `mixedplatoon data check FILE` prints."""
        lines = [f"{self.path}: format {self.format}; {self.n_pieces} piece(s) "
                 f"({self.n_with_follower} with a recorded follower), duration "
                 f"{self.min_duration_s:.1f}-{self.max_duration_s:.1f} s"]
        lines += [f"dropped {rid}: {why}" for rid, why in self.dropped]
        return "\n".join(lines)


def check_data_file(path: str | Path, units: Units = "m") -> DataCheck:
    """Load ``path`` in any supported format (``units`` of a plain pair CSV), validate it and
    say what it gives; a file that cannot be read raises the data package's named error."""
    from mixedplatoon.data import detect_format, load_records

    kind = detect_format(str(path))
    res = load_records(str(path), units=units)
    d = [r.duration_s for r in res.records]
    dropped: Sequence[tuple[str, str]] = [(str(rid), str(why)) for rid, why in res.dropped]
    return DataCheck(str(path), str(kind), len(res.records),
                     sum(bool(r.has_follower) for r in res.records),
                     float(min(d, default=0)), float(max(d, default=0)), tuple(dropped))
