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
