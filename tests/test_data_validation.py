"""Each validation error: a small bad file in tmp_path, a DataError naming file/column/row/value."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mixedplatoon.data.detect import load_any
from mixedplatoon.data.model import DataError
from mixedplatoon.data.plain import load_plain
from mixedplatoon.data.set_b import set_b_records
from mixedplatoon.data.validate import contiguous_segments

DT = 0.1
N = 200


def plain(**over) -> pd.DataFrame:
    t = np.arange(N) * DT
    v = 8.0 + 0.5 * np.sin(t / 3)
    x = 100.0 + np.concatenate([[0], np.cumsum((v[1:] + v[:-1]) * DT / 2)])
    df = pd.DataFrame({"time_s": t, "leader_position_m": x, "leader_speed_mps": v,
                       "leader_length_m": 4.8, "follower_position_m": x - 20.0,
                       "follower_speed_mps": v})
    for k, val in over.items():
        df[k] = val
    return df


def write(tmp_path, df, name="bad.csv"):
    p = tmp_path / name
    df.to_csv(p, index=False)
    return p


def test_good_file_loads(tmp_path):
    assert len(load_plain(write(tmp_path, plain(), "good.csv"))) == 1


def test_missing_column(tmp_path):
    p = write(tmp_path, plain().drop(columns=["leader_speed_mps"]))
    with pytest.raises(DataError, match=r"bad\.csv: missing column\(s\) 'leader_speed_mps'"):
        load_plain(p)


def test_half_follower_columns(tmp_path):
    p = write(tmp_path, plain().drop(columns=["follower_speed_mps"]))
    with pytest.raises(DataError, match=r"bad\.csv: missing column 'follower_speed_mps'"):
        load_plain(p)


@pytest.mark.parametrize("bad, text", [(np.nan, "nan"), (np.inf, "inf")])
def test_nan_inf(tmp_path, bad, text):
    df = plain()
    df.loc[17, "follower_speed_mps"] = bad
    with pytest.raises(DataError, match=rf"bad\.csv: column 'follower_speed_mps', row 17: "
                                        rf"value {text} is not finite"):
        load_plain(write(tmp_path, df))


def test_non_numeric(tmp_path):
    df = plain().astype({"leader_position_m": object})
    df.loc[5, "leader_position_m"] = "12,5"
    with pytest.raises(DataError, match=r"column 'leader_position_m', row 5: value '12,5' is not"
                                        r" a number"):
        load_plain(write(tmp_path, df))


def test_negative_speed(tmp_path):
    df = plain()
    df.loc[42, "leader_speed_mps"] = -0.3
    with pytest.raises(DataError, match=r"column 'leader_speed_mps', row 42: value -0.3 must be "
                                        r">= 0.*negative"):
        load_plain(write(tmp_path, df))


def test_speed_in_feet_per_second(tmp_path):
    df = plain()
    df["leader_speed_mps"] = df["leader_speed_mps"] * 6.0  # 48-51 m/s: a ft/s column
    with pytest.raises(DataError, match=r"column 'leader_speed_mps', row 0: value 48 must be <= 45"
                                        r".*wrong units"):
        load_plain(write(tmp_path, df))


def test_length_in_feet(tmp_path):
    with pytest.raises(DataError, match=r"column 'leader_length_m', row 0: value 26.*in \[1.5, "
                                        r"25\].*feet"):
        load_plain(write(tmp_path, plain(leader_length_m=26.0)))
    with pytest.raises(DataError, match=r"leader_length_m.*value 1.37"):
        load_plain(write(tmp_path, plain(leader_length_m=4.5 * 0.3048)))


def test_position_in_feet_speed_in_metres(tmp_path):
    df = plain()
    df["leader_position_m"] = df["leader_position_m"] / 0.3048
    with pytest.raises(DataError, match=r"'leader_position_m' and 'leader_speed_mps' disagree: "
                                        r".*= 3.28"):
        load_plain(write(tmp_path, df))


def test_implausible_accel(tmp_path):
    with pytest.raises(DataError, match=r"column 'leader_accel_mps2', row 0: value 16"):
        load_plain(write(tmp_path, plain(leader_accel_mps2=16.0)))


def test_duplicated_time(tmp_path):
    df = plain()
    df.loc[30, "time_s"] = df.loc[29, "time_s"]
    with pytest.raises(DataError, match=r"column 'time_s', row 30: value 2.9 is duplicated"):
        load_plain(write(tmp_path, df))


def test_non_monotone_time(tmp_path):
    df = plain()
    df.loc[[30, 31], "time_s"] = df.loc[[31, 30], "time_s"].to_numpy()
    with pytest.raises(DataError, match=r"column 'time_s', row 31: value 3 is smaller than"
                                        r" the previous row's 3.1 \(not monotone\)"):
        load_plain(write(tmp_path, df))


def test_off_grid_time(tmp_path):
    df = plain()
    df["time_s"] = np.arange(N) * 0.04
    with pytest.raises(DataError, match=r"column 'time_s', row 1: value 0.04 is not on the 0.1 s"):
        load_plain(write(tmp_path, df))


def test_frame_gap_splits_and_short_pieces_drop(tmp_path):
    df = plain()
    df.loc[150:, "time_s"] += 1.0  # 10 missing frames after row 149
    ps = load_plain(write(tmp_path, df, "gap.csv"))
    assert [p.id for p in ps] == ["user:gap:0"]  # the 50-sample tail (4.9 s) < 10 s dropped
    assert ps[0].n_samples == 150
    ps = load_plain(write(tmp_path, df, "gap.csv"), min_segment_s=4.0)
    assert [(p.id, p.n_samples, p.start_frame) for p in ps] == [
        ("user:gap:0", 150, 0), ("user:gap:1", 50, 160)]
    with pytest.raises(DataError, match="no usable piece"):
        load_plain(write(tmp_path, df, "gap.csv"), min_segment_s=20.0)


def test_contiguous_segments():
    f = np.array([0, 1, 2, 3, 5, 6, 7, 20])
    assert contiguous_segments(f, 2) == [slice(0, 4), slice(4, 7)]
    assert contiguous_segments(f, 4) == [slice(0, 4)]


def test_overlapping_pair_is_dropped(tmp_path):
    df = plain()
    df.loc[100:110, "follower_position_m"] = df.loc[100:110, "leader_position_m"] - 4.0
    with pytest.raises(DataError, match=r"gap <= 0 \(min -0.80 m at frame 100\)"):
        load_plain(write(tmp_path, df))


def test_set_b_speed_in_metres_read_as_feet_and_bad_manifest(tmp_path):
    d = tmp_path / "b"
    d.mkdir()
    n = 100
    t = np.arange(n) * DT
    df = pd.DataFrame({"t": t, "x_follower": 10 + 200 * t, "v_follower": 200.0,
                       "x_leader": 60 + 200 * t, "v_leader": 200.0, "leader_length": 15.0})
    df.to_csv(d / "p_f2_l1_.csv", index=False)  # 200 ft/s = 61 m/s
    with pytest.raises(DataError, match=r"p_f2_l1_\.csv: column 'v_follower \(converted from "
                                        r"ft/s\)', row 0: value 60.96"):
        set_b_records(d)
    pd.DataFrame({"follower": [2], "leader": [1], "path": ["nope.csv"]}).to_csv(
        d / "manifest.csv", index=False)
    with pytest.raises(DataError, match=r"manifest\.csv: column 'path', row 0: file 'nope.csv'"):
        load_any(d)


def test_set_a_duplicated_frame_and_raw_duplicate(tmp_path):
    from test_data_loaders import _raw_rows, const_accel, set_a_frame

    x, v = const_accel(150, 7.0, 0.0, x0=50.0)
    frames = 100 + np.arange(150)
    frames[80] = frames[79]
    set_a_frame("11-10", 11, 10, frames, x - 20, v, x, v).to_csv(tmp_path / "a.csv",
                                                                 index=False)
    with pytest.raises(DataError, match=r"a\.csv: column 'frame_id', row 8\d: value 179 is "
                                        r"duplicated"):
        load_any(tmp_path / "a.csv")
    f = 100 + np.arange(150)
    raw = pd.concat([_raw_rows(1, f, x / 0.3048, v / 0.3048, 2, 0),
                     _raw_rows(1, f[:1], x[:1] / 0.3048, v[:1] / 0.3048, 2, 0)])
    raw.to_csv(tmp_path / "raw.csv", index=False)
    with pytest.raises(DataError, match=r"raw\.csv: column 'Frame_ID', row 150: value 100 is "
                                        r"duplicated for Vehicle_ID 1"):
        load_any(tmp_path / "raw.csv")
    raw2 = _raw_rows(1, f, x / 0.3048, v / 0.3048 * 10, 2, 0)  # speed column x10
    raw2.to_csv(tmp_path / "raw2.csv", index=False)
    with pytest.raises(DataError, match=r"raw2\.csv: column 'v_Vel \(converted from ft/s\)', "
                                        r"row 0: value 70 must be <= 45"):
        load_any(tmp_path / "raw2.csv")
