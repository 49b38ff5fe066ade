"""Gain tuning of the linear baselines: the batched gain grid equals ConstantTimeGap run one gain
at a time; the objective enforces its constraints; tuning sees the training split only."""

import numpy as np
import pytest

from mixedplatoon.baselines import (
    DEFAULT_GAINS,
    TuningError,
    grid,
    objective,
    score_gains,
    training_profiles,
    tune,
)
from mixedplatoon.controllers.linear import ConstantTimeGap
from mixedplatoon.data import leader_profiles, training_leaders
from mixedplatoon.data.shipped import split_of
from mixedplatoon.engines.internal import simulate
from mixedplatoon.metrics import evaluate
from mixedplatoon.physics.idm import idm_preset

TRAIN = training_leaders(30.0)[:4]


def test_gain_grid_equals_ctg_one_gain_at_a_time():
    lp = leader_profiles(TRAIN)
    gains = [(0.2, 0.6, 0.0), (0.5, 1.0, 0.3)]
    rows = score_gains(lp, gains)
    for g, row in zip(gains, rows, strict=True):
        ctrl = ConstantTimeGap(spacing_gain=g[0], speed_gain=g[1], feedforward_gain=g[2])
        m = evaluate(simulate(lp, "00000", ctrl, idm_preset("calibrated")))
        p = m.platoons
        ok = ~p["collided"].to_numpy(bool)
        assert row["n_collided"] == int((~ok).sum())
        assert row["running_cost"] == pytest.approx(p["running_cost"][ok].mean(), rel=1e-12)
        assert row["dr_last"] == pytest.approx(p["last_dampening_ratio"][ok].mean(), rel=1e-12)
        assert row["fuel_ml_per_s"] == pytest.approx(p["fuel_ml_per_s"][ok].mean(), rel=1e-12)


def test_objective_constraints_and_grid():
    ref = {"running_cost": 2.0, "fuel_ml_per_s": 1.0, "dr_last": 0.5}
    row = {"n_collided": 0, "share_below_0_6": 0.0, **ref}
    assert objective(row, ref) == pytest.approx(3.0)
    assert objective({**row, "running_cost": 1.0}, ref) == pytest.approx(2.5)
    assert objective({**row, "n_collided": 1}, ref) == float("inf")
    assert objective({**row, "share_below_0_6": 0.02}, ref) == float("inf")
    assert objective({**row, "share_below_0_6": float("nan")}, ref) == float("inf")
    robust_ok = {"n_collided": 0, "dr_last": 0.9}
    assert objective({**row, "robust": robust_ok}, ref) == pytest.approx(3.0)
    assert objective({**row, "robust": {**robust_ok, "n_collided": 2}}, ref) == float("inf")
    assert objective({**row, "robust": {**robust_ok, "dr_last": 1.5}}, ref) == float("inf")
    assert all(a == 0 for _, _, a in grid("ctg")) and all(a > 0 for _, _, a in grid("ctg-ff"))
    with pytest.raises(TuningError, match="unknown linear baseline"):
        grid("acc")


def test_tune_uses_training_split_only_and_improves_or_keeps_default():
    lp = training_profiles(max_leaders=4)
    assert all(split_of(i) == "train" for i in lp.ids)
    # (0.06, 0.6) is feasible on these four (end-effect-trimmed) training leaders: measured
    # robust DR5 0.887 <= 1 with no collision; (0.4, 1.0) and the default (0.2, 0.6) are not
    # (robust DR5 1.32 and 1.31)
    res = tune(("ctg",), lp, grids={"ctg": [(0.4, 1.0, 0.0), (0.06, 0.6, 0.0)]},
               heldout_check=False)
    assert all("robust" in r for r in res["baselines"]["ctg"]["grid"])
    e = res["baselines"]["ctg"]
    assert (e["default"]["k_s"], e["default"]["k_v"]) == DEFAULT_GAINS["ctg"][:2]
    js = [r["J"] for r in e["grid"]]
    best = e["tuned"]
    assert best["J"] <= e["default"]["J"] and best["J"] == min([*js, e["default"]["J"]])
    assert np.isfinite(best["J"]) and best["n_collided"] == 0
