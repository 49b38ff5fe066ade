"""Units, encodings and named errors of the loaders: the loader side."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mixedplatoon.data import DataError, load_any, resolve_leaders
from mixedplatoon.data.shipped import shipped_records
from mixedplatoon.data.validate import FEET_HINT

FT = 0.3048


def _trajectory(n=300, seed=0):
    """A congested leader in metres: 8 m/s with a stop-and-go wave (|a| <= 2.1 m/s^2)."""
    t = np.arange(n) * 0.1
    v = 8.0 + 4.0 * np.sin(2 * np.pi * t / 12.0)
    x = 50 + np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) * 0.05)])
    return t, x, v


def _write(path, t, x, v, length, **extra):
    cols = {"time_s": t, "leader_position_m": x, "leader_speed_mps": v,
            "leader_length_m": np.full(len(t), length), **extra}
    pd.DataFrame(cols).to_csv(path, index=False)
    return path


def test_feet_file_is_refused_with_the_likely_cause(tmp_path):
    """A 15 ft car, speeds in ft/s: in metres a 15 m vehicle at up to 39 m/s
    with accelerations up to 6.9 m/s^2; each alone looks possible, together they betray feet
    (no vehicle over 12.5 m accelerates like that, and the file read in feet is plausible)."""
    t, x, v = _trajectory()
    f = _write(tmp_path / "feet.csv", t, x / FT, v / FT, 15.0)
    with pytest.raises(DataError, match="values look like feet: pass --units ft") as e:
        load_any(f)
    assert "feet.csv" in str(e.value) and "leader_speed_mps" in str(e.value)
    p = load_any(f, units="ft")[0]
    np.testing.assert_allclose(p.leader.speed_mps, v, atol=1e-9)
    assert p.leader.length_m == pytest.approx(15.0 * FT)


def test_speed_beyond_a_car_in_metres_names_feet(tmp_path):
    t = np.arange(200) * 0.1
    v = np.full(200, 100.0)  # 100 ft/s = 30.5 m/s freeway speed, read as 100 m/s
    f = _write(tmp_path / "fast.csv", t, 10 + 100.0 * t, v, 15.0)
    with pytest.raises(DataError, match=FEET_HINT):
        load_any(f)
    assert load_any(f, units="ft")[0].leader.speed_mps[0] == pytest.approx(30.48)


def test_acceleration_derived_from_speed_is_checked(tmp_path):
    t, x, v = _trajectory()
    v = v.copy()
    v[100:] -= 2.0  # a 2 m/s jump in one step: 20 m/s^2 (in feet 6.1 m/s^2 for a 1.4 m car)
    x = 50 + np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) * 0.05)])
    f = _write(tmp_path / "jump.csv", t, x, v, 4.5)
    # |v[100] - v[99]| / dt = |-2 + 4 (sin(2 pi 10 / 12) - sin(2 pi 9.9 / 12))| / 0.1 = 19.0
    with pytest.raises(DataError, match=r"row 100: acceleration derived from speed 19\.00\d* "
                                        r"m/s\^2 exceeds 1 g") as e:
        load_any(f)
    assert FEET_HINT not in str(e.value)  # feet would not be plausible either: no hint


def test_metric_files_and_the_shipped_records_pass():
    """The plausibility limits hold for every shipped record (real NGSIM motion)."""
    from mixedplatoon.data.validate import motion_problem

    for r in shipped_records():
        vehicles = [("leader", r.leader_speed_mps, "leader_length", r.leader_length_m),
                    ("follower", r.follower_speed_mps, "follower_length", r.follower_length_m)]
        assert motion_problem(vehicles, r.dt_s) is None, r.id


def test_units_option_only_for_plain_files(tmp_path):
    from mixedplatoon.data.plain import write_plain

    p = shipped_records("heldout", "A")[0]
    from mixedplatoon.data.records import record_to_platoon

    path = write_plain(record_to_platoon(p), tmp_path / "x.csv")
    assert load_any(path)[0].n_samples == p.n_samples
    with pytest.raises(DataError, match="unknown units 'km'"):
        load_any(path, units="km")
    from importlib import resources

    from mixedplatoon.data.slice_io import SLICE_NAME

    with resources.as_file(resources.files("mixedplatoon.resources").joinpath(SLICE_NAME)) as sl:
        with pytest.raises(DataError, match="--units applies to plain pair CSVs only"):
            load_any(sl, units="ft")


def test_utf8_bom_is_accepted(tmp_path):
    t, x, v = _trajectory()
    plain = _write(tmp_path / "p.csv", t, x, v, 4.5)
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    a, b = load_any(plain)[0], load_any(bom)[0]
    np.testing.assert_array_equal(a.leader.speed_mps, b.leader.speed_mps)


def test_header_only_csv_is_a_named_one_line_error(tmp_path):
    f = tmp_path / "empty.csv"
    f.write_text("time_s,leader_position_m,leader_speed_mps,leader_length_m\n")
    with pytest.raises(DataError, match=r"empty\.csv: no data rows") as e:
        load_any(f)
    assert "\n" not in str(e.value)
    with pytest.raises(DataError, match="no data rows"):
        resolve_leaders(str(f))
    b = tmp_path / "pair_f1_l2_0.csv"
    b.write_text("t,x_follower,v_follower,x_leader,v_leader,leader_length\n")
    with pytest.raises(DataError, match=r"pair_f1_l2_0\.csv: no data rows"):
        load_any(b)


def test_shipped_leader_ids_are_case_insensitive():
    rid = shipped_records("heldout", "A")[0].id  # e.g. 'A:1003-996'
    assert resolve_leaders(rid.lower())[0].id == rid
    assert [p.id for p in resolve_leaders("HELDOUT:a")] == [p.id for p in
                                                            resolve_leaders("heldout:A")]
    assert len(resolve_leaders("Train")) == len(resolve_leaders("train"))
    from mixedplatoon.data.shipped import shipped_chains

    cid = shipped_chains("heldout", "A")[0].id
    assert resolve_leaders(cid.upper().replace("@", "@"))[0].id == cid


def test_the_issues_feet_file_15_m_16_mps_6_6_mps2(tmp_path):
    """A feet file: a 15 ft car at 16 ft/s braking once at 6.6 ft/s^2, read as metres:
    each value alone passed; a 15 m vehicle does not brake at 6.6 m/s^2."""
    t = np.arange(600) * 0.1
    a = np.zeros(599)
    a[300:305] = -6.6
    v = np.concatenate([[16.0], 16.0 + np.cumsum(a) * 0.1])  # ft/s
    x = 160 + np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) * 0.05)])  # ft
    f = _write(tmp_path / "issue.csv", t, x, v, 15.0)
    with pytest.raises(DataError, match=r"6\.6\d* m/s\^2 for a 15 m vehicle .*values look like "
                                        r"feet: pass --units ft"):
        load_any(f)
    p = load_any(f, units="ft")[0]
    assert p.leader.length_m == pytest.approx(15 * FT)
    assert p.leader.speed_mps[0] == pytest.approx(16 * FT)


def test_data_check_units_option(tmp_path):
    from click.testing import CliRunner

    from mixedplatoon.cli import main

    t, x, v = _trajectory()
    f = _write(tmp_path / "feet.csv", t, x / FT, v / FT, 15.0)
    r = CliRunner().invoke(main, ["data", "check", str(f)])
    assert r.exit_code == 2 and "values look like feet: pass --units ft" in r.output
    assert "Traceback" not in r.output
    r = CliRunner().invoke(main, ["data", "check", "--units", "ft", str(f)])
    assert r.exit_code == 0 and "format plain; 1 piece(s)" in r.output
    e = tmp_path / "empty.csv"
    e.write_text("time_s,leader_position_m,leader_speed_mps\n")
    r = CliRunner().invoke(main, ["data", "check", str(e)])
    assert r.exit_code == 2 and "empty.csv: no data rows" in r.output


def test_evaluate_reads_a_feet_leader_with_units_ft(tmp_path):
    from click.testing import CliRunner

    from mixedplatoon.cli import main

    t, x, v = _trajectory(n=400)
    f = _write(tmp_path / "feet.csv", t, x / FT, v / FT, 15.0)
    r = CliRunner().invoke(main, ["evaluate", "--module", "1", "--leaders", str(f),
                                  "--no-limits", "--out", str(tmp_path / "e")])
    assert r.exit_code == 2 and "values look like feet: pass --units ft" in r.output
    r = CliRunner().invoke(main, ["evaluate", "--module", "1", "--leaders", str(f), "--units",
                                  "ft", "--no-limits", "--out", str(tmp_path / "e")])
    assert r.exit_code == 0, r.output
    assert "1 leaders" in r.output
