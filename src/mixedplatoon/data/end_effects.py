"""End effects of the upstream smoothing, measured on the shipped records, and the trim at load.

EMD smoothing (set A) leaves acceleration spikes where a vehicle's trajectory starts or ends:
a pair's first seconds (the follower enters the section) and last seconds (the leader leaves).
Measurement (``measure``): acceleration a = diff(speed) / dt of every shipped record, pooled
per source and role (leader, follower); the RMS in each 1 s window counted from the record's
head and from its tail (windows 0..9), against the mid-record RMS (samples >= 10 s from either
end, records longer than 25 s).

Rule (``choose_trim``, docs/data.md "End effects"): at each end and for each role, the end
effect lasts until the first window k such that windows k and k + 1 both have an RMS within
``EXCESS_RATIO`` (1.5) times the role's mid-record RMS (two calm seconds in a row: one calm
window amid oscillating traffic is not the end of the effect, one lively window later on is
traffic, not smoothing); the trim at that end is the largest such k over the roles, in whole
seconds (at most 8 s). The lengths are chosen from the shipped data
each time they are needed (cheap), so they cannot go stale; they apply to every record of
that source (shipped or loaded from a file); raw NGSIM and plain files are not trimmed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from functools import lru_cache

import numpy as np

from mixedplatoon.data.records import PairRecord
from mixedplatoon.units import DT_S

WINDOW_S = 1.0
N_WINDOWS = 10  # windows examined from each end (10 s)
MID_MARGIN_S = 10.0  # mid-record: at least this far from either end
MID_MIN_DURATION_S = 25.0  # records that have a mid-record part
EXCESS_RATIO = 1.5
TRIMMED_SOURCES = ("A", "B")  # the smoothed reconstructions
ROLES = ("leader", "follower")


def _accels(records: Sequence[PairRecord], role: str) -> list[np.ndarray]:
    out = []
    for r in records:
        v = r.leader_speed_mps if role == "leader" else r.follower_speed_mps
        if v is not None and len(v) > 1:
            out.append(np.diff(v) / r.dt_s)
    return out


def _rms(parts: list[np.ndarray]) -> float:
    x = np.concatenate(parts) if parts else np.empty(0)
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def measure(records: Sequence[PairRecord], dt_s: float = DT_S) -> dict:
    """{role: {"mid": RMS, "head": [RMS of window k], "tail": [...], "n_records": n}} (m/s^2)."""
    w = int(round(WINDOW_S / dt_s))
    margin = int(round(MID_MARGIN_S / dt_s))
    out = {}
    for role in ROLES:
        acc = _accels(records, role)
        if not acc:
            continue
        long = [a for a in acc if len(a) * dt_s >= MID_MIN_DURATION_S]
        out[role] = {
            "n_records": len(acc),
            "mid": _rms([a[margin:len(a) - margin] for a in long]),
            "head": [_rms([a[k * w:(k + 1) * w] for a in acc]) for k in range(N_WINDOWS)],
            "tail": [_rms([a[len(a) - (k + 1) * w:len(a) - k * w] for a in acc])
                     for k in range(N_WINDOWS)],
        }
    return out


def choose_trim(measured: dict) -> dict[str, float]:
    """{"head_s", "tail_s"}: the rule of the module docstring applied to ``measure``'s output."""
    trim = {}
    for end in ("head", "tail"):
        k_end = 0
        for stats in measured.values():
            calm = [x <= EXCESS_RATIO * stats["mid"] for x in stats[end]]
            k = next((k for k in range(N_WINDOWS - 1) if calm[k] and calm[k + 1]),
                     N_WINDOWS - 2)
            k_end = max(k_end, k)
        trim[f"{end}_s"] = k_end * WINDOW_S
    return trim


@lru_cache(maxsize=1)
def shipped_trims() -> dict[str, dict[str, float]]:
    """{source: {"head_s", "tail_s"}} chosen by the rule on the shipped (untrimmed) records."""
    from mixedplatoon.data.slice_io import raw_shipped_records

    records = raw_shipped_records()
    return {s: choose_trim(measure([r for r in records if r.source == s]))
            for s in TRIMMED_SOURCES}


def trim_record(rec: PairRecord, head_s: float, tail_s: float,
                min_samples: int = 2) -> PairRecord | None:
    """The record without its first head_s and last tail_s seconds (None if too short)."""
    lo = int(round(head_s / rec.dt_s))
    hi = rec.n_samples - int(round(tail_s / rec.dt_s))
    if hi - lo < min_samples:
        return None
    if (lo, hi) == (0, rec.n_samples):
        return rec
    sl = slice(lo, hi)
    cut = {n: getattr(rec, n)[sl] for n in ("leader_position_m", "leader_speed_mps",
                                             "follower_position_m", "follower_speed_mps")
           if getattr(rec, n) is not None}
    return replace(rec, start_frame=rec.start_frame + lo, **cut)


def trim_ends(records: Sequence[PairRecord], trims: dict | None = None,
              min_samples: int = 2) -> list[PairRecord]:
    """Records of the smoothed sources trimmed by their source's lengths; others unchanged.
    Records left shorter than ``min_samples`` are dropped."""
    trims = shipped_trims() if trims is None else trims
    out = []
    for r in records:
        t = trims.get(r.source)
        got = r if t is None else trim_record(r, t["head_s"], t["tail_s"], min_samples)
        if got is not None:
            out.append(got)
    return out
