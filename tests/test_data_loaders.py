"""Loaders of every format on small files written into tmp_path, and the consistency rule."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mixedplatoon.data.detect import detect_format, load_any
from mixedplatoon.data.model import DataError, leader_profiles
from mixedplatoon.data.plain import load_plain, write_plain
from mixedplatoon.data.raw_ngsim import load_raw_ngsim, raw_ngsim_records
from mixedplatoon.data.records import consistent_track
from mixedplatoon.data.set_a import load_set_a, set_a_records
from mixedplatoon.data.set_b import load_set_b, set_b_records
from mixedplatoon.units import FT_M

DT = 0.1


def const_accel(n, v0, a, x0=0.0):
    """Exact trapezoid positions of a constant-acceleration motion (independent of the code)."""
    t = np.arange(n) * DT
    return x0 + v0 * t + 0.5 * a * t**2, v0 + a * t


def set_a_frame(pair_id, fid, lid, frames, xf, vf, xl, vl, lane=2, fcls=2, lcls=2,
                flen=4.5, llen=4.8):
    n = len(frames)
    return pd.DataFrame({
        "pair_id": pair_id, "time": np.arange(n) * DT, "duration": (n - 1) * DT,
        "vehicle_id": fid, "frame_id": frames, "local_x": 5.0, "local_y": xf,
        "v_length": flen, "v_width": 1.8, "v_class": fcls, "v_vel": vf, "v_acc": 0.0,
        "lane_id": lane, "preceding": lid, "space_headway": xl - xf, "time_headway": 1.0,
        "preceding_local_y": xl, "preceding_length": llen, "preceding_width": 1.9,
        "preceding_class": lcls, "preceding_vel": vl, "preceding_acc": 0.0,
    })


def test_plain_roundtrip_and_consistency_rule(tmp_path):
    xl, vl = const_accel(201, 8.0, 0.5, x0=100.0)
    xf, vf = const_accel(201, 8.0, 0.4, x0=80.0)
    df = pd.DataFrame({"time_s": np.arange(201) * DT, "leader_position_m": xl,
                       "leader_speed_mps": vl, "leader_accel_mps2": 0.5,
                       "leader_length_m": 4.8, "follower_position_m": xf,
                       "follower_speed_mps": vf})
    df.to_csv(tmp_path / "pair.csv", index=False)
    (p,) = load_plain(tmp_path / "pair.csv")
    assert p.source == "user" and len(p.vehicles) == 2 and p.duration_s == pytest.approx(20.0)
    # constant acceleration: the ballistic rule reproduces x0 + v0 t + a t^2 / 2 exactly
    np.testing.assert_allclose(p.leader.position_m, xl, atol=1e-9)
    np.testing.assert_allclose(p.followers[0].position_m, xf, atol=1e-9)
    np.testing.assert_allclose(p.leader.accel_mps2[:-1], 0.5, atol=1e-9)
    assert p.leader.accel_mps2[-1] == 0.0
    assert p.followers[0].length_m == pytest.approx(4.572)
    # the simulator's replay reproduces the track
    lp = leader_profiles([p])
    np.testing.assert_allclose(lp.position_m[0], p.leader.position_m, atol=1e-12)
    np.testing.assert_allclose(lp.accel_mps2[0], p.leader.accel_mps2, atol=1e-12)
    # write_plain -> load_plain is the identity on tracks
    write_plain(p, tmp_path / "again.csv")
    (q,) = load_any(tmp_path / "again.csv")
    np.testing.assert_allclose(q.leader.speed_mps, p.leader.speed_mps, atol=1e-6)
    np.testing.assert_allclose(q.followers[0].position_m, p.followers[0].position_m, atol=1e-5)


def test_directory_of_plain_files(tmp_path):
    for k, v0 in enumerate((5.0, 9.0)):
        x, v = const_accel(151, v0, 0.1)
        pd.DataFrame({"time_s": np.arange(151) * DT, "leader_position_m": x,
                      "leader_speed_mps": v, "leader_length_m": 4.0}).to_csv(
            tmp_path / f"lead{k}.csv", index=False)
    assert detect_format(tmp_path) == "plain-dir"
    ps = load_any(tmp_path)
    assert [p.id for p in ps] == ["user:lead0", "user:lead1"]
    assert ps[1].leader.speed_mps[0] == 9.0


def test_plain_leader_only(tmp_path):
    x, v = const_accel(101, 5.0, 0.0)
    pd.DataFrame({"time_s": 3.0 + np.arange(101) * DT, "leader_position_m": x,
                  "leader_speed_mps": v, "leader_length_m": 5.0}).to_csv(
        tmp_path / "lead.csv", index=False)
    (p,) = load_any(tmp_path / "lead.csv")
    assert len(p.vehicles) == 1 and p.followers == () and p.leader.length_m == 5.0


def test_set_a_cars_gap_split_and_overlap(tmp_path):
    n = 400
    xl, vl = const_accel(n, 7.0, 0.0, x0=50.0)
    xf, vf = const_accel(n, 7.0, 0.0, x0=30.0)
    frames = 1000 + np.arange(n)
    good = set_a_frame("11-10", 11, 10, frames, xf, vf, xl, vl)
    frames_gap = np.r_[2000 + np.arange(200), 2202 + np.arange(200)]  # one 2-frame step
    split = set_a_frame("21-20", 21, 20, frames_gap, xf, vf, xl, vl, lane=3)
    truck = set_a_frame("31-30", 31, 30, frames, xf, vf, xl, vl, lcls=3)
    overlap = set_a_frame("41-40", 41, 40, frames, xf, vf, xf + 4.0, vf)  # gap = 4 - 4.8 < 0
    df = pd.concat([good, split, truck, overlap]).sample(frac=1.0, random_state=0)  # shuffled
    df.to_csv(tmp_path / "a.csv.gz", index=False)
    res = set_a_records(tmp_path / "a.csv.gz")
    ids = sorted(r.id for r in res.records)
    assert ids == ["A:11-10", "A:21-20:0", "A:21-20:1"]
    dropped = dict(res.dropped)
    assert "class" in dropped["A:31-30"] and "gap <= 0" in dropped["A:41-40"]
    r = {x.id: x for x in res.records}
    assert r["A:21-20:1"].start_frame == 2202 and r["A:21-20:1"].n_samples == 200
    assert r["A:11-10"].lane == 2 and r["A:11-10"].leader_id == "10"
    # lanes filter and truck inclusion
    assert {x.id for x in set_a_records(tmp_path / "a.csv.gz", lanes=[3]).records} == {
        "A:21-20:0", "A:21-20:1"}
    assert "A:31-30" in {x.id for x in set_a_records(tmp_path / "a.csv.gz",
                                                     cars_only=False).records}
    # min segment length: 200-sample pieces (19.9 s) drop at 25 s
    assert [x.id for x in set_a_records(tmp_path / "a.csv.gz", min_segment_s=25).records] == [
        "A:11-10"]
    # parquet gives the same
    df.to_parquet(tmp_path / "a.parquet")
    assert detect_format(tmp_path / "a.parquet") == "A"
    assert [p.id for p in load_set_a(tmp_path / "a.parquet")] == [
        p.id for p in load_set_a(tmp_path / "a.csv.gz")]


def _write_b_pair(path, t0, xf_ft, vf_ft, xl_ft, vl_ft, llen_ft=15.0):
    n = len(xf_ft)
    pd.DataFrame({"t": t0 + np.arange(n) * DT, "x_follower": xf_ft, "v_follower": vf_ft,
                  "a_follower": 0.0, "x_leader": xl_ft, "v_leader": vl_ft, "a_leader": 0.0,
                  "leader_length": llen_ft, "spacing": xl_ft - xf_ft - llen_ft,
                  "dv": vf_ft - vl_ft}).to_csv(path, index=False)


def test_set_b_with_and_without_manifest(tmp_path):
    d = tmp_path / "b"
    (d / "train").mkdir(parents=True)
    (d / "test").mkdir()
    x1, v1 = const_accel(300, 30.0, 0.0, x0=200.0)  # ft, ft/s
    x2, v2 = x1 - 60.0, v1
    x3, v3 = x2 - 55.0, v2
    _write_b_pair(d / "train" / "ngsim_x_f2_l1_00001.csv", 12.0, x2, v2, x1, v1, 14.0)
    _write_b_pair(d / "test" / "ngsim_x_f3_l2_00002.csv", 12.0, x3, v3, x2, v2, 16.0)
    res = set_b_records(d)
    r = {x.id: x for x in res.records}
    assert set(r) == {"B:2-1", "B:3-2"}
    np.testing.assert_allclose(r["B:2-1"].leader_speed_mps, 30.0 * FT_M)
    np.testing.assert_allclose(r["B:2-1"].leader_position_m, x1 * FT_M)
    assert r["B:2-1"].leader_length_m == pytest.approx(14.0 * FT_M)
    assert r["B:2-1"].follower_length_m == pytest.approx(16.0 * FT_M)  # vehicle 2 leads B:3-2
    assert r["B:3-2"].follower_length_m == pytest.approx(4.572)  # unknown: default
    assert r["B:2-1"].start_frame == 120
    assert r["B:2-1"].upstream_split == "train" and r["B:3-2"].upstream_split == "test"
    pd.DataFrame({"follower": [2], "leader": [1], "lane": [4], "split": ["train"],
                  "path": ["train/ngsim_x_f2_l1_00001.csv"]}).to_csv(d / "manifest.csv",
                                                                     index=False)
    (p,) = load_set_b(d)
    assert p.id == "B:2-1" and p.lane == 4 and p.source == "B"
    assert detect_format(d) == "B"
    assert detect_format(d / "test" / "ngsim_x_f3_l2_00002.csv") == "B"
    (q,) = load_any(d / "test" / "ngsim_x_f3_l2_00002.csv")
    assert q.id == "B:3-2"


def _raw_rows(vid, frames, y_ft, v_ft, lane, pre, cls=2, length_ft=15.0):
    n = len(frames)
    return pd.DataFrame({
        "Vehicle_ID": vid, "Frame_ID": frames, "Total_Frames": n,
        "Global_Time": 1113433135300 + frames * 100, "Local_X": 6.0 + 12 * (lane - 1),
        "Local_Y": y_ft, "Global_X": 6042000.0, "Global_Y": 2133000.0 + y_ft,
        "v_Length": length_ft, "v_Width": 6.0, "v_Class": cls, "v_Vel": v_ft, "v_Acc": 0.0,
        "Lane_ID": lane, "Preceding": pre, "Following": 0, "Space_Headway": 0.0,
        "Time_Headway": 0.0})


def test_raw_ngsim_from_set_b_pairs(tmp_path):
    """A raw NGSIM file generated from two set-B-like pairs in feet, plus distractors."""
    rng = np.random.default_rng(0)
    n = 400
    frames = 500 + np.arange(n)
    v1 = 25.0 + np.cumsum(rng.normal(0, 0.2, n))  # ft/s
    y1 = 300.0 + np.concatenate([[0], np.cumsum((v1[1:] + v1[:-1]) * 0.05)])
    y2, v2 = y1 - 50.0, v1 * 0.98
    y3, v3 = y2 - 45.0, v2
    rows = [
        _raw_rows(1, frames, y1, v1, 2, 0),
        _raw_rows(2, frames, y2, v2, 2, 1),
        _raw_rows(3, frames, y3, v3, 2, 2),
        _raw_rows(4, frames, y3 - 40.0, v3, 2, 3, cls=3, length_ft=40.0),  # truck follower
        _raw_rows(5, frames, y2 + 3.0, v2, 3, 1),  # "Preceding" 1 but in another lane
    ]
    gap_frames = np.r_[frames[:150], frames[152:]]  # vehicle 3 misses two frames
    rows[2] = rows[2][rows[2]["Frame_ID"].isin(gap_frames)]
    df = pd.concat(rows).sample(frac=1.0, random_state=1)
    df.to_csv(tmp_path / "trajectories.csv", index=False)
    assert detect_format(tmp_path / "trajectories.csv") == "raw"
    res = raw_ngsim_records(tmp_path / "trajectories.csv")
    r = {x.id: x for x in res.records}
    assert set(r) == {"raw:2-1", "raw:3-2:0", "raw:3-2:1"}
    a = r["raw:2-1"]
    np.testing.assert_allclose(a.leader_speed_mps, v1 * FT_M)
    np.testing.assert_allclose(a.follower_position_m, y2 * FT_M)
    assert a.lane == 2 and a.leader_length_m == pytest.approx(15 * FT_M)
    assert r["raw:3-2:1"].start_frame == 652
    # headerless whitespace .txt, the original NGSIM release
    df.to_csv(tmp_path / "trajectories.txt", index=False, header=False, sep=" ")
    assert detect_format(tmp_path / "trajectories.txt") == "raw"
    assert {p.id for p in load_raw_ngsim(tmp_path / "trajectories.txt")} == set(r)
    assert {p.id for p in load_any(tmp_path / "trajectories.txt")} == set(r)
    # trucks kept when asked
    assert "raw:4-3:0" in {x.id for x in raw_ngsim_records(tmp_path / "trajectories.csv",
                                                         cars_only=False).records}


def test_load_any_unknown_format_names_file(tmp_path):
    pd.DataFrame({"a": [1, 2], "b": [3, 4]}).to_csv(tmp_path / "x.csv", index=False)
    with pytest.raises(DataError, match=r"x\.csv.*format not recognised"):
        load_any(tmp_path / "x.csv")
    (tmp_path / "y.json").write_text("{}")
    with pytest.raises(DataError, match=r"y\.json.*unknown file type"):
        load_any(tmp_path / "y.json")
    with pytest.raises(DataError, match="no such file"):
        load_any(tmp_path / "missing.csv")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="empty"):
        load_any(tmp_path / "empty")


def test_consistent_track_rule():
    v = np.array([1.0, 2.0, 4.0, 4.0])
    tr = consistent_track("7", 10.0, v, 4.5)
    np.testing.assert_allclose(tr.position_m, [10.0, 10.15, 10.45, 10.85])
    np.testing.assert_allclose(tr.accel_mps2, [10.0, 20.0, 0.0, 0.0])
