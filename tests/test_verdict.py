"""The report's verdict table: status words from the paper's number, the project's and the
limit, and the rows built from experiment results."""

from __future__ import annotations

from mixedplatoon.evaluation.targets import check_targets
from mixedplatoon.report.page import verdict_html
from mixedplatoon.report.verdict import BEYOND, HEADLINES, MET, NOT_MEASURED, status, verdict_rows


def test_status_words():
    # higher is better (a % reduction): met at or above the paper
    assert status(36.3, 36.3) == MET
    assert status(36.3, 40.0) == MET
    assert status(36.3, 30.0, unit="%") == "missed by 6.3 pp"
    # the limit reaches the paper: still a miss, not "beyond"
    assert status(36.3, 30.0, limit=37.3, unit="%") == "missed by 6.3 pp"
    # the limit itself falls short of the paper: beyond the limit on this data
    assert status(28.46, 17.0, limit=26.3, unit="%") == BEYOND
    # lower is better (DR): met at or below
    assert status(0.32, 0.31, higher_is_better=False) == MET
    assert status(0.32, 0.376, higher_is_better=False) == "missed by 0.056"
    assert status(0.32, 0.376, limit=0.337, higher_is_better=False) == BEYOND
    assert status(0.32, 0.376, limit=0.30, higher_is_better=False) == "missed by 0.056"
    assert status(0.88, 0.97, limit=0.837, higher_is_better=False, unit="ml/s") == \
        "missed by 0.09 ml/s"
    # a met result stays met whatever the limit says
    assert status(0.32, 0.30, limit=0.35, higher_is_better=False) == MET
    # nothing to compare
    assert status(0.32, None) == NOT_MEASURED
    assert status(None, 0.3) == NOT_MEASURED
    assert status(0.32, float("nan")) == NOT_MEASURED


def _comp(q, paper, project, unit="%", hib=True):
    return {"quantity": q, "paper": paper, "project": project, "unit": unit,
            "higher_is_better": hib}


def test_rows_from_results_and_page():
    results = {
        "two_vehicle": {"comparisons": [
            _comp("dampening ratio reduction vs field, M_1 (M_k)", 36.3, 25.5),
            _comp("comfort cost reduction vs field, M_1 (M_k)", 53.9, 60.0)]},
        "generalisation": {"comparisons": [
            _comp("DR at CAV 5 (M_k)", 0.32, 0.376, "", False)]},
        "limits": {"comparisons": [
            _comp("fuel decrease leader -> CAV 5 (M_k)", 28.46, 16.9)],
            "verdict_limits": {
                "fuel_decrease_cav5_pct": {"value": 26.3, "label": "fuel floor"},
                "dr_cav5": {"value": 0.337, "label": "preview QP at rl's running cost"},
                "field_reduction_dampening_ratio_pct": {"value": 37.3, "label": "preview"}}},
    }
    rows = verdict_rows(results)
    assert len(rows) == len(HEADLINES)
    by = {r["headline"]: r for r in rows}
    assert by["dampening ratio reduction vs field, M_1"]["status"] == "missed by 10.8 pp"
    assert by["dampening ratio reduction vs field, M_1"]["limit"] == 37.3
    assert by["comfort cost reduction vs field, M_1"]["status"] == MET
    assert by["DR at CAV 5"]["status"] == BEYOND
    assert by["fuel decrease leader -> CAV 5"]["status"] == BEYOND
    assert by["travel efficiency at 100 %"]["status"] == NOT_MEASURED  # did not run
    page = verdict_html(results)
    assert page.count("<tr class=") == len(HEADLINES)
    assert "1 of 12 headline results met; 2 lie beyond" in page


def _eval_result(k, fuel_leader, fuel_last, floor):
    veh = [{"fuel_ml_per_s": fuel_leader, "dampening_ratio": 1.0}] + \
        [{"fuel_ml_per_s": fuel_last, "dampening_ratio": 0.4}] * k
    sec = {"vehicles": veh, "platoon": {"running_cost": 1.0, "fuel_ml_per_s": fuel_last,
                                        "share_time_gap_below_0_6_pooled": 0.0},
           "n_collided": 0, "collided": []}
    return {**sec, "module": {"k": k}, "baselines": {"ctg": sec},
            "limits": {"fuel_floor": {"floor_vs_leader_pct": floor}}}


def test_fuel_target_beyond_the_floor():
    rows = {r["target"]: r for r in check_targets(_eval_result(5, 1.0, 0.83, 26.3))}
    fuel = rows["fuel decrease leader -> CAV 5 >= 28 %"]
    assert fuel["status"] == "beyond limit" and fuel["limit"] == 26.3
    assert "fuel floor 26.3 %" in fuel["note"]
    # a floor above the target: an ordinary fail
    rows = {r["target"]: r for r in check_targets(_eval_result(5, 1.0, 0.83, 37.9))}
    assert rows["fuel decrease leader -> CAV 5 >= 28 %"]["status"] == "fail"
    # met: pass, whatever the floor
    rows = {r["target"]: r for r in check_targets(_eval_result(5, 1.0, 0.70, 26.3))}
    assert rows["fuel decrease leader -> CAV 5 >= 28 %"]["status"] == "pass"
