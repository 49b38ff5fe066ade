"""Beyond the paper: predictive data-driven control (DeeP-LCC, LCC) vs the deep-RL modules.

On the same held-out NGSIM leaders (>= 30 s), two platoons behind every leader:
- ``00000``: five CAVs (one M_5), where no CAV has an HDV behind it;
- ``01111``: one CAV followed by four HDVs of the default HDV model, where DeeP-LCC's and LCC's
  looking back matters (M_1 drives the CAV).
Rows: dampening ratio at the last follower (platoon-leader reference), running cost, fuel,
mean speed (travel efficiency vs the all-HDV platoon, as Figs. 16-20), collisions, and the CPU
time per decision (process time of the batched run / (steps x platoons)), each with the
information the controller used. Beside them, the all-HDV platoon and the full-preview QP limit
and the fuel floor of the five-CAV platoon (experiments.limit_sections, the same leaders).

The modules' information: module.spec allows extra observation blocks after a layout's columns
(module.v2x adds the connected vehicle ahead), so a block of the HDVs behind could be defined,
but the shipped modules were trained without one, and no module is trained here: the page runs
them on their own information and says so (``module_contract`` in the result).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from mixedplatoon.controllers.registry import (
    UnknownControllerError,
    default_controllers,
    main_controller,
    record,
)
from mixedplatoon.experiments import common as C

TITLE = "Predictive data-driven control vs deep RL"
TOPOLOGIES = ("00000", "01111")
# the records with default_in predictive
CONTROLLERS = default_controllers("predictive")
HDV_INFORMATION = "no CAV"


def information(name: str) -> str:
    """The table's information column: the record's one-line summary ('' without one)."""
    if name == C.HDV:
        return HDV_INFORMATION
    try:
        return record(name).information_summary
    except UnknownControllerError:
        return ""
MODULE_CONTRACT = (
    "module.spec's ObservationLayout takes extra blocks after its columns (module.v2x's "
    "v2x_ahead is one), so the contract can carry the HDVs behind a CAV; the shipped modules "
    "were trained without such a block and none is trained here, so M_k run on their own "
    "information (vehicle ahead and own subsystem) and the comparison says so")
TABLE_COLUMNS = ("controller", "topology", "information", "n_platoons", "n_collided",
                 "last_dampening_ratio", "running_cost", "fuel_ml_per_s", "mean_speed_mps",
                 "travel_efficiency_pct", "cpu_ms_per_decision")


def run(out_dir: str | Path, quick: bool = False, max_leaders: int | None = None,
        controllers: C.ControllerNames = None, engine: str = "internal", hdv: Any = None,
        skip_missing: bool = True, limits: bool | None = None) -> dict:
    """The comparison of the module docstring; ``limits`` None: the limits except in quick
    runs (the preview QP sweep is the slow part)."""
    from mixedplatoon.data import heldout_leaders, leader_profiles
    from mixedplatoon.metrics import evaluate
    from mixedplatoon.units import MIN_LEADER_DURATION_S

    t0 = time.perf_counter()
    limits = (not quick) if limits is None else limits
    names = C.check_controllers(controllers) if controllers is not None else \
        default_controllers("predictive")
    h = C.make_harness(names, engine, hdv, skip_missing=skip_missing)
    plats = heldout_leaders(MIN_LEADER_DURATION_S)
    n = C.quick_sizes(quick, max_leaders, 4, None)
    plats = C.limit(plats, n)
    lp = leader_profiles(plats)
    rows, vehicles = [], []
    # the all-HDV platoon of five followers: the same for both topologies
    rows.append(C.summary_row(C.HDV, evaluate(C.simulate(h, lp, TOPOLOGIES[0], None)),
                              topology="11111", information=information(C.HDV)))
    for topo in TOPOLOGIES:
        for name in h.available:
            # this page is the QP controllers' comparison: a full run puts every controller
            # behind every leader; quick: the slow ones on one leader (the sweep limit)
            idx = C.leaders_for(name, range(lp.n_platoons), quick, h, sweep=True) if quick \
                else list(range(lp.n_platoons))
            sub = C.subset(lp, idx)
            c0 = time.process_time()
            out = C.simulate(h, sub, topo, name)
            cpu = time.process_time() - c0
            m = evaluate(out)
            row = C.summary_row(name, m, topology=topo,
                                information=information(name))
            row["cpu_ms_per_decision"] = C.fnum(1e3 * cpu / (sub.n_platoons * sub.n_steps))
            ref = C.summary_row(C.HDV, evaluate(C.simulate(h, sub, topo, None)))
            if row.get("mean_speed_mps") and ref.get("mean_speed_mps"):
                row["travel_efficiency_pct"] = C.fnum(
                    100.0 * (row["mean_speed_mps"] / ref["mean_speed_mps"] - 1.0))
            row["n_leaders"] = len(idx)
            rows.append(row)
            vehicles.append(C.vehicles_frame(name, m, topology=topo))
    result: dict[str, Any] = {
        "title": TITLE,
        "table": rows, "table_columns": TABLE_COLUMNS, "notes": h.notes,
        "module_contract": MODULE_CONTRACT, "n_leaders": lp.n_platoons,
        "leaders": [p.id for p in plats], "topologies": list(TOPOLOGIES),
        "skipped": h.skipped, "quick": quick, "engine": engine,
    }
    h.note(MODULE_CONTRACT)
    h.note("travel efficiency: mean speed vs the all-HDV platoon on the same leaders, in %; "
           "cpu_ms_per_decision: process time of the batched run per step and platoon (both "
           "cores' load included)")
    if limits:
        from mixedplatoon.experiments.limit_sections import limit_sections

        rl5 = next((r.get("running_cost") for r in rows
                    if r["controller"] == main_controller() and r.get("topology") == "00000"),
                   None)
        lim = limit_sections(h, lp, 5, rl5)
        for note in lim.pop("notes", []):
            h.note(note)
        result["limits"] = {k: v for k, v in lim.items() if k != "preview_sweep"}
        for key, info in (("linear", "vehicle ahead (train-selected linear law)"),
                          ("preview", "the leader's whole future (not causal): a limit")):
            sec = lim.get(key)
            if not sec:
                continue
            plat = sec["platoon"]
            rows.append({"controller": f"limit: {sec['label']}", "topology": "00000",
                         "information": info, "n_platoons": sec["n_leaders"],
                         "n_collided": sec["n_collided"],
                         **{k: C.fnum(plat.get(k)) for k in (
                             "last_dampening_ratio", "running_cost", "fuel_ml_per_s",
                             "mean_speed_mps")}})
    result["classical_beats_rl"] = [
        f"[{topo}] {s}" for topo in TOPOLOGIES
        for s in C.classical_vs_rl([r for r in rows if r.get("topology") == topo],
                                   "last_dampening_ratio", label="DR (last follower)")]
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    import pandas as pd

    frame = pd.concat(vehicles, ignore_index=True) if vehicles else None
    return C.write_outputs(out_dir, "predictive", result, frame)
