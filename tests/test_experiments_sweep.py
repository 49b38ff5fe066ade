"""Resumable sweeps (penetration, orders): interrupt, resume, identical tables; bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mixedplatoon.controllers.linear import ConstantTimeGap
from mixedplatoon.controllers.registry import CTG_TUNED_GAINS
from mixedplatoon.data import heldout_leaders, leader_profiles
from mixedplatoon.engines.internal import simulate
from mixedplatoon.experiments import orders, penetration
from mixedplatoon.experiments import sweep as S
from mixedplatoon.metrics import evaluate
from mixedplatoon.physics.idm import idm_preset
from mixedplatoon.topology import TopologyError, make_topology

OPTS = dict(controllers="ctg", max_leaders=2, seeds=[0, 1], rates=(0.0, 0.4, 1.0),
            leaders_per_cell=1, figures=False)


def _table(out):
    return json.loads((out / "metrics.json").read_text())["table"]


def test_interrupted_penetration_sweep_resumes_to_the_same_table(tmp_path, monkeypatch):
    fresh = tmp_path / "fresh"
    penetration.run(fresh, workers=2, **OPTS)  # the process pool path, uninterrupted
    n_cells = len(list((fresh / "cells").glob("cell-*.json")))
    # 2 leaders x (1 IDM + topologies of rates 0 / 0.4 (2 seeds) / 1.0) = 2 x (1 + 4) cells
    topos = {make_topology(15, p, "random", s) for p in OPTS["rates"] for s in (0, 1)}
    assert n_cells == 2 * (1 + len(topos))

    out = tmp_path / "resumed"
    monkeypatch.setenv(S.FAIL_ENV, '"topology": "000000000000000"')
    with pytest.raises(S.InjectedFailure):
        penetration.run(out, workers=1, **OPTS)
    done = sorted((out / "cells").glob("cell-*.json"))
    assert 0 < len(done) < n_cells
    assert not (out / "metrics.json").exists()
    stamps = {p.name: p.stat().st_mtime_ns for p in done}

    monkeypatch.delenv(S.FAIL_ENV)
    penetration.run(out, workers=1, **OPTS)
    assert len(list((out / "cells").glob("cell-*.json"))) == n_cells
    assert {p.name: p.stat().st_mtime_ns for p in done} == stamps  # finished cells not redone
    assert _table(out) == _table(fresh)

    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "cells").glob("cell-*.json")}
    penetration.run(out, workers=1, **OPTS)  # a rerun skips every cell
    assert {p.name: p.stat().st_mtime_ns for p in (out / "cells").glob("*.json")} == stamps
    assert _table(out) == _table(fresh)


def test_penetration_numbers_recomputable(tmp_path):
    res = penetration.run(tmp_path, controllers="ctg", max_leaders=2, seeds=[3],
                          rates=(0.0, 0.6), figures=False, hdv="idm:calibrated")
    leaders = leader_profiles(heldout_leaders(50.0)[:2])
    hdv = idm_preset("calibrated")
    topo = make_topology(15, 0.6, "random", seed=3)
    cav = evaluate(simulate(leaders, topo, ConstantTimeGap(*CTG_TUNED_GAINS), hdv)).platoons
    ref = evaluate(simulate(leaders, "1" * 15, None, hdv)).platoons
    te = 100 * (cav.mean_speed_mps - ref.mean_speed_mps) / ref.mean_speed_mps
    ee = 100 * (ref.fuel_ml_per_s - cav.fuel_ml_per_s) / ref.fuel_ml_per_s
    row = next(r for r in res["table"] if r["penetration"] == 0.6)
    assert row["topologies"] == [topo]
    assert row["travel_efficiency_pct"]["mean"] == pytest.approx(te.mean(), rel=1e-9)
    assert row["energy_efficiency_pct"]["mean"] == pytest.approx(ee.mean(), rel=1e-9)
    zero = next(r for r in res["table"] if r["penetration"] == 0.0)
    assert zero["travel_efficiency_pct"]["mean"] == pytest.approx(0.0, abs=1e-12)
    dr = evaluate(simulate(leaders, topo, ConstantTimeGap(*CTG_TUNED_GAINS), hdv)).platoons
    assert row["last_dampening_ratio"]["mean"] == pytest.approx(
        dr.last_dampening_ratio.mean(), rel=1e-9)


def test_orders_cav_first_vs_hdv_first_recomputable(tmp_path):
    res = orders.run(tmp_path, controllers="ctg", max_leaders=2, seeds=[0], rates=(0.47,),
                     hdv="idm:calibrated")
    leaders = leader_profiles(heldout_leaders(50.0)[:2])
    hdv = idm_preset("calibrated")
    ctg = ConstantTimeGap(*CTG_TUNED_GAINS)
    cf = evaluate(simulate(leaders, "0" * 7 + "1" * 8, ctg, hdv)).platoons
    hf = evaluate(simulate(leaders, "1" * 8 + "0" * 7, ctg, hdv)).platoons
    head = res["cav_first_vs_hdv_first"]["ctg@0.47"]
    tr = 100 * (cf.mean_speed_mps - hf.mean_speed_mps) / hf.mean_speed_mps
    en = 100 * (hf.fuel_ml_per_s - cf.fuel_ml_per_s) / hf.fuel_ml_per_s
    assert head["travel_pct"]["mean"] == pytest.approx(tr.mean(), rel=1e-9)
    assert head["energy_pct"]["mean"] == pytest.approx(en.mean(), rel=1e-9)
    specific = next(r for r in res["table"] if r["order"] == "specific")
    assert specific["topologies"] == ["101010101010101"]  # eq. 26 at 47 %
    assert np.isfinite(specific["travel_efficiency_pct"]["mean"])


def test_bad_sweep_input(tmp_path):
    with pytest.raises(TopologyError, match="not the stated 40 %"):
        penetration.run(tmp_path, controllers="ctg", max_leaders=1, seeds=[0],
                        rates=(0.4,), topologies={0.4: "0" * 15})
    with pytest.raises(TopologyError, match="unknown order"):
        orders.run(tmp_path, controllers="ctg", max_leaders=1, orders=("random", "tallest"))
    with pytest.raises(TopologyError, match="fraction in"):
        penetration.run(tmp_path, controllers="ctg", max_leaders=1, seeds=[0], rates=(1.5,))
    assert not (tmp_path / "cells").exists() or not list((tmp_path / "cells").iterdir())


def test_truncated_or_empty_sweep_cells_are_named_and_recomputed(tmp_path, capsys):
    opts = dict(OPTS, seeds=[0], rates=(0.0, 1.0))
    fresh = tmp_path / "fresh"
    penetration.run(fresh, **opts)
    out = tmp_path / "damaged"
    penetration.run(out, **opts)
    cells = sorted((out / "cells").glob("cell-*.json"))
    cells[0].write_text(cells[0].read_text()[:40])
    cells[1].write_text("{}")
    body = json.loads(cells[2].read_text())
    body["result"].pop("fuel_ml_per_s")
    cells[2].write_text(json.dumps(body))
    capsys.readouterr()
    penetration.run(out, **opts)
    err = capsys.readouterr().err
    for c in cells[:3]:
        assert f"cell {c} is damaged" in err
    assert f"skipped {len(cells) - 3} cells" in err
    assert _table(out) == _table(fresh)
    assert len(list((out / "cells").glob("cell-*.json"))) == len(cells)


def test_all_hdv_cells_stored_under_the_old_idm_label_are_adopted(tmp_path, capsys):
    """A sweep directory of an earlier version holds the all-HDV platoon's cells under the
    controller label 'idm'; the rerun files them under 'hdv' without running them again, and
    the table is the one a fresh run gives."""
    from mixedplatoon.experiments import common as C
    from mixedplatoon.runner import CellStore

    opts = dict(OPTS, seeds=[0], rates=(0.0, 1.0))
    fresh = tmp_path / "fresh"
    penetration.run(fresh, **opts)
    assert {r["controller"] for r in _table(fresh)} >= {"ctg"}
    old = tmp_path / "old"
    penetration.run(old, **opts)
    store = CellStore(old / "cells")
    renamed = 0
    for cell in store.all():  # rewrite the all-HDV cells as the earlier version stored them
        if cell["key"]["controller"] == C.HDV:
            store.path(cell["key"]).unlink()
            store.put({**cell["key"], "controller": C.LEGACY_HDV}, cell["result"])
            renamed += 1
    assert renamed == 2  # one per leader chunk
    stamps = {p.name: p.stat().st_mtime_ns for p in (old / "cells").glob("cell-*.json")}
    capsys.readouterr()
    penetration.run(old, **opts)
    err = capsys.readouterr().err
    assert err.count(f"stored as '{C.LEGACY_HDV}' is now '{C.HDV}'") == 2
    assert f"skipped {len(stamps)} cells" in err  # every cell loaded, none run again
    keys = [c["key"]["controller"] for c in store.all()]
    assert C.LEGACY_HDV not in keys and keys.count(C.HDV) == 2
    for name, mtime in stamps.items():  # the other cells were not run again
        path = old / "cells" / name
        if path.exists():
            assert path.stat().st_mtime_ns == mtime
    assert _table(old) == _table(fresh)


def test_hdv_names_the_default_model_platoon_and_idm_only_idm():
    from mixedplatoon.experiments import common as C
    from mixedplatoon.physics.hdv import hdv_preset

    assert C.HDV == "hdv" and C.LEGACY_HDV == "idm"
    gipps = hdv_preset("gipps", "calibrated")
    assert C.hdv_label(None) == C.hdv_label(gipps)
    assert C.hdv_label(gipps) == f"HDV (Gipps, tau {gipps.reaction_time_s:.3g} s)"
    idm = hdv_preset("idm", "calibrated")
    assert C.hdv_label(idm) == f"HDV (IDM, T {float(idm.time_gap_s):.3g} s)"
    # the all-HDV platoon is always run: naming it (or its old label) adds nothing
    assert C.check_controllers("hdv,ctg,idm") == ("ctg",)


def test_adopting_old_hdv_cells_moves_only_the_all_hdv_label(tmp_path):
    """The helper the limits experiment uses (label field 'name'): an 'idm' cell becomes the
    'hdv' cell with the same result; a cell of another controller, or an 'hdv' cell already
    stored, is left alone."""
    from mixedplatoon.experiments import common as C
    from mixedplatoon.runner import CellStore

    store = CellStore(tmp_path / "cells")
    base = {"v": 1, "k": 2, "leaders": ["a"], "engine": "internal", "hdv": "gipps:calibrated"}
    store.put({**base, "name": C.LEGACY_HDV}, {"dr_last": 0.9})
    store.put({**base, "k": 3, "name": C.LEGACY_HDV}, {"dr_last": 0.8})
    store.put({**base, "k": 3, "name": C.HDV}, {"dr_last": 0.7})
    tasks = [{**base, "name": C.HDV}, {**base, "k": 3, "name": C.HDV}, {**base, "name": "ctg"}]
    assert S.adopt_legacy_hdv_cells(store, tasks, field="name") == 1
    assert store.get({**base, "name": C.HDV}) == {"dr_last": 0.9}
    assert not store.path({**base, "name": C.LEGACY_HDV}).exists()
    assert store.get({**base, "k": 3, "name": C.HDV}) == {"dr_last": 0.7}  # kept as stored
    assert not store.has({**base, "name": "ctg"})


def test_cells_without_cavs_run_once_and_are_stored_under_each_key(tmp_path, monkeypatch):
    calls = []
    real = S.sweep_cell

    def counting(**cell):
        calls.append((cell["controller"], cell["topology"]))
        return real(**cell)

    monkeypatch.setattr(S, "sweep_cell", counting)
    res = penetration.run(tmp_path, controllers="ctg,acc", max_leaders=1, seeds=[0],
                          rates=(0.0, 1.0), figures=False, hdv="idm:calibrated")
    # rollouts: the all-HDV platoon once (hdv), ctg and acc at 100 %; ctg / acc at 0 % reuse it
    assert sorted(calls) == sorted([("hdv", "1" * 15), ("ctg", "0" * 15), ("acc", "0" * 15)])
    assert len(list((tmp_path / "cells").glob("cell-*.json"))) == 5
    zero = {r["controller"]: r for r in res["table"] if r["penetration"] == 0.0}
    assert zero["ctg"]["travel_efficiency_pct"]["mean"] == 0.0  # the reference itself
    calls.clear()
    penetration.run(tmp_path, controllers="ctg,acc", max_leaders=1, seeds=[0],
                    rates=(0.0, 1.0), figures=False, hdv="idm:calibrated")
    assert calls == []  # a rerun reads every cell, the reused ones included


def test_quick_sweeps_leave_the_listed_controllers_out_of_the_defaults_only():
    from mixedplatoon.experiments import common as C

    quick = C.quick_sweep_controllers(None, True)
    skip = C.quick_sweep_skip()
    assert "mpc" in skip and not set(quick) & set(skip)
    assert set(quick) | set(skip) == set(C.default_controllers())
    assert C.quick_sweep_controllers(None, False) is None  # the full run: every default
    assert C.quick_sweep_controllers("mpc,ctg", True) == "mpc,ctg"  # named: as given


def test_the_sensitivity_section_pins_the_mpc_leaders_of_its_reruns():
    from mixedplatoon.experiments import common as C
    from mixedplatoon.experiments import hdv_sensitivity

    h = C.Harness(("mpc",))
    assert C.leaders_for("mpc", range(4), True, h) == [0]  # reproduce --quick: one leader
    token = C.MPC_LEADERS_SET.set(hdv_sensitivity.MPC_LEADERS)
    try:
        assert C.leaders_for("mpc", range(4), True, h) == [0, 1]  # its numbers' size
        assert C.leaders_for("ctg", range(4), True, h) == [0, 1, 2, 3]
    finally:
        C.MPC_LEADERS_SET.reset(token)
    assert hdv_sensitivity.SWEEP_SEEDS == (0, 1)


def test_no_slow_budget_puts_the_slow_controllers_behind_every_leader_and_seed():
    from mixedplatoon.experiments import common as C

    h = C.Harness(("mpc",))
    assert C.leaders_for("mpc", range(20), False, h, sweep=True) == list(range(6))
    assert C.seeds_for("mpc", range(5), False, h) == (0, 1)
    token = C.SLOW_BUDGET.set(False)
    try:
        assert C.leaders_for("mpc", range(20), False, h, sweep=True) == list(range(20))
        assert C.seeds_for("mpc", range(5), False, h) == (0, 1, 2, 3, 4)
    finally:
        C.SLOW_BUDGET.reset(token)
    assert C.leaders_for("mpc", range(20), False, h, sweep=True) == list(range(6))


def test_experiment_cli_no_slow_budget_runs_the_mpc_behind_every_quick_leader(tmp_path):
    """`experiment predictive --quick`: the MPC behind 1 of 2 leaders by default, behind both
    with --no-slow-budget (the rows' n_leaders, and the budget note only in the first run)."""
    import json

    from click.testing import CliRunner

    from mixedplatoon.cli import main

    rows = {}
    for flag in ("--slow-budget", "--no-slow-budget"):
        out = tmp_path / flag.strip("-")
        res = CliRunner().invoke(main, ["experiment", "predictive", "--quick", "--max-leaders",
                                        "2", "--controllers", "mpc", flag, "--out", str(out)])
        assert res.exit_code == 0, res.output
        m = json.loads((out / "metrics.json").read_text())
        rows[flag] = ({r["topology"]: r["n_leaders"] for r in m["table"]
                       if r["controller"] == "mpc"},
                      any("mpc runs on the first" in n for n in m["notes"]))
    assert rows["--slow-budget"] == ({"00000": 1, "01111": 1}, True)
    assert rows["--no-slow-budget"] == ({"00000": 2, "01111": 2}, False)
