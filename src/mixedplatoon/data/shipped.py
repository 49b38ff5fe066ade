"""The data shipped inside the package, its fixed train/held-out split, and the public API.

resources/ngsim_slice.npz holds the validated records of set A (lanes 1-3, cars only) and set B
(all 44 pairs) in SI, as recorded (positions and speeds; tracks are derived by the consistency
rule of records.py when platoons are built). resources/split.json holds the split. Both are
rebuilt from the shared data by ``mixedplatoon data build-slice SHARED_DIR``.
Nothing here reads the shared NGSIM folder.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from mixedplatoon.data.extract import Chain, find_chains, vehicle_groups
from mixedplatoon.data.model import DataError, FieldPlatoon
from mixedplatoon.data.records import PairRecord, record_to_platoon
from mixedplatoon.units import MIN_LEADER_DURATION_S

SLICE_NAME = "ngsim_slice.npz"
SPLIT_NAME = "split.json"
SPLITS = ("train", "heldout", "all")
SOURCES = ("A", "B", "all")
SPLIT_SEED = 42
HELDOUT_FRACTION = 0.25
SPLIT_RULE = (
    "connected vehicle groups: nodes are NGSIM Vehicle_IDs of sets A and B together, edges are "
    "pairs (leader, follower). The group(s) holding the longest set-A chain (>= 30 s common "
    "frames) go to 'heldout' first, so that the longest recorded field platoon is evaluated on "
    "held-out data; then the other groups, shuffled with numpy default_rng(seed), are taken in "
    "that order into 'heldout' until it holds >= heldout_fraction of all pairs; the rest is "
    "'train'. A chain lies inside one group, so no vehicle, pair or chain is in both splits."
)


# ----------------------------------------------------------------------------- slice file I/O
def write_slice(records: Sequence[PairRecord], path, meta: dict | None = None) -> Path:
    path = Path(path)
    n = np.array([r.n_samples for r in records], dtype=np.int64)
    nan = [np.full(r.n_samples, np.nan) for r in records]
    info = [dict(id=r.id, source=r.source, lane=r.lane, start_frame=r.start_frame,
                 leader_id=r.leader_id, leader_length_m=r.leader_length_m,
                 follower_id=r.follower_id, follower_length_m=r.follower_length_m,
                 upstream_split=r.upstream_split, dt_s=r.dt_s) for r in records]
    np.savez_compressed(
        path,
        n_samples=n,
        leader_position_m=np.concatenate([r.leader_position_m for r in records]),
        leader_speed_mps=np.concatenate([r.leader_speed_mps for r in records]),
        follower_position_m=np.concatenate(
            [r.follower_position_m if r.has_follower else e for r, e in zip(records, nan,
                                                                            strict=True)]),
        follower_speed_mps=np.concatenate(
            [r.follower_speed_mps if r.has_follower else e for r, e in zip(records, nan,
                                                                           strict=True)]),
        records=np.array(json.dumps(info)),
        meta=np.array(json.dumps(meta or {})),
    )
    return path


def read_slice(path) -> list[PairRecord]:
    try:
        z = np.load(path, allow_pickle=False)
        info = json.loads(str(z["records"]))
        n = z["n_samples"]
        arrays = {k: np.split(z[k], np.cumsum(n)[:-1]) for k in (
            "leader_position_m", "leader_speed_mps", "follower_position_m", "follower_speed_mps")}
    except (OSError, KeyError, ValueError) as exc:
        raise DataError(f"{path}: not a mixedplatoon data slice: {exc}") from exc
    out = []
    for i, d in enumerate(info):
        has_f = d["follower_id"] is not None
        out.append(PairRecord(
            d["id"], d["source"], d["lane"], int(d["start_frame"]), d["leader_id"],
            arrays["leader_position_m"][i], arrays["leader_speed_mps"][i],
            float(d["leader_length_m"]),
            d["follower_id"], arrays["follower_position_m"][i] if has_f else None,
            arrays["follower_speed_mps"][i] if has_f else None,
            d["follower_length_m"], d["upstream_split"], float(d["dt_s"]),
        ))
    return out


def make_split(records: Sequence[PairRecord], seed: int = SPLIT_SEED,
               heldout_fraction: float = HELDOUT_FRACTION) -> dict:
    """The group split (SPLIT_RULE) of the given records, as the dict stored in split.json."""
    groups = vehicle_groups(records)
    group_of = {v: gi for gi, g in enumerate(groups) for v in g}
    pairs_in = np.zeros(len(groups), dtype=int)
    for r in records:
        pairs_in[group_of[r.leader_id]] += 1
    chains_a = find_chains([r for r in records if r.source == "A"])
    longest = max((c.n_vehicles for c in chains_a), default=0)
    first = sorted({group_of[c.records[0].leader_id] for c in chains_a
                    if c.n_vehicles == longest})
    rest = [int(g) for g in np.random.default_rng(seed).permutation(len(groups))
            if int(g) not in first]
    order = first + rest
    target = heldout_fraction * len(records)
    held, count = set(), 0
    for gi in order:
        if count >= target:
            break
        held.add(int(gi))
        count += int(pairs_in[gi])
    split: dict[str, list[str]] = {"train": [], "heldout": []}
    for r in records:
        split["heldout" if group_of[r.leader_id] in held else "train"].append(r.id)
    return {
        "seed": seed, "heldout_fraction": heldout_fraction, "rule": SPLIT_RULE,
        "n_groups": len(groups), "n_heldout_groups": len(held),
        "heldout_first": {"longest_chain_vehicles": longest,
                          "vehicles": sorted((v for g in first for v in groups[g]), key=int)},
        "train": sorted(split["train"]), "heldout": sorted(split["heldout"]),
        "set_b_upstream_split": {r.id: r.upstream_split for r in records
                                 if r.source == "B" and r.upstream_split},
    }


# ---------------------------------------------------------------------------- shipped access
def _resource(name: str):
    return resources.files("mixedplatoon.resources").joinpath(name)


@lru_cache(maxsize=1)
def _shipped_records() -> tuple[PairRecord, ...]:
    res = _resource(SLICE_NAME)
    if not res.is_file():
        raise FileNotFoundError(
            f"the shipped data slice resources/{SLICE_NAME} is missing: rebuild it with "
            "`mixedplatoon data build-slice SHARED_DIR`")
    with resources.as_file(res) as p:
        return tuple(read_slice(p))


@lru_cache(maxsize=1)
def split_info() -> dict:
    return json.loads(_resource(SPLIT_NAME).read_text())


def _check(split: str, source: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}: use one of {', '.join(SPLITS)}")
    if source not in SOURCES:
        raise ValueError(f"unknown source {source!r}: use one of {', '.join(SOURCES)}")


def split_of(record_id: str) -> str:
    info = split_info()
    if record_id in set(info["heldout"]):
        return "heldout"
    if record_id in set(info["train"]):
        return "train"
    raise KeyError(f"{record_id!r} is not a shipped pair id")


def shipped_records(split: str = "all", source: str = "all") -> list[PairRecord]:
    _check(split, source)
    keep = None if split == "all" else set(split_info()[split])
    return [r for r in _shipped_records()
            if (source == "all" or r.source == source) and (keep is None or r.id in keep)]


def shipped_platoons(split: str = "all", source: str = "all",
                     min_duration_s: float = 0.0) -> list[FieldPlatoon]:
    """Pairs (leader + recorded follower) of the shipped data, one FieldPlatoon per pair."""
    return [record_to_platoon(r) for r in shipped_records(split, source)
            if r.duration_s >= min_duration_s - 1e-9]


def training_leaders(min_duration_s: float = MIN_LEADER_DURATION_S,
                     source: str = "all") -> list[FieldPlatoon]:
    """Training-split pairs of at least min_duration_s (use .leader; the follower is kept)."""
    return shipped_platoons("train", source, min_duration_s)


def heldout_leaders(min_duration_s: float = MIN_LEADER_DURATION_S,
                    source: str = "all") -> list[FieldPlatoon]:
    """Held-out pairs of at least min_duration_s: never for training or tuning."""
    return shipped_platoons("heldout", source, min_duration_s)


def shipped_chains(split: str = "all", source: str = "all",
                   min_common_s: float = MIN_LEADER_DURATION_S, min_vehicles: int = 3,
                   max_vehicles: int | None = None) -> list[Chain]:
    _check(split, source)
    out: list[Chain] = []
    for src in (("A", "B") if source == "all" else (source,)):
        out += find_chains(shipped_records(split, src), min_common_s, min_vehicles,
                           max_vehicles)
    return out


def chains(split: str = "all", source: str = "all", min_vehicles: int = 3,
           max_vehicles: int | None = None,
           min_common_s: float = MIN_LEADER_DURATION_S) -> list[FieldPlatoon]:
    """Field platoons of chained pairs (leader + n recorded followers), sub-chains included."""
    return [c.to_platoon() for c in shipped_chains(split, source, min_common_s, min_vehicles,
                                                   max_vehicles)]


def resolve_leaders(spec: str, min_duration_s: float | None = None) -> list[FieldPlatoon]:
    """Leaders from a spec:
    - 'synthetic:<name>' -> mixedplatoon.data.synthetic.synthetic_leader(spec);
    - 'train' / 'heldout' / 'all', optionally ':A' / ':B' (e.g. 'heldout:A') -> shipped pairs;
    - a shipped pair id ('A:1003-996') or chain id ('A:chain:...@frame');
    - a path to a file or directory in any supported format (loaders.load_any);
    - several specs joined by ',' (concatenated).
    min_duration_s filters the result (None: no filter)."""
    spec = spec.strip()
    if "," in spec:
        return [p for part in spec.split(",") if part.strip()
                for p in resolve_leaders(part, min_duration_s)]
    if spec.startswith("synthetic:"):
        from mixedplatoon.data.synthetic import synthetic_leader

        got = synthetic_leader(spec)
        out: list[FieldPlatoon] = [got] if isinstance(got, FieldPlatoon) else list(got)
    else:
        head, _, tail = spec.partition(":")
        if head in SPLITS and tail in ("", *SOURCES):
            out = shipped_platoons(head, tail or "all")
        elif ":chain:" in spec:
            chain = [c for c in shipped_chains() if c.id == spec]
            if not chain:
                raise DataError(f"no shipped chain {spec!r} (see `mixedplatoon data list "
                                f"--chains`)")
            out = [chain[0].to_platoon()]
        elif head in ("A", "B") and tail and not Path(spec).exists():
            found = [r for r in _shipped_records() if r.id == spec]
            if not found:
                raise DataError(f"no shipped pair {spec!r} (see `mixedplatoon data list`)")
            out = [record_to_platoon(found[0])]
        else:
            from mixedplatoon.data.loaders import load_any

            out = load_any(spec)
    if min_duration_s is not None:
        out = [p for p in out if p.duration_s >= min_duration_s - 1e-9]
    if not out:
        raise DataError(f"leader spec {spec!r} gives no trajectory"
                        + (f" of >= {min_duration_s:g} s" if min_duration_s else ""))
    return out
