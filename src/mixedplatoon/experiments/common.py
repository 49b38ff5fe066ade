"""Shared harness of the paper experiments (docs/spec.md §10): controllers by name, runs, outputs.

Every experiment compares the shipped RL modules (``rl`` = M_k, ``rl0`` = M_k^0) with IDM HDVs
and the classical CAV controllers in the same harness. A controller that is known to the
project but not registered (yet) in ``controllers.registry``, or whose factory fails (e.g. the
shipped module weights are missing), is *skipped with a recorded note*; a name that is not a
controller at all raises ``UnknownControllerError``.
"""

from __future__ import annotations

import contextvars
import inspect
import json
import math
from collections.abc import Callable, Collection, Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, SupportsFloat, TypeAlias

import numpy as np
import pandas as pd

from mixedplatoon.controllers.registry import (
    CONTROLLERS,
    RECORDS,
    SAFETY_SUFFIX,
    default_controllers,
    is_slow,
    is_user_spec,
    main_controller,
    make_controller,
    paper_labels,
    record,
    report_controllers,
    resolve,
)
from mixedplatoon.fileio import atomic_write_json, atomic_write_text, json_safe
from mixedplatoon.metrics import RunMetrics
from mixedplatoon.metrics import reduction_pct as reduction_pct  # re-exported for the experiments
from mixedplatoon.physics.hdv.registry import hdv_spec
from mixedplatoon.physics.hdv.registry import resolve_hdv as resolve_hdv  # re-exported too
from mixedplatoon.physics.rollout import LeaderProfiles, Rollout
from mixedplatoon.units import MODULE_SIZES

if TYPE_CHECKING:
    from mixedplatoon.physics.rollout import Controller
    from mixedplatoon.progress import Progress

# Controllers every experiment tries, in table order (the all-HDV platoon, HDV, runs beside):
# the registry's records with in_defaults (check_controllers reads them again at each call, so a
# controller registered later with in_defaults joins).
DEFAULT_CONTROLLERS = default_controllers()
# The modules the experiments compare the others against (records of report group proposed
# and ablation, e.g. M_k and M_k^0).
RL_CONTROLLERS = report_controllers()
# controller names as a run() takes them: a sequence, a comma string, or None (the defaults)
ControllerNames: TypeAlias = Sequence[str] | str | None
# The all-HDV platoon of the harness's HDV model (the default model unless --hdv-model says
# otherwise): never "idm", which names only the IDM (robustness, evaluate's calibrated IDM).
HDV = "hdv"
# The label earlier versions gave that platoon; accepted in --controllers and in stored sweep
# cells (same run: an all-HDV cell does not depend on the label), never written.
LEGACY_HDV = "idm"
FIELD = "field"
# the records' paper labels (M_k, M_k^0) and the two reference rows
PAPER_LABELS = {**paper_labels(), HDV: "HDV platoon", FIELD: "field (NGSIM)"}


def hdv_label(params: Any = None) -> str:
    """The legend label of the all-HDV platoon from its loaded parameter set, e.g.
    'HDV (Gipps, tau 1.4 s)' or 'HDV (IDM, T 1.49 s)' (None: the default HDV model)."""
    from mixedplatoon.physics.hdv.registry import model_of

    p = resolve_hdv(params)
    name = model_of(p).short_label
    for attr, sym in (("reaction_time_s", "tau"), ("time_gap_s", "T")):
        value = getattr(p, attr, None)
        if value is not None and (attr != "reaction_time_s" or float(np.mean(value)) > 0):
            return f"HDV ({name}, {sym} {float(np.mean(value)):.3g} s)"
    return f"HDV ({name})"


def legend_label(name: str, h: Harness | None = None) -> str:
    """A controller's label in figures: the paper's names for the modules, the HDV model for
    the all-HDV platoon (hdv_label of the harness's parameters), else the registry name."""
    if name == HDV:
        return hdv_label(h.hdv if h is not None else None)
    return PAPER_LABELS.get(name, name)


class ExperimentError(ValueError):
    """Experiment settings that cannot be used (names the setting and the value)."""


@dataclass
class Harness:
    """Which controllers run, with which HDV model and engine; notes of skipped ones."""

    controllers: tuple[str, ...]
    engine: str = "internal"
    hdv: object = field(default_factory=resolve_hdv)  # a physics.hdv parameter set
    notes: list[str] = field(default_factory=list)
    available: tuple[str, ...] = ()
    skipped: dict[str, str] = field(default_factory=dict)

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)


def parse_controller_names(names: ControllerNames, defaults: tuple[str, ...],
                           skip: Collection[str], check: Callable[[str, str], None]
                           ) -> tuple[str, ...]:
    """Controller names from a comma string or a sequence: stripped, lower case, each once, in
    order; ``defaults`` for None; names in ``skip`` dropped; ``check(name as given, key)``
    raises for a name the caller does not know."""
    if names is None:
        return defaults
    if isinstance(names, str):
        names = [n for n in names.split(",") if n.strip()]
    out: list[str] = []
    for n in names:
        key = n.strip() if is_user_spec(n) else n.strip().lower()  # paths keep their case
        if key in skip:
            continue
        check(n, key)
        if key not in out:
            out.append(key)
    return tuple(out)


def _check_known(name: str, key: str) -> None:
    if key in RECORDS and key not in CONTROLLERS:
        return  # a built-in record whose factory is not registered: make_harness skips it
    # a registered name, or a controller of the user (file.py:factory, module:factory,
    # policy.onnx), loaded and registered under ``key`` (UnknownControllerError otherwise)
    resolve(name)


def check_controllers(names: ControllerNames) -> tuple[str, ...]:
    """Validate controller names (comma string or sequence); unknown names raise. The all-HDV
    platoon ('hdv', formerly 'idm') and the field are always part of the comparison: naming
    them adds nothing."""
    return parse_controller_names(names, default_controllers(), (HDV, LEGACY_HDV, FIELD),
                                  _check_known)


def make_harness(controllers: ControllerNames = None, engine: str = "internal",
                 hdv: Any = None,
                 *, skip_missing: bool = False) -> Harness:
    """A Harness: validates names, probes each controller once.

    A controller that cannot be built (missing or corrupt module file, bad settings) is an
    ExperimentError; with ``skip_missing`` it is skipped with a recorded note instead."""
    from mixedplatoon.engines import check_engine

    check_engine(engine)  # the name, and for SUMO that it is installed
    names = check_controllers(controllers)
    params = resolve_hdv(hdv)  # None: the default HDV; 'model[:preset]'; or a parameter set
    h = Harness(names, engine=engine, hdv=params)
    avail = []
    for n in names:
        if n.removesuffix(SAFETY_SUFFIX) not in CONTROLLERS:
            known = RECORDS.get(n.removesuffix(SAFETY_SUFFIX))
            h.skipped[n] = (f"{n}: not registered in controllers.registry yet"
                            + (f" ({known.description})" if known else ""))
            h.note(f"skipped {h.skipped[n]}")
            continue
        try:
            probe = make_controller(n)
            # loads every module size an experiment may need (a controller of some sizes
            # only, e.g. an ONNX module, says which in ``module_sizes``)
            for k in getattr(probe, "module_sizes", MODULE_SIZES):
                probe.reset(1, (0,) * k)
        except Exception as exc:  # noqa: BLE001 - an error, or recorded with skip_missing
            why = f"{n}: could not be built: {type(exc).__name__}: {exc}"
            if not skip_missing:
                if isinstance(exc, ValueError | OSError):
                    raise ExperimentError(
                        f"controller {why} (--skip-missing skips it with a note)") from exc
                raise
            h.skipped[n] = why
            h.note(f"skipped {h.skipped[n]}")
            continue
        avail.append(n)
    h.available = tuple(avail)
    return h


def accepts_option(name: str, option: str) -> bool:
    """Whether controller ``name`` takes keyword ``option``; for ``strategy`` the registry
    decides (registry.uses_strategy: subsystem controllers such as rl, rl0, mpc)."""
    from mixedplatoon.controllers import registry

    if option == "strategy" and hasattr(registry, "uses_strategy"):
        return bool(registry.uses_strategy(name))
    return _signature_accepts(name, option)


@lru_cache(maxsize=64)
def _signature_accepts(name: str, option: str) -> bool:
    factory = CONTROLLERS[name][0]
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return False
    return option in sig.parameters


def build(name: str, strategy: str | None = None) -> Controller:
    """A fresh controller; ``strategy`` only for controllers that take it."""
    if strategy is not None and accepts_option(name, "strategy"):
        return make_controller(name, strategy=strategy)
    return make_controller(name)


# The progress of the experiment being run (set by catalog.run): one step per batched run.
RUN_PROGRESS: contextvars.ContextVar[Progress | None] = contextvars.ContextVar(
    "run_progress", default=None)


def simulate(h: Harness, leaders: LeaderProfiles, topology: Sequence[int] | str | int,
             name: str | Controller | None,
             strategy: str | None = None) -> Rollout:
    """One batched run on the harness's engine; ``name`` None or 'hdv' -> all HDV; a registry
    name, or a controller object (reset + __call__) that is used as given."""
    from mixedplatoon.engines import get_engine

    sim = get_engine(h.engine)
    if name is None or (isinstance(name, str) and name == HDV):
        n = len(topology) if not isinstance(topology, int) else topology
        out = sim(leaders, "1" * n, None, h.hdv)
    else:
        ctrl = build(name, strategy) if isinstance(name, str) else name
        out = sim(leaders, topology, ctrl, h.hdv)
    bar = RUN_PROGRESS.get()
    if bar is not None:
        label = name if isinstance(name, str) else HDV if name is None else type(name).__name__
        bar.set_postfix(f"last: {label}")
        bar.update()
    return out


def subset(leaders: LeaderProfiles, idx: Sequence[int]) -> LeaderProfiles:
    """The leaders ``idx`` of a LeaderProfiles, trimmed to their longest valid horizon."""
    rows = np.asarray(list(idx), dtype=int)
    horizon = int(leaders.n_samples[rows].max())
    ids = tuple(leaders.ids[i] for i in rows) if leaders.ids else ()
    return LeaderProfiles(
        leaders.position_m[rows, :horizon], leaders.speed_mps[rows, :horizon],
        leaders.accel_mps2[rows, :horizon], leaders.length_m[rows], leaders.n_samples[rows],
        ids, leaders.dt_s,
    )


# ------------------------------------------------------------------------------ numbers
def fnum(x: SupportsFloat | None) -> float | None:
    """JSON-safe float (NaN/inf -> None)."""
    return None if x is None else json_safe(float(x))


def t_interval(values: Iterable[float | None], level: float = 0.95) -> dict:
    """Mean and two-sided Student-t confidence interval of the mean."""
    from scipy.special import stdtrit  # Student-t quantile (scipy ships with osqp / SB3)

    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    n = v.size
    if n == 0:
        return {"mean": None, "lo": None, "hi": None, "n": 0, "method": "t"}
    m = float(v.mean())
    if n == 1:
        return {"mean": m, "lo": None, "hi": None, "n": 1, "method": "t"}
    half = float(stdtrit(n - 1, 0.5 + level / 2) * v.std(ddof=1) / math.sqrt(n))
    return {"mean": m, "lo": m - half, "hi": m + half, "n": int(n), "method": "t"}


def summary_row(label: str, metrics: RunMetrics, **extra: Any) -> dict:
    """One table row: platoon means over non-collided runs, collided count beside."""
    s = metrics.summary()
    means = s["means"]
    row = {"controller": label, "n_platoons": s["n_platoons"], "n_collided": s["n_collided"],
           "n_averaged": s["n_averaged"]}
    for key in ("dampening_ratio", "last_dampening_ratio", "control_efficiency_cost",
                "comfort_cost", "running_cost", "fuel_ml_per_s", "mean_speed_mps",
                "min_speed_mps", "min_gap_m", "min_time_gap_s", "share_time_gap_below_0_6"):
        row[key] = fnum(means.get(key))
    row["per_vehicle"] = s["per_vehicle"]
    row.update(extra)
    return row


def pooled_share_below(metrics: RunMetrics, roles_kept: Sequence[str] = ("cav", "hdv")
                       ) -> float | None:
    """Share of all follower steps (non-collided leaders) with a time gap < g_t = 0.6 s:
    per-vehicle shares weighted by their valid steps (steps below v = 0.1 m/s count as safe,
    as in metrics)."""
    veh = metrics.vehicles
    keep = (~veh["collided"].to_numpy(bool)) & veh["role"].isin(roles_kept).to_numpy()
    share = veh.loc[keep, "share_time_gap_below_0_6"].to_numpy(float)
    steps = veh.loc[keep, "valid_steps"].to_numpy(float)
    ok = np.isfinite(share)
    if not ok.any() or steps[ok].sum() == 0:
        return None
    return float((share[ok] * steps[ok]).sum() / steps[ok].sum())


def vehicles_frame(label: str, metrics: RunMetrics, **columns: Any) -> pd.DataFrame:
    df = metrics.vehicles.copy()
    df.insert(0, "controller", label)
    for k, v in columns.items():
        df.insert(1, k, v)
    return df


def write_outputs(out_dir: str | Path, name: str, result: dict, vehicles: pd.DataFrame | None
                  ) -> dict:
    """out_dir/metrics.json and out_dir/<name>_vehicles.csv, atomically; returns ``result``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if vehicles is not None:
        csv_path = out / f"{name}_vehicles.csv"
        atomic_write_text(csv_path, vehicles.to_csv(index=False))
        result.setdefault("files", {})["vehicles_csv"] = csv_path.name
    result["experiment"] = name
    atomic_write_json(out / "metrics.json", json_safe(result))
    return result


def comparison(quantity: str, paper: float | None, project: float | None, unit: str = "%",
               higher_is_better: bool | None = True,
               note: str = "") -> dict:
    """One 'paper vs project' line of an experiment's result (rendered by the report)."""
    return {"quantity": quantity, "paper": fnum(paper), "project": fnum(project), "unit": unit,
            "higher_is_better": higher_is_better, "note": note}


def vehicle_mean(row: dict, key: str, index: int) -> float | None:
    per = row.get("per_vehicle", {}).get(key, [])
    return fnum(per[index]) if index < len(per) else None


def classical_vs_rl(rows: Sequence[dict], key: str, lower_is_better: bool = True,
                    rl_names: Sequence[str] = RL_CONTROLLERS, label: str | None = None
                    ) -> list[str]:
    """Sentences naming every classical controller that beats an RL module on ``key``."""
    by = {r["controller"]: r for r in rows}
    out = []
    for rl in rl_names:
        if rl not in by or by[rl].get(key) is None:
            continue
        for name, r in by.items():
            if name in (*RL_CONTROLLERS, HDV, FIELD) or r.get(key) is None:
                continue
            a, b = r[key], by[rl][key]
            better = a < b if lower_is_better else a > b
            if better:
                out.append(f"{name} beats {PAPER_LABELS.get(rl, rl)} on {label or key}: "
                           f"{a:.4g} vs {b:.4g}.")
    return out


def limit(items: Sequence, n: int | None) -> list:
    items = list(items)
    return items if n is None else items[: max(int(n), 1)]


def quick_sizes(quick: bool, max_leaders: int | None, quick_n: int, full_n: int | None = None
                ) -> int | None:
    """How many leaders an experiment uses: max_leaders if given, else quick_n / full_n."""
    if max_leaders is not None:
        if int(max_leaders) < 1:
            raise ExperimentError(f"max_leaders must be >= 1, got {max_leaders}")
        return int(max_leaders)
    return quick_n if quick else full_n


# Controllers of cost class 'slow' (registry records; the MPC: one OSQP solve per platoon,
# subsystem and step) run on fewer leaders (and, in sweeps, topology seeds), noted.
MPC_LEADERS = {(True, False): 1, (False, False): 12, (True, True): 1, (False, True): 6}
# a section that reruns experiments at a fixed size sets its own table here (hdv_sensitivity)
MPC_LEADERS_SET: contextvars.ContextVar[dict[tuple[bool, bool], int] | None] = \
    contextvars.ContextVar("mpc_leaders", default=None)
MPC_SWEEP_SEEDS = {True: 1, False: 2}
# False: the slow controllers run behind every leader and topology seed, as the others do
# (`--no-slow-budget`; hours of CPU for DeeP-LCC on the 15-follower platoons)
SLOW_BUDGET: contextvars.ContextVar[bool] = contextvars.ContextVar("slow_budget", default=True)


def budgeted(name: str) -> bool:
    """Whether controller ``name`` runs on the reduced budget of cost class slow here."""
    return is_slow(name) and SLOW_BUDGET.get()


def quick_sweep_skip() -> tuple[str, ...]:
    """The default controllers a quick sweep leaves out: those of cost class slow (named in
    ``controllers`` they run)."""
    return tuple(c for c in default_controllers() if is_slow(c))


def quick_sweep_controllers(controllers: ControllerNames, quick: bool) -> ControllerNames:
    """The controllers of a sweep: as given, or for a quick run without a choice the defaults
    less quick_sweep_skip()."""
    if not quick or controllers is not None:
        return controllers
    return tuple(c for c in default_controllers() if not is_slow(c))


def sweep_harness(controllers: ControllerNames, quick: bool, engine: str, hdv: str | None,
                  skip_missing: bool = False) -> tuple[str, Harness]:
    """(the canonical 'model:preset' HDV spec, part of every cell key; the Harness) of a
    sweep: quick_sweep_controllers, with a note when a quick run leaves controllers out."""
    hdv = hdv_spec(hdv)
    h = make_harness(quick_sweep_controllers(controllers, quick), engine, hdv,
                     skip_missing=skip_missing)
    if quick and controllers is None:
        h.note(f"quick run: {', '.join(quick_sweep_skip())} left out of the default "
               "controllers (slow); pass controllers=... / --controllers to include it")
    return hdv, h


def sweep_seeds(seeds: Sequence[int] | None, seed: int, quick: bool) -> tuple[int, ...]:
    """The topology seeds of a sweep: as given, else ``seed`` (quick) or the five from it."""
    if seeds is not None:
        return tuple(seeds)
    return (seed,) if quick else tuple(range(seed, seed + 5))


def leaders_for(name: str, idx: Sequence[int], quick: bool, h: Harness, sweep: bool = False
                ) -> list[int]:
    """Leader indices a controller runs on: all, except for a slow one (limited, noted)."""
    idx = list(idx)
    if not budgeted(name):
        return idx
    n = (MPC_LEADERS_SET.get() or MPC_LEADERS)[(bool(quick), bool(sweep))]
    if len(idx) > n:
        h.note(f"{name} runs on the first {n} of {len(idx)} leaders only (cost class slow: "
               f"{record(name).description}); its rows average over those")
    return idx[:n]


def seeds_for(name: str, seeds: Sequence[int], quick: bool, h: Harness) -> tuple[int, ...]:
    """Topology seeds a controller runs in a sweep: all, except for a slow one (limited, noted)."""
    seeds = tuple(seeds)
    if not budgeted(name) or len(seeds) <= MPC_SWEEP_SEEDS[bool(quick)]:
        return seeds
    n = MPC_SWEEP_SEEDS[bool(quick)]
    h.note(f"{name} runs topology seeds {list(seeds[:n])} only of {list(seeds)}")
    return seeds[:n]


def paper_lines(quantity: str, paper: float | None, values: dict, unit: str = "%",
                higher_is_better: bool = True, main: str | None = None) -> list[dict]:
    """Comparison lines for one paper number: the RL module's value (``main``, default the
    registry's main_controller; None when it did not run) and the best of the other
    controllers, named."""
    main = main or main_controller() or ""
    lines = [comparison(f"{quantity} ({PAPER_LABELS.get(main, main)})", paper,
                        values.get(main), unit, higher_is_better)]
    others = {k: v for k, v in values.items()
              if k not in (*RL_CONTROLLERS, HDV, FIELD) and v is not None}
    if others:
        pick = max if higher_is_better else min
        best = pick(others, key=lambda name: others[name])
        lines.append(comparison(f"{quantity} (best classical: {best})", paper, others[best],
                                unit, higher_is_better))
    return lines


def merge_identical(series: dict[str, Any]) -> dict[str, Any]:
    """Figure series with the same numbers drawn once, their labels joined by ' = ' (e.g.
    lcc, which with no HDV behind a CAV is ctg): a figure keeps at most MAX_SERIES lines
    without leaving a controller out."""
    def key(v: Any) -> str:
        return json.dumps(json_safe(v), sort_keys=True, default=str)

    groups: dict[str, list[str]] = {}
    first: dict[str, Any] = {}
    for label, value in series.items():
        k = key(value)
        groups.setdefault(k, []).append(label)
        first.setdefault(k, value)
    return {" = ".join(labels): first[k] for k, labels in groups.items()}
