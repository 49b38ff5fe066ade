"""Extraction from records: leaders of a minimum duration, chains of pairs, vehicle groups.

A chain is a sequence of pairs of one source and lane in which the follower of each pair is the
leader of the next (r_{j+1}.leader_id == r_j.follower_id); its common frames are the intersection
of the pairs' frame runs (each run is contiguous, so the intersection is one run). A chain of k
pairs is a field platoon of k + 1 vehicles (leader included). Every contiguous sub-chain with
enough common frames is counted too (a 4-vehicle chain contains two 3-vehicle chains).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

from mixedplatoon.data.model import FieldPlatoon
from mixedplatoon.data.records import PairRecord, consistent_track
from mixedplatoon.units import MIN_LEADER_DURATION_S


@dataclass(frozen=True)
class Chain:
    """k >= 2 linked pairs over their common frames [start_frame, end_frame] (inclusive)."""

    records: tuple[PairRecord, ...]
    start_frame: int
    end_frame: int

    @property
    def n_vehicles(self) -> int:
        return len(self.records) + 1

    @property
    def n_samples(self) -> int:
        return self.end_frame - self.start_frame + 1

    @property
    def duration_s(self) -> float:
        return (self.n_samples - 1) * self.records[0].dt_s

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        return (self.records[0].leader_id,) + tuple(r.follower()[0] for r in self.records)

    @property
    def id(self) -> str:
        r0 = self.records[0]
        return f"{r0.source}:chain:{'-'.join(self.vehicle_ids)}@{self.start_frame}"

    def to_platoon(self) -> FieldPlatoon:
        """Leader + recorded followers over the common frames (consistency rule: each vehicle's
        recorded speed, position integrated from its recorded position at the first frame)."""
        r0 = self.records[0]
        n = self.n_samples
        lo = self.start_frame - r0.start_frame
        tracks = [consistent_track(r0.leader_id, r0.leader_position_m[lo],
                                   r0.leader_speed_mps[lo:lo + n], r0.leader_length_m, r0.dt_s)]
        for r in self.records:
            lo = self.start_frame - r.start_frame
            fid, fx, fv, fl = r.follower()
            tracks.append(consistent_track(fid, fx[lo], fv[lo:lo + n], fl, r.dt_s))
        return FieldPlatoon(self.id, r0.source, tuple(tracks), r0.lane, self.start_frame,
                            r0.dt_s)


def find_chains(records: Sequence[PairRecord], min_common_s: float = MIN_LEADER_DURATION_S,
                min_vehicles: int = 3, max_vehicles: int | None = None) -> list[Chain]:
    """All chains (sub-chains included) with >= min_common_s of common frames.

    "min_common_s of common frames" means (n_common - 1) * dt >= min_common_s, the same duration
    rule as a pair's duration."""
    pairs = [r for r in records if r.has_follower]
    by_leader: dict[tuple, list[PairRecord]] = defaultdict(list)
    for r in pairs:
        by_leader[(r.source, r.lane, r.leader_id)].append(r)
    out: list[Chain] = []

    def extend(path: list[PairRecord], lo: int, hi: int) -> None:
        last = path[-1]
        if len(path) + 1 >= min_vehicles:
            out.append(Chain(tuple(path), lo, hi))
        if max_vehicles is not None and len(path) + 1 >= max_vehicles:
            return
        for nxt in by_leader.get((last.source, last.lane, last.follower_id), ()):
            if nxt in path:
                continue
            nlo = max(lo, nxt.start_frame)
            nhi = min(hi, nxt.start_frame + nxt.n_samples - 1)
            if (nhi - nlo) * nxt.dt_s >= min_common_s - 1e-9:
                extend(path + [nxt], nlo, nhi)

    for r in pairs:
        if r.duration_s >= min_common_s - 1e-9:
            extend([r], r.start_frame, r.start_frame + r.n_samples - 1)
    out.sort(key=lambda c: (c.n_vehicles, c.id))
    return out


def chain_counts(chains: Sequence[Chain]) -> dict[int, int]:
    counts: dict[int, int] = defaultdict(int)
    for c in chains:
        counts[c.n_vehicles] += 1
    return dict(sorted(counts.items()))


def vehicle_groups(records: Sequence[PairRecord]) -> list[set[str]]:
    """Connected components of the graph whose nodes are NGSIM vehicle ids and whose edges are
    pairs (leader, follower), over all sources: a vehicle seen in set A and set B is ONE node
    (both are reconstructions of the same I-80 period with the same Vehicle_IDs)."""
    parent: dict[str, str] = {}

    def find(x: str) -> str:
        while parent.setdefault(x, x) != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for r in records:
        a = find(r.leader_id)
        if r.has_follower:
            b = find(r.follower()[0])
            if a != b:
                parent[max(a, b)] = min(a, b)
    groups: dict[str, set[str]] = defaultdict(set)
    for x in list(parent):
        groups[find(x)].add(x)
    return sorted(groups.values(), key=lambda g: min(g, key=_id_key))


def _id_key(x: str) -> tuple[int, int, str]:
    return (0, int(x), "") if x.isdigit() else (1, 0, x)


def min_duration(platoons: Sequence[FieldPlatoon], min_duration_s: float) -> list[FieldPlatoon]:
    return [p for p in platoons if p.duration_s >= min_duration_s - 1e-9]
