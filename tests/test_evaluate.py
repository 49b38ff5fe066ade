"""`mixedplatoon evaluate`: a linear module equal to ctg must score exactly as ctg; strategies,
field / IDM baselines, user data, collided runs, and every bad input with a clear error."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from mixedplatoon.baselines import write_linear_module
from mixedplatoon.commands.evaluate import command
from mixedplatoon.controllers.registry import CTG_TUNED_GAINS
from mixedplatoon.controllers.rl import ModuleError
from mixedplatoon.data import heldout_leaders
from mixedplatoon.evaluation import (
    EvaluationError,
    evaluate_module,
    format_comparison,
    load_leaders,
    parse_module_size,
    strategy_sizes,
)

LEADERS = heldout_leaders(30.0)[:3]


@pytest.fixture(scope="module")
def mods(tmp_path_factory):
    d = tmp_path_factory.mktemp("mods")
    for k in (1, 2, 5):
        # the registry ctg law as a module: a = 0.15 dd + 1.0 dv
        write_linear_module(d / f"M{k}", k, *CTG_TUNED_GAINS)
    write_linear_module(d / "ff" / "M5", 5, feedforward_gain=0.4)  # the ctg-ff law
    return d


def _per_vehicle(sec, key):
    return np.array([v[key] for v in sec["vehicles"][1:]], float)


def test_linear_module_scores_as_ctg_and_ctgff(mods):
    res = evaluate_module(5, "cooperative", LEADERS, ["ctg-ff"], modules_dir=mods)
    ctg = res["baselines"]["ctg"]
    assert res["n_leaders"] == 3 and res["n_collided"] == 0
    for key in ("dampening_ratio", "running_cost", "fuel_ml_per_s", "min_time_gap_s"):
        np.testing.assert_allclose(_per_vehicle(res, key), _per_vehicle(ctg, key), rtol=1e-4)
    assert all(r["status"] == "fail" for r in res["targets"]
               if r["target"].startswith("better than ctg"))  # equal is not better
    ff = evaluate_module(5, "cooperative", LEADERS, [], modules_dir=mods / "ff")
    np.testing.assert_allclose(_per_vehicle(ff, "dampening_ratio"),
                               _per_vehicle(res["baselines"]["ctg-ff"], "dampening_ratio"),
                               rtol=1e-4)
    assert ff["platoon"]["running_cost"] < res["platoon"]["running_cost"]  # ff helps
    # per-leader records carry the leader id and the simulate keys
    assert [p["id"] for p in res["per_leader"]] == [p.id for p in LEADERS]
    assert set(res["vehicles"][1]) >= {"index", "role", "dampening_ratio", "collisions",
                                       "min_time_gap_s", "control_efficiency_cost"}
    assert "module" in format_comparison(res) and "ctg" in format_comparison(res)


def test_strategies_of_a_decoupled_law_agree(mods):
    # the linear law acts per CAV, so any grouping must give the same platoon
    coop = evaluate_module(5, "cooperative", LEADERS[:2], [], modules_dir=mods)
    for strat in ("non-cooperative", "2-2-1", "1-2-2"):
        other = evaluate_module(5, strat, LEADERS[:2], [], modules_dir=mods)
        assert other["module"]["sizes"] == list(strategy_sizes(strat, 5))
        np.testing.assert_allclose(_per_vehicle(other, "running_cost"),
                                   _per_vehicle(coop, "running_cost"), rtol=1e-5)


def test_field_baseline_m1_and_fallback(mods):
    res = evaluate_module(1, "cooperative", LEADERS, ["field"], modules_dir=mods)
    field = res["baselines"]["field"]
    assert field["fallback"] is None and field["n_leaders"] == 3
    # the recorded follower's fuel from its own track, independently of metrics.evaluate
    from mixedplatoon.fuel import vt_micro

    f = LEADERS[0].followers[0]
    n = LEADERS[0].n_samples - 1
    own = float(np.mean(vt_micro(f.speed_mps[:n], f.accel_mps2[:n])))
    got = field["per_leader"][0]["vehicles"][1]["fuel_ml_per_s"]
    assert got == pytest.approx(own, rel=1e-9)
    rows = {r["target"]: r for r in res["targets"]}
    dr = rows["M_1 vs field: dampening_ratio reduction >= 36.3 %"]
    assert dr["status"] in ("pass", "fail") and dr["value"] is not None
    mod = field["module_on_field_leaders"]["platoon"]["dampening_ratio"]
    assert dr["value"] == pytest.approx(100 * (field["platoon"]["dampening_ratio"] - mod)
                                        / field["platoon"]["dampening_ratio"])
    # k = 5 behind a leader whose pair starts no 6-vehicle chain: IDM stands in, said so
    res5 = evaluate_module(5, "cooperative", LEADERS[:1], ["field"], modules_dir=mods)
    f5 = res5["baselines"]["field"]
    assert f5["fallback"] == "hdv" and f5["missing"] == [LEADERS[0].id]
    assert any("stands in" in n for n in res5["notes"])


def test_collided_runs_are_listed_not_averaged(tmp_path):
    base = write_linear_module(tmp_path / "M1", 1)
    from safetensors.torch import load_file, save

    t = load_file(str(base) + ".safetensors")
    t["action.bias"][:] = 3.5  # full throttle into the leader
    (tmp_path / "M1.safetensors").write_bytes(save(t))
    res = evaluate_module(1, "cooperative", LEADERS[:2], [], module_file=base)
    assert res["n_collided"] == 2 and res["collided"] == [p.id for p in LEADERS[:2]]
    assert res["n_averaged"] == 0 and res["vehicles"][1]["dampening_ratio"] is None
    assert res["vehicles"][1]["collisions"] == 2
    assert {r["target"]: r["status"] for r in res["targets"]}["zero collisions"] == "fail"


def test_cli_writes_metrics_and_user_data(mods, tmp_path):
    from mixedplatoon.data.plain import write_plain

    data = tmp_path / "mine.csv"
    write_plain(LEADERS[0], data)
    out = tmp_path / "out"
    r = CliRunner().invoke(command, ["--module", "2", "--modules-dir", str(mods), "--leaders",
                                     str(data), "--controllers", "idm", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "targets" in r.output and "idm" in r.output
    got = json.loads((out / "metrics.json").read_text())
    assert got["n_leaders"] == 1 and len(got["vehicles"]) == 3
    assert (out / "baseline_idm.json").exists() and (out / "baseline_ctg.json").exists()
    same = evaluate_module(2, "cooperative", LEADERS[:1], [], modules_dir=mods)
    assert got["platoon"]["running_cost"] == pytest.approx(same["platoon"]["running_cost"],
                                                           rel=1e-3)


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("k", [0, 6, "x", "2.5", -1])
def test_unknown_module_size(k, tmp_path):
    with pytest.raises(ModuleError, match="module size|unknown module"):
        parse_module_size(k)
    r = CliRunner().invoke(command, ["--module", str(k), "--out", str(tmp_path / "never")])
    assert r.exit_code == 2 and "--module" in r.output
    assert not (tmp_path / "never").exists()


def test_model_file_missing_corrupt_or_other_k(mods, tmp_path):
    r = CliRunner().invoke(command, ["--module", "5", "--module-file",
                                     str(tmp_path / "nope.safetensors"), "--out", str(tmp_path)])
    assert r.exit_code == 2 and "not found" in r.output and "nope.safetensors" in r.output
    bad = tmp_path / "bad"
    write_linear_module(bad, 5)
    (tmp_path / "bad.safetensors").write_bytes(b"\x00garbage" * 10)
    with pytest.raises(ModuleError, match="corrupt"):
        evaluate_module(5, "cooperative", LEADERS[:1], [], module_file=bad)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ModuleError, match="not valid JSON"):
        evaluate_module(5, "cooperative", LEADERS[:1], [], module_file=bad)
    with pytest.raises(ModuleError, match="controls 2 CAVs"):
        evaluate_module(5, "cooperative", LEADERS[:1], [], module_file=mods / "M2")
    with pytest.raises(ModuleError, match="not found"):  # M_3 is not in that directory
        evaluate_module(3, "cooperative", LEADERS[:1], [], modules_dir=mods)


def test_strategy_must_sum_to_k_and_unknown_leaders(mods, tmp_path):
    with pytest.raises(EvaluationError, match="sums to 4 CAVs but the run has 5"):
        evaluate_module(5, "2-2", LEADERS[:1], [], modules_dir=mods)
    with pytest.raises(EvaluationError, match="unknown strategy"):
        strategy_sizes("greedy", 5)
    r = CliRunner().invoke(command, ["--module", "5", "--strategy", "3-3", "--modules-dir",
                                     str(mods), "--out", str(tmp_path)])
    assert r.exit_code == 2 and "sums to 6" in r.output
    with pytest.raises(EvaluationError, match="--leaders 'nowhere'"):
        load_leaders("nowhere")
    with pytest.raises(EvaluationError, match="no shipped pair"):
        load_leaders("A:0-0")
    r = CliRunner().invoke(command, ["--module", "1", "--leaders", "heldout:Z", "--modules-dir",
                                     str(mods), "--out", str(tmp_path)])
    assert r.exit_code == 2 and "heldout:Z" in r.output
    with pytest.raises(EvaluationError, match="unknown baseline 'no-such-controller'"):
        # any CAV controller is a baseline (mpc too); a name that is none is refused
        evaluate_module(1, "cooperative", LEADERS[:1], ["no-such-controller"], modules_dir=mods)


def test_limits_beside_the_module(mods, monkeypatch):
    import mixedplatoon.experiments.limit_sections as L

    law = {"k_s": 0.2, "k_v": 0.6, "k_a": 0.4, "source": "test"}  # the registry's ctg-ff
    monkeypatch.setattr(L, "linear_law", lambda k: law)
    res = evaluate_module(5, "cooperative", LEADERS[:2], ["ctg-ff"], modules_dir=mods)
    lim = res["limits"]
    lin, ff = lim["linear"], res["baselines"]["ctg-ff"]
    assert lin["gains"] == [0.2, 0.6, 0.4]
    np.testing.assert_allclose(_per_vehicle(lin, "running_cost"),
                               _per_vehicle(ff, "running_cost"), rtol=1e-9)
    # the preview limit: the sweep point with the lowest DR at no more running cost than M_5
    budget = res["platoon"]["running_cost"]
    ok = [r for r in lim["preview_sweep"] if r["running_cost"] <= budget]
    if ok:
        best = min(r["dr_last"] for r in ok)
        got = lim["preview"]["vehicles"][-1]["dampening_ratio"]
        assert got == pytest.approx(best, rel=1e-9)
    assert lim["fuel_floor"]["floor_ml_per_s"] < lim["fuel_floor"]["leader_ml_per_s"]
    text = format_comparison(res)
    assert "best linear 0.2/0.6/0.4" in text and "preview QP (" in text
    # the bounds: no run beats them, the module included
    bnd = lim["bounds"]
    assert res["n_collided"] == 0
    assert res["vehicles"][-1]["dampening_ratio"] >= bnd["dr_last_min"] > 0.0
    if ok:  # at no more running cost than the module: above the bound too
        assert lim["preview"]["vehicles"][-1]["dampening_ratio"] >= bnd["dr_last_min"]
    monkeypatch.setattr(L, "linear_law", lambda k: None)
    res = evaluate_module(1, "cooperative", LEADERS[:1], [], modules_dir=mods)
    assert res["limits"]["linear"] is None
    assert any("no train-selected linear law" in n for n in res["notes"])
    assert "limits" not in evaluate_module(1, "cooperative", LEADERS[:1], [], modules_dir=mods,
                                           limits=False)


def test_hdv_baseline_is_the_default_hdv_model_and_idm_the_calibrated_idm(mods):
    """'hdv' = the all-HDV platoon of the harness's HDV model; 'idm' = calibrated IDM."""
    from mixedplatoon.data.model import leader_profiles
    from mixedplatoon.experiments import common as C
    from mixedplatoon.metrics import evaluate

    lp = leader_profiles(LEADERS)
    expect = {}
    for spec in ("gipps:calibrated", "idm:calibrated"):
        m = evaluate(C.simulate(C.make_harness((), "internal", spec), lp, (1, 1), None))
        expect[spec] = m.summary()["means"]["running_cost"]
    assert expect["gipps:calibrated"] != pytest.approx(expect["idm:calibrated"], rel=1e-3)
    res = evaluate_module(2, "cooperative", LEADERS, ["hdv", "idm"], modules_dir=mods,
                          hdv="gipps:calibrated", limits=False)
    got = {n: res["baselines"][n]["platoon"]["running_cost"] for n in ("hdv", "idm")}
    assert got["hdv"] == pytest.approx(expect["gipps:calibrated"], rel=1e-12)
    assert got["idm"] == pytest.approx(expect["idm:calibrated"], rel=1e-12)


def test_comparison_table_prints_running_cost_in_m2():
    """evaluate's table shows the ft-based running cost on metres (x 0.3048^2), unit row m2."""
    from mixedplatoon.evaluation.text import format_comparison

    sec = {"n_leaders": 2, "n_collided": 0, "per_vehicle": {"dampening_ratio": [1.0, 0.5]},
           "platoon": {"running_cost": 10.0, "fuel_ml_per_s": 1.5, "min_time_gap_s": 1.2,
                       "share_time_gap_below_0_6_pooled": 0.0}}
    text = format_comparison({**sec, "baselines": {}})
    head, units, row = text.splitlines()
    assert units.split() == ["m2", "ml/s", "s", "%"]
    assert row.split()[3] == f"{10.0 * 0.3048 ** 2:.3f}"
