"""The robustness suite: the plan of cells, their resumable run, the table and the outputs."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from mixedplatoon.controllers.registry import is_slow, record
from mixedplatoon.experiments.common import ControllerNames, budgeted
from mixedplatoon.experiments.robustness.cells import _probe, check_controllers, run_cell
from mixedplatoon.experiments.robustness.conditions import (
    HDV_REFERENCE,
    LINE_FAMILIES,
    MPC_LEADERS,
    NAME,
    QUICK_LEADERS,
    QUICK_TOPOLOGIES,
    RL_CONTROLLERS,
    SAFETY_SUFFIX,
    SYNTH_HDV_V0_FACTOR,
    TITLE,
    TOPOLOGIES,
    Condition,
    RobustnessError,
    controllers_by_default,
    select_conditions,
)
from mixedplatoon.experiments.robustness.text import rows_of
from mixedplatoon.fileio import atomic_write_json, atomic_write_text, json_safe
from mixedplatoon.physics.idm import IDM_PRESETS
from mixedplatoon.runner import CellStore, run_tasks
from mixedplatoon.units import (
    FREE_FLOW_SPEED_MPS,
    MIN_LEADER_DURATION_S,
)


# ------------------------------------------------------------------------------ the suite
@dataclass
class Plan:
    controllers: tuple[str, ...]
    skipped: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def plan_controllers(controllers: ControllerNames, safety: bool, skip_missing: bool = False
                     ) -> Plan:
    """Labels to run (with '+safety' variants when asked); a controller that cannot be built is
    an error, or with ``skip_missing`` skipped with why."""
    names = check_controllers(controllers)
    plan = Plan(())
    run: list[str] = []
    for n in names:
        base = n.removesuffix(SAFETY_SUFFIX)
        if base != HDV_REFERENCE:
            why = _probe(base)
            if why is not None and not skip_missing:
                raise RobustnessError(f"controller {base}: could not be built ({why}) "
                                      "(--skip-missing skips it with a note)")
            if why is not None:
                msg = (f"{base}: skipped, could not be built ({why})" if base not in
                       RL_CONTROLLERS else f"{base}: shipped RL modules not available, "
                       f"skipped ({why})")
                plan.skipped[base] = msg
                if msg not in plan.notes:
                    plan.notes.append(msg)
                continue
        labels = [n]
        if safety and base != HDV_REFERENCE and not n.endswith(SAFETY_SUFFIX):
            labels.append(n + SAFETY_SUFFIX)
        run += [x for x in labels if x not in run]
    if HDV_REFERENCE not in run:
        run.append(HDV_REFERENCE)
    plan.controllers = tuple(run)
    return plan


def _cell_key(controller: str, cond: Condition, topology: str, engine: str, hdv: str,
              n_leaders: int | None, seed: int) -> dict:
    return {"experiment": NAME, "controller": controller, "condition": cond.to_dict(),
            "topology": topology, "engine": engine, "hdv": hdv, "n_leaders": n_leaders,
            "seed": seed}


def build_cells(plan: Plan, conditions: Sequence[Condition], topologies: Sequence[str],
                engine: str, hdv: str, quick: bool, n_leaders: int | None, seed: int) -> list[dict]:
    cells = []
    for topo in topologies:
        for cond in conditions:
            for label in plan.controllers:
                if label == HDV_REFERENCE and not cond.affects_hdvs:
                    continue  # an all-HDV platoon is the same as nominal under CAV conditions
                if label != HDV_REFERENCE and cond.hdv_only and "1" not in topo:
                    continue  # an HDV shift does nothing to a platoon without HDVs
                n = n_leaders
                if budgeted(label) and cond.leaders == "heldout":
                    n = min(n or 10**9, MPC_LEADERS[quick])
                cells.append(_cell_key(label, cond, topo, engine, hdv, n, seed))
    return cells


TABLE_COLUMNS = ("topology", "condition", "controller", "n_platoons", "n_collided",
                 "min_gap_m", "min_time_gap_s", "cav_share_below_0_6", "last_dampening_ratio",
                 "dampening_ratio", "fuel_ml_per_s")


def _table(cells: list[dict], results: list[dict]) -> list[dict]:
    rows = []
    for key, res in zip(cells, results, strict=True):
        cond = key["condition"]
        row = {"topology": key["topology"], "condition": cond["name"],
               "family": cond["family"], "level": cond["level"], "unit": cond["unit"],
               "controller": key["controller"]}
        row.update({k: v for k, v in res.items() if k not in ("platoons", "leaders",
                                                               "collided_leaders", "safety")})
        row["collided_leaders"] = res["collided_leaders"]
        if "safety" in res:
            s = res["safety"]
            row["safety_interventions"] = s["interventions"]
            row["safety_unsafe_steps"] = s["unsafe_steps"]
        rows.append(row)
    return rows


def run(out_dir: str | Path, *, quick: bool = False, controllers: ControllerNames = None,
        conditions: Sequence[str] | str | None = None, safety: bool = False,
        topologies: Sequence[str] | None = None, engine: str = "internal", workers: int = 1,
        ray_address: str | None = None, max_leaders: int | None = None, seed: int = 0,
        hdv: str = "calibrated", figures: bool = True, progress: bool = False,
        skip_missing: bool = False) -> dict:
    """Run the robustness suite into ``out_dir``; returns the result dict (also metrics.json).

    Writes out_dir/metrics.json, robustness_table.csv (one row per topology, condition and
    controller), robustness_platoons.csv (one row per platoon), figures/*.png and resumable
    cells under out_dir/cells. quick: the quick conditions, QUICK_LEADERS held-out leaders.
    """
    from mixedplatoon.engines import check_engine
    from mixedplatoon.topology import parse_topology

    t0 = time.perf_counter()
    check_engine(engine)
    if hdv not in IDM_PRESETS:
        raise RobustnessError(f"unknown HDV preset {hdv!r}: use one of {', '.join(IDM_PRESETS)}")
    notes_quick = []
    if topologies is None:
        topologies = QUICK_TOPOLOGIES if quick else TOPOLOGIES
        if quick and tuple(topologies) != TOPOLOGIES:
            notes_quick.append(f"quick run: topologies {', '.join(topologies)} only (of "
                               f"{', '.join(TOPOLOGIES)}); pass topologies=... to run others")
    topologies = tuple("".join(map(str, parse_topology(t))) for t in topologies)
    if max_leaders is not None and int(max_leaders) < 1:
        raise RobustnessError(f"max_leaders must be >= 1, got {max_leaders}")
    n_leaders = int(max_leaders) if max_leaders is not None else (QUICK_LEADERS if quick
                                                                  else None)
    conds = select_conditions(conditions, quick)
    plan = plan_controllers(controllers_by_default(quick=True) if quick and controllers is None
                            else controllers, safety, skip_missing)
    plan.notes.extend(notes_quick)
    if quick and controllers is None:
        plan.notes.append("quick run: mpc is left out of the default controllers (slow); "
                          "pass controllers=... / --controllers to include it")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cells = build_cells(plan, conds, topologies, engine, hdv, quick, n_leaders, seed)
    store = CellStore(out / "cells")
    results = run_tasks(run_cell, cells, workers=workers, ray_address=ray_address, store=store,
                        desc="robustness cells", progress=progress)
    rows = _table(cells, results)
    platoon_rows = [{"topology": k["topology"], "condition": k["condition"]["name"],
                     "controller": k["controller"], **p}
                    for k, r in zip(cells, results, strict=True) for p in r["platoons"]]
    notes = list(plan.notes)
    n_held = len(next((r["leaders"] for k, r in zip(cells, results, strict=True)
                       if k["condition"]["leaders"] == "heldout"
                       and not is_slow(k["controller"])), []))
    notes.append(f"held-out NGSIM leaders of >= {MIN_LEADER_DURATION_S:g} s: {n_held} per "
                 "data-based cell; the synthetic conditions have one leader each (n = 1)")
    for c in dict.fromkeys(c.removesuffix(SAFETY_SUFFIX) for c in plan.controllers
                           if budgeted(c)):
        notes.append(f"{c} runs on the first {MPC_LEADERS[quick]} held-out leader(s) only "
                     f"(cost class slow: {record(c).description})")
    notes.append("collided platoons are counted (n_collided of n_platoons) and left out of "
                 "every other index; min gap / min time gap are the worst case over the "
                 "platoons that did not collide")
    if any(c.hdv_only for c in conds) and any("1" not in t for t in topologies):
        notes.append("HDV-shift conditions are not run for CAV controllers on platoons "
                     "without HDVs (they would equal nominal); the all-HDV reference is")
    notes.append(f"'{HDV_REFERENCE}': the same platoon with every follower an IDM HDV, run on "
                 "the conditions that act on HDVs or the leader")
    notes.append(f"hard-brake conditions: the HDVs' desired speed v0 is set to "
                 f"{SYNTH_HDV_V0_FACTOR:g} v_f = {SYNTH_HDV_V0_FACTOR * FREE_FLOW_SPEED_MPS:.1f} "
                 "m/s (the calibrated v0 is below v_f, so no IDM equilibrium at v_f exists); "
                 "other IDM parameters calibrated")
    if safety:
        notes.append("'+safety': the controller wrapped in controllers.safety.SafetyFilter "
                     "(margin 0.5 m); its no-collision guarantee assumes no lag, delay, noise "
                     "or loss, so those conditions test it outside its assumptions")
    result = {
        "title": TITLE, "experiment": NAME, "table": rows, "table_columns": list(TABLE_COLUMNS),
        "conditions": [c.to_dict() for c in conds], "topologies": list(topologies),
        "controllers": list(plan.controllers), "skipped": plan.skipped, "notes": notes,
        "engine": engine, "hdv": hdv, "quick": quick, "safety": safety, "seed": seed,
        "n_cells": len(cells), "figures": [], "comparisons": [],
    }
    atomic_write_text(out / "robustness_table.csv",
                      pd.DataFrame(rows).drop(columns=["collided_leaders"]).to_csv(index=False))
    atomic_write_text(out / "robustness_platoons.csv",
                      pd.DataFrame(platoon_rows).to_csv(index=False))
    result["files"] = {"table_csv": "robustness_table.csv",
                       "platoons_csv": "robustness_platoons.csv"}
    if figures:
        result["figures"] = make_figures(result, out / "figures")
    result["wall_s"] = round(time.perf_counter() - t0, 2)
    atomic_write_json(out / "metrics.json", json_safe(result))
    return result


def make_figures(result: Mapping, fig_dir: Path) -> list[str]:
    """The heat map and the DR lines of every topology (paths relative to the output)."""
    from mixedplatoon.plotting.robustness import plot_family_lines, plot_heatmap

    out = []
    for topo in result["topologies"]:
        rows = rows_of(result, topo)
        out.append("figures/" + plot_heatmap(rows, topo, fig_dir / f"heatmap_{topo}.png").name)
        if any(r["family"] in dict(LINE_FAMILIES) for r in rows):
            path = plot_family_lines(rows, topo, fig_dir / f"dr_lines_{topo}.png", LINE_FAMILIES,
                                     HDV_REFERENCE, SAFETY_SUFFIX)
            out.append("figures/" + path.name)
    return out
