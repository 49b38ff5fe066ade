"""Beyond the paper: the HDV models against the field on held-out pairs and chains
(`mixedplatoon calibrate validate`, docs/hdv_models.md), as a report section.

Every mixed-platoon result depends on how the simulated humans pass an oscillation on; this
section shows how each calibrated model does that beside the recorded drivers, and which one
is the default HDV of the other sections (chosen from training data only).
"""

from __future__ import annotations

import time
from pathlib import Path

from mixedplatoon.experiments import common as C

NAME = "hdv_validation"
TITLE = "Human drivers against the field: HDV models on held-out pairs and chains"
COLUMNS = ("model", "dr_link", "dr_pos_1", "dr_pos_2", "dr_pos_3", "dr_pos_4",
           "band_power_ratio", "gap_rmse_m", "speed_rmse_mps", "dr_vehicle_15",
           "min_gap_15_m", "collisions_15", "meets_default_criteria")


def _row(name: str, r: dict, chain: dict) -> dict:
    row = {"model": name, "dr_link": r["dr_link"], "band_power_ratio": r["band_ratio"]}
    for k in (1, 2, 3, 4):
        row[f"dr_pos_{k}"] = chain.get(k, chain.get(str(k), [None]))[0]
    return row


def run(out_dir: str | Path, *, quick: bool = False, figures: bool = True) -> dict:
    from mixedplatoon.calibration.validate import (
        TOL_DR_CHAIN,
        TOL_DR_LINK,
        plot_dr_by_position,
        validate,
    )
    from mixedplatoon.physics.hdv.registry import DEFAULT_SPEC

    t0 = time.perf_counter()
    out = Path(out_dir)
    res = validate()
    fld = res["field"]
    rows = [_row("field", fld, fld["chain"])]
    for spec, r in res["models"].items():
        row = _row(spec + (" (default)" if spec == DEFAULT_SPEC else ""), r, r["chain"])
        lp = r["long_platoon"]
        row.update(gap_rmse_m=r["gap_rmse_m"], speed_rmse_mps=r["speed_rmse_mps"],
                   dr_vehicle_15=lp["dr_last"], min_gap_15_m=lp["min_gap_m"],
                   collisions_15=lp["collisions"],
                   meets_default_criteria=r["criteria"]["all"])
        rows.append(row)
    passing = [spec for spec, r in res["models"].items() if r["criteria"]["all"]]
    counts = ", ".join(f"{k}: {v[1]}" for k, v in sorted(fld["chain"].items(),
                                                             key=lambda kv: int(kv[0])))
    notes = [
        f"held-out set A: {res['n_pairs']} pairs, {res['n_chains']} chains (chains at each "
        f"position: {counts}), {res['n_leaders_long_platoon']} leaders >= 30 s for the "
        "15-HDV platoon; records as loaded (set A trimmed at load, data.end_effects)",
        f"default criteria: per-link DR within {TOL_DR_LINK} and chain positions 2-4 within "
        f"{TOL_DR_CHAIN} of the field, gap RMSE no worse than idm:calibrated, no collision "
        "behind any held-out leader",
        f"default HDV of the other sections: {DEFAULT_SPEC}, chosen by the pre-stated rule "
        "(docs/hdv_models.md: the lowest training score among the models that pass the "
        "criteria, the calibrated IDM if none does); the held-out numbers here are reported, "
        "never tuned on",
        ("models meeting every criterion: " + ", ".join(passing)) if passing else
        "no model meets every criterion on the held-out split: the default is the rule's "
        "fallback, not a validated model",
        "no field chain has 15 vehicles: where the paper compares k CAVs with k recorded "
        "humans beyond the longest chain, the stand-in is the default HDV platoon",
    ]
    figs = []
    if figures:
        plot_dr_by_position(res, out / "figures" / "hdv_dr_by_position.png")
        figs.append("figures/hdv_dr_by_position.png")
    result = {"title": TITLE, "comparisons": [], "table": rows, "table_columns": COLUMNS,
              "figures": figs, "notes": notes, "validation": res, "engine": "internal",
              "quick": quick, "skipped": {}, "classical_beats_rl": []}
    result["wall_s"] = round(time.perf_counter() - t0, 2)
    return C.write_outputs(out, NAME, result, None)
