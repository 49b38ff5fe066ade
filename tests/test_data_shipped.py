"""The shipped slice, the split, chains, resolve_leaders and `mixedplatoon data`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mixedplatoon.data import shipped as S
from mixedplatoon.data import slice_io
from mixedplatoon.data.extract import chain_counts, find_chains
from mixedplatoon.data.model import DataError, leader_profiles
from mixedplatoon.data.records import integrated_gap_m

# a cut of the NGSIM source folder (tests/fixtures/make_ngsim_subset.py): a few set A pairs and
# set B files, and the first/last frames of every set A pair
NGSIM_SUBSET = Path(__file__).with_name("fixtures") / "ngsim_subset"


def test_slice_counts_and_sources():
    raw = slice_io.raw_shipped_records()
    assert sum(r.source == "A" for r in raw) == 133 and sum(r.source == "B" for r in raw) == 44
    a, b = S.shipped_records("all", "A"), S.shipped_records("all", "B")
    # the end-effect trim (4 s + 4 s on set A) leaves the 15.6 s piece A:398-390:1 below the
    # 10 s minimum piece length: it is the one record dropped
    assert len(a) == 132 and len(b) == 44
    assert {r.id for r in raw} - {r.id for r in a + b} == {"A:398-390:1"}
    assert {r.lane for r in a} == {1, 2, 3}
    assert all(r.has_follower and r.duration_s >= 10 for r in a + b)
    assert len(S.shipped_records("train")) + len(S.shipped_records("heldout")) == 176


def test_leader_replay_reproduces_tracks():
    ps = S.shipped_platoons("all", "A")
    lp = leader_profiles(ps)
    for i in (0, 57, len(ps) - 1):
        n = ps[i].n_samples
        np.testing.assert_allclose(lp.position_m[i, :n], ps[i].leader.position_m, atol=1e-9)
        np.testing.assert_allclose(lp.speed_mps[i, :n], ps[i].leader.speed_mps)
        np.testing.assert_allclose(lp.accel_mps2[i, : n - 1], ps[i].leader.accel_mps2[:-1],
                                   atol=1e-9)


def test_integrated_gap_close_to_recorded_and_positive():
    """Set A: speed-driven positions stay within 5 cm of the recorded gap (docs/data.md)."""
    recs = {r.id: r for r in S.shipped_records("all", "A")}
    worst = 0.0
    for p in S.shipped_platoons("all", "A"):
        g = integrated_gap_m(p)
        assert g.min() > 0
        worst = max(worst, float(np.abs(g - recs[p.id].recorded_gap_m()).max()))
    assert worst < 0.06


def test_split_has_no_leak_and_is_reproducible():
    info = S.split_info()
    train, held = set(info["train"]), set(info["heldout"])
    assert not train & held
    vt = {v for r in S.shipped_records("train") for v in (r.leader_id, r.follower_id)}
    vh = {v for r in S.shipped_records("heldout") for v in (r.leader_id, r.follower_id)}
    assert not vt & vh
    assert 0.25 <= len(held) / (len(train) + len(held)) < 0.35
    raw = list(slice_io.raw_shipped_records())  # the split is made on the records as built
    again = S.make_split(raw)
    assert again["train"] == info["train"] and again["heldout"] == info["heldout"]
    assert S.make_split(raw, seed=7)["heldout"] != info["heldout"]
    up = info["set_b_upstream_split"]
    assert sum(v == "test" for v in up.values()) == 6 and len(up) == 44


def _brute_chains(records, k, min_frames=300):
    """Independent count: k-vehicle chains by explicit frame-set intersection."""
    recs = [r for r in records if r.has_follower]
    frames = {r.id: set(r.frames.tolist()) for r in recs}
    paths = [([r], frames[r.id]) for r in recs]
    for _ in range(k - 2):
        paths = [(p + [q], common & frames[q.id]) for p, common in paths for q in recs
                 if q.leader_id == p[-1].follower_id and q.lane == p[-1].lane
                 and len(common & frames[q.id]) - 1 >= min_frames]
    return len(paths)


def test_chain_counts_match_brute_force():
    recs = S.shipped_records("all", "A")
    counts = chain_counts(find_chains(recs))
    assert counts == {k: _brute_chains(recs, k) for k in (3, 4, 5, 6)} | {}
    assert counts[3] > counts[4] > 0
    assert _brute_chains(recs, 7) == 0 and 7 not in counts


def test_longest_chain_is_held_out():
    info = S.split_info()
    (c,) = [c for c in S.shipped_chains("all", "A") if c.n_vehicles == 6]
    assert info["heldout_first"]["longest_chain_vehicles"] == 6
    assert set(c.vehicle_ids) <= set(info["heldout_first"]["vehicles"])
    assert all(S.split_of(r.id) == "heldout" for r in c.records)


def test_chains_are_inside_one_split():
    for c in S.shipped_chains("train") + S.shipped_chains("heldout"):
        assert len({S.split_of(r.id) for r in c.records}) == 1
    n_all = len(S.shipped_chains("all", "A"))
    assert len(S.shipped_chains("train", "A")) + len(S.shipped_chains("heldout", "A")) == n_all


def test_chain_platoon_matches_its_pairs():
    (c,) = [c for c in S.shipped_chains("all", "A") if c.n_vehicles == 6]
    p = c.to_platoon()
    assert len(p.vehicles) == 6 and p.duration_s >= 30
    r1 = c.records[1]
    lo = c.start_frame - r1.start_frame
    np.testing.assert_allclose(p.vehicles[2].speed_mps, r1.follower_speed_mps[lo:lo + p.n_samples])
    assert p.vehicles[2].position_m[0] == r1.follower_position_m[lo]
    assert all(integrated_gap_m(p, i).min() > 0 for i in range(1, 6))


def test_api_leaders_and_resolve(tmp_path):
    tr = S.training_leaders(50.0)
    assert tr and all(p.duration_s >= 50 and S.split_of(p.id) == "train" for p in tr)
    assert len(S.heldout_leaders(30.0, source="A")) == sum(
        r.duration_s >= 30 for r in S.shipped_records("heldout", "A"))
    assert len(S.resolve_leaders("heldout:A")) == len(S.shipped_records("heldout", "A"))
    one = S.shipped_records("train", "B")[0]
    (p,) = S.resolve_leaders(one.id)
    assert p.id == one.id and len(p.vehicles) == 2
    cid = S.shipped_chains("train", "A")[0].id
    assert S.resolve_leaders(cid)[0].id == cid
    with pytest.raises(DataError, match="no shipped pair 'A:1-2'"):
        S.resolve_leaders("A:1-2")
    from mixedplatoon.data.plain import write_plain

    write_plain(p, tmp_path / "mine.csv")
    got = S.resolve_leaders(f"{tmp_path / 'mine.csv'},{one.id}")
    assert [g.id for g in got] == ["user:mine", one.id]
    syn = S.resolve_leaders("synthetic:brake")
    assert syn[0].source == "synthetic"
    with pytest.raises(DataError, match="no trajectory of >= 999"):
        S.resolve_leaders("train", min_duration_s=999)


def test_cli_summary_json_and_list():
    from mixedplatoon.commands.data import command

    r = CliRunner().invoke(command, ["summary", "--json"])
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    rows = {(x["source"], x["split"]): x for x in data["rows"]}
    assert rows[("A", "all")]["pairs"] == 132  # 133 built, one below 10 s after the trim
    assert rows[("A", "train")]["pairs"] + rows[("A", "heldout")]["pairs"] == 132
    assert rows[("A", "all")]["chains_ge_30s"]["6"] == 1
    assert data["paper"]["leaders_ge_30s"] == 333
    r = CliRunner().invoke(command, ["summary"])
    assert r.exit_code == 0 and "paper" in r.output
    r = CliRunner().invoke(command, ["list", "--split", "heldout", "--source", "B"])
    assert r.exit_code == 0 and len(r.output.strip().splitlines()) == 1 + 10


def test_cli_export_and_check(tmp_path):
    from mixedplatoon.commands.data import command

    rid = S.shipped_records("heldout", "A")[0].id
    r = CliRunner().invoke(command, ["export", rid, str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    (f,) = list((tmp_path / "out").glob("*.csv"))
    r = CliRunner().invoke(command, ["check", str(f)])
    assert r.exit_code == 0 and "format plain; 1 piece(s) (1 with a recorded follower)" in r.output
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,leader_position_m\n0,1\n")
    r = CliRunner().invoke(command, ["check", str(bad)])
    assert r.exit_code != 0 and "bad.csv: format not recognised" in r.output


def test_source_files_rebuild_the_shipped_records(tmp_path):
    """build-slice on a cut of the source folder gives the shipped records of the same ids,
    sample for sample (parsing and unit conversion only: exact on any machine)."""
    from mixedplatoon.data.build_slice import build

    out = build(NGSIM_SUBSET, tmp_path)
    assert out["n_A"] == 6 and out["n_B"] == 3 and out["dropped"] == []
    rebuilt = slice_io.read_slice(tmp_path / slice_io.SLICE_NAME)
    shipped = {r.id: r for r in slice_io.raw_shipped_records()}  # before the end-effect trim
    assert {r.source for r in rebuilt} == {"A", "B"}
    for a in rebuilt:
        b = shipped[a.id]
        fields = ("source", "lane", "start_frame", "leader_id", "leader_length_m",
                  "follower_id", "follower_length_m", "upstream_split")
        assert [getattr(a, f) for f in fields] == [getattr(b, f) for f in fields], a.id
        for name in ("follower_speed_mps", "follower_position_m", "leader_speed_mps",
                     "leader_position_m"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=a.id)


def test_split_of_the_shipped_records_is_the_shipped_split():
    assert S.make_split(slice_io.raw_shipped_records()) == S.split_info()


def test_spec_quick_chain_count_on_unfiltered_set_a():
    """docs/spec.md §9's quick count (58/23/4/1) is reproduced on all 142 pairs when, like the quick
    count, classes are kept and each pair spans its first..last frame (gaps ignored)."""
    import pandas as pd

    from mixedplatoon.data.records import PairRecord

    d = pd.read_csv(NGSIM_SUBSET / "set_a_pair_extents.csv")
    g = d.groupby("pair_id", observed=True).agg(
        f=("vehicle_id", "first"), l=("preceding", "first"), lane=("lane_id", "first"),
        lo=("frame_id", "min"), hi=("frame_id", "max"))
    recs = [PairRecord(k, "A", int(r.lane), int(r.lo), str(r.l), np.zeros(int(r.hi - r.lo) + 1),
                       np.zeros(int(r.hi - r.lo) + 1), 4.5, str(r.f), np.zeros(1), np.zeros(1),
                       4.5) for k, r in g.iterrows()]
    assert len(recs) == 142
    assert chain_counts(find_chains(recs)) == {3: 58, 4: 23, 5: 4, 6: 1}


def test_load_any_reads_a_slice_file():
    from importlib import resources

    from mixedplatoon.data.detect import load_any

    with resources.as_file(resources.files("mixedplatoon.resources").joinpath(
            slice_io.SLICE_NAME)) as p:
        ps = load_any(p)
    assert len(slice_io.raw_shipped_records()) == 177
    # trimmed at load like the shipped data: the same records, the same samples
    assert [p.id for p in ps] == [r.id for r in S.shipped_records()]
    assert all(p.n_samples == r.n_samples for p, r in zip(ps, S.shipped_records(), strict=True))
