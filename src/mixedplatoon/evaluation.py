"""Evaluate a control module M_k behind many leaders, with baselines (`mixedplatoon evaluate`).

A pure-CAV subsystem of k CAVs (topology ``'0' * k``) runs behind every leader of a set (the
held-out split by default, the training split, or user data in any supported format), driven
by the module under a strategy: ``cooperative`` (one M_k), ``non-cooperative`` (k x M_1) or a
partition such as ``2-2-1`` (must sum to k). Baselines on the *same* leaders:

- ``idm``: the calibrated IDM HDV platoon (k HDVs);
- ``ctg`` / ``ctg-ff``: the linear constant-time-gap controllers of controllers.registry;
- ``field``: the recorded followers. A leader whose own record holds >= k followers is compared
  directly; otherwise the shipped chains of k + 1 vehicles that start with that leader's pair
  are used (the module is re-run behind the chain's leader, over the chain's common frames).
  Leaders without such a chain are listed; when none has one, the IDM platoon stands in and the
  output says so (docs/spec.md §9).

Every section holds ``vehicles`` (per-vehicle records averaged over the non-collided leaders,
keys of `mixedplatoon simulate`), ``platoon`` (means over leaders), ``per_leader`` and the
collided leaders, which are never averaged in silently (metrics.aggregate_platoons). The
the targets of the evaluation are checked in ``targets`` (pass / fail / n/a with the numbers).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import cast

import numpy as np

from mixedplatoon.controllers.rl import (
    ModuleController,
    ModuleError,
    check_module_size,
    load_numpy_policy,
)
from mixedplatoon.data.model import DataError, FieldPlatoon, VehicleTrack, leader_profiles
from mixedplatoon.metrics import EXTRA_VEHICLE_KEYS, VEHICLE_KEYS, RunMetrics, evaluate
from mixedplatoon.metrics import reduction_pct as reduction
from mixedplatoon.topology import TopologyError, strategy_partition, vehicle_roles
from mixedplatoon.units import MIN_LEADER_DURATION_S, SAFE_TIME_GAP_S

BASELINES = ("field", "idm", "ctg", "ctg-ff")
DEFAULT_MIN_DURATION_S = MIN_LEADER_DURATION_S

# Targets of the held-out evaluation (paper Sec. 4.2; docs/spec.md §10).
TARGET_DR_CAV5 = 0.32
TARGET_FUEL_DECREASE_PCT = 28.0
TARGET_FIELD_REDUCTIONS_PCT = {"dampening_ratio": 36.3, "comfort_cost": 53.9,
                               "fuel_ml_per_s": 11.8}
TARGET_TIME_GAP_SHARE = 0.99
BETTER_RTOL = 1e-6  # "better than ctg" means lower by more than float round-off


class EvaluationError(ValueError):
    """Evaluation settings that cannot be used (names the setting and the value)."""


# ------------------------------------------------------------------------------ inputs
def parse_module_size(k) -> int:
    """1..5 from an int or a string; anything else raises ModuleError naming the value."""
    if isinstance(k, str):
        text = k.strip()
        if not text.lstrip("-").isdigit():
            raise ModuleError(f"module size {k!r} is not an integer 1..5")
        k = int(text)
    return check_module_size(k)


def strategy_sizes(strategy: str, k: int) -> tuple[int, ...]:
    """Module sizes of a strategy for k CAVs; a partition must sum to k (EvaluationError)."""
    try:
        return tuple(strategy_partition(strategy, k))
    except TopologyError as exc:
        raise EvaluationError(f"--strategy {strategy!r} for --module {k}: {exc}") from exc


def load_leaders(spec: str, min_duration_s: float | None = DEFAULT_MIN_DURATION_S
                 ) -> list[FieldPlatoon]:
    """'heldout' (default), 'train', shipped ids, or a path in any supported format."""
    from mixedplatoon.data import resolve_leaders

    try:
        platoons = list(resolve_leaders(spec, min_duration_s))
    except FileNotFoundError as exc:
        raise EvaluationError(f"--leaders {spec!r}: {exc}") from exc
    except (DataError, KeyError, ValueError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        raise EvaluationError(
            f"--leaders {spec!r}: {msg} (use 'heldout', 'train', a shipped id or a data file)"
        ) from exc
    return platoons


class FileModuleController(ModuleController):
    """ModuleController whose subsystems of the file's size use the module in ``module_file``
    (the other sizes come from the shipped modules or ``modules_dir``)."""

    def __init__(self, module_file, **options):
        super().__init__(**options)
        self.module_file = Path(module_file)
        self._file_policy = load_numpy_policy(self.module_file)
        self.file_k = self._file_policy.k

    def policy_for(self, k: int):
        return self._file_policy if k == self.file_k else super().policy_for(k)


def module_controller(k: int, strategy: str = "cooperative", energy_weight: float = 2.5,
                      preset: str = "default", module_file=None, modules_dir=None
                      ) -> ModuleController:
    """The module controller of an evaluation, with every module it needs loaded (errors now,
    naming the file, not at the first simulation step)."""
    k = parse_module_size(k)
    sizes = strategy_sizes(strategy, k)
    options = {"energy_weight": energy_weight, "strategy": strategy, "preset": preset,
               "modules_dir": modules_dir}
    if module_file is not None:
        file_ctrl = FileModuleController(module_file, **options)
        ctrl: ModuleController = file_ctrl
        if file_ctrl.file_k not in sizes:
            need = ", ".join(f"M_{s}" for s in sorted(set(sizes)))
            raise ModuleError(
                f"{module_file}: this module controls {file_ctrl.file_k} CAVs "
                f"(M_{file_ctrl.file_k}), "
                f"but --module {k} --strategy {strategy} needs {need}")
    else:
        ctrl = ModuleController(**options)
    ctrl.reset(1, (0,) * k)  # loads every module: a missing file raises ModuleError here
    return ctrl


# ------------------------------------------------------------------------------ runs
def _engine(name: str):
    from mixedplatoon.engines import get_engine

    try:
        return get_engine(name)
    except ValueError as exc:
        raise EvaluationError(f"--engine: {exc}") from exc


def run_controller(leaders: Sequence[FieldPlatoon], k: int, controller, engine: str = "internal",
                   hdv=None):
    """Rollout of k CAVs (controller) or, with controller None, k IDM HDVs behind leaders."""
    from mixedplatoon.physics.idm import idm_preset

    hdv = hdv if hdv is not None else idm_preset("calibrated")
    lp = leader_profiles(list(leaders))
    if controller is None:
        return _engine(engine)(lp, "1" * k, None, hdv)
    return _engine(engine)(lp, "0" * k, controller, hdv)


def pooled_share_below(metrics: RunMetrics, roles_kept=("cav", "hdv")) -> float | None:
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


def _records(metrics: RunMetrics, topology) -> list[dict]:
    s = metrics.summary()
    role = vehicle_roles(topology)
    veh = metrics.vehicles
    out = []
    for i, r in enumerate(role):
        rec = {"index": i, "role": r}
        for key in VEHICLE_KEYS[2:] + EXTRA_VEHICLE_KEYS:
            if key == "collisions":
                rec[key] = int(veh.loc[veh["index"] == i, "collisions"].sum())
            else:
                vals = s["per_vehicle"].get(key, [])
                rec[key] = vals[i] if i < len(vals) else None
        out.append(rec)
    return out


def section(label: str, metrics: RunMetrics, topology, **extra) -> dict:
    """One result section: vehicles (averaged over non-collided leaders), platoon, per_leader."""
    s = metrics.summary()
    platoon = {k: v for k, v in s["means"].items()}
    platoon["share_time_gap_below_0_6_pooled"] = pooled_share_below(metrics)
    per_leader = []
    for b in range(len(metrics.platoons)):
        rec = metrics.platoon_record(b)
        per_leader.append({"id": rec["leader_id"], "collided": rec["collided"],
                           "platoon": rec, "vehicles": metrics.vehicle_records(b)})
    out = {"label": label, "n_leaders": s["n_platoons"], "n_collided": s["n_collided"],
           "collided": s["collided"], "averaged_over": s["averaged_over"],
           "n_averaged": s["n_averaged"], "vehicles": _records(metrics, topology),
           "platoon": platoon, "per_leader": per_leader}
    out.update(extra)
    return out


def _first_followers(p: FieldPlatoon, k: int) -> FieldPlatoon:
    return replace(p, vehicles=p.vehicles[: k + 1])


def _leader_only(p: FieldPlatoon) -> FieldPlatoon:
    lead = p.leader
    track = VehicleTrack(lead.vehicle_id, lead.position_m, lead.speed_mps, lead.accel_mps2,
                         lead.length_m)
    return replace(p, vehicles=(track,))


def field_platoons(leaders: Sequence[FieldPlatoon], k: int) -> tuple[list, list[str]]:
    """For each leader a field platoon with k recorded followers: its own record when it holds
    >= k followers, else the longest shipped chain of k + 1 vehicles starting with its pair.
    Returns (platoons, ids of leaders without one)."""
    from mixedplatoon.data.shipped import shipped_chains

    found, missing = [], []
    need = [p for p in leaders if len(p.followers) < k]
    by_pair: dict[str, FieldPlatoon] = {}
    if need:
        ids = {p.id for p in need}
        for c in shipped_chains("all", "all", MIN_LEADER_DURATION_S, k + 1, k + 1):
            rid = c.records[0].id
            if rid in ids and (rid not in by_pair or c.n_samples > by_pair[rid].n_samples):
                by_pair[rid] = c.to_platoon()
    for p in leaders:
        if len(p.followers) >= k:
            found.append(_first_followers(p, k))
        elif p.id in by_pair:
            found.append(by_pair[p.id])
        else:
            missing.append(p.id)
    return found, missing


def evaluate_module(k, strategy: str = "cooperative", leaders: str | Sequence = "heldout",
                    baselines: Sequence[str] = (), energy_weight: float = 2.5,
                    preset: str = "default", module_file=None, modules_dir=None,
                    engine: str = "internal", min_duration_s: float | None =
                    DEFAULT_MIN_DURATION_S, hdv=None, progress: bool | None = None) -> dict:
    """The whole evaluation as a JSON-ready dict (see the module doc).

    ``progress``: a bar / lines over the controllers, each one batched rollout over all the
    leaders (None: unless quiet)."""
    from mixedplatoon.controllers.registry import make_controller
    from mixedplatoon.physics.idm import idm_preset
    from mixedplatoon.progress import progress as progress_bar

    k = parse_module_size(k)
    strategy = strategy.strip().lower()
    sizes = strategy_sizes(strategy, k)
    bad = [b for b in baselines if b not in BASELINES]
    if bad:
        raise EvaluationError(f"unknown --baseline {bad[0]!r}: use {', '.join(BASELINES)}")
    _engine(engine)
    hdv = hdv if hdv is not None else idm_preset("calibrated")
    if isinstance(leaders, str):
        spec = leaders
        platoons = load_leaders(leaders, min_duration_s)
    else:
        spec, platoons = "given", list(cast(Sequence[FieldPlatoon], leaders))
    if not platoons:
        raise EvaluationError("no leaders to evaluate on")
    ctrl = module_controller(k, strategy, energy_weight, preset, module_file, modules_dir)
    topo = (0,) * k
    notes: list[str] = []

    def run(name, plats):
        if name == "module":
            c = module_controller(k, strategy, energy_weight, preset, module_file, modules_dir)
        elif name == "idm":
            c = None
        else:
            c = make_controller(name)
        return evaluate(run_controller(plats, k, c, engine, hdv))

    needed = list(dict.fromkeys([*baselines, "ctg"]))  # ctg always: it is a target
    bar = progress_bar(total=1 + len(needed) + (k == 1 and "field" not in needed),
                       desc=f"evaluate ({len(platoons)} leaders)", unit="controller",
                       quiet=None if progress is None else not progress)
    module_metrics = evaluate(run_controller(platoons, k, ctrl, engine, hdv))
    bar.update()
    result = {
        "module": {"k": k, "strategy": strategy, "sizes": list(sizes),
                   "energy_weight": float(energy_weight), "preset": preset,
                   "module_file": str(module_file) if module_file else None,
                   "modules_dir": str(modules_dir) if modules_dir else None,
                   "cards": [{kk: p.card.get(kk) for kk in ("model_name", "module_k",
                              "reward_variant", "obs_variant", "timesteps", "seed",
                              "action_variant") if kk in p.card} for p in ctrl.policies],
                   "paths": [p.path for p in ctrl.policies]},
        "leaders": spec, "engine": engine, "topology": "0" * k,
        "min_duration_s": min_duration_s,
        "dampening_reference": "platoon leader (vehicle 0)",
    }
    result.update(section("module", module_metrics, topo))
    result["baselines"] = {}
    for name in needed:
        if name == "field":
            result["baselines"]["field"] = _field_section(platoons, k, run, notes)
            bar.update()
            continue
        m = run(name, platoons)
        sec = section(name, m, (1,) * k if name == "idm" else topo)
        sec["requested"] = name in baselines
        result["baselines"][name] = sec
        bar.update()
    if k == 1 and "field" not in result["baselines"]:  # the M_1 targets compare with field
        sec = _field_section(platoons, k, run, notes)
        sec["requested"] = False
        result["baselines"]["field"] = sec
        bar.update()
    bar.close()
    result["targets"] = check_targets(result)
    result["notes"] = notes
    return result


def _field_section(platoons, k, run, notes) -> dict:
    fields, missing = field_platoons(platoons, k)
    if not fields:
        notes.append(f"field: no leader of this set has {k} recorded followers (no chain of "
                     f"{k + 1} vehicles): the calibrated IDM HDV platoon stands in")
        m = run("idm", platoons)
        return section("field", m, (1,) * k, fallback="idm", missing=missing,
                       requested=True, note=notes[-1])
    from mixedplatoon.experiments.field import field_rollout

    if missing:
        notes.append(f"field: {len(missing)} of {len(platoons)} leaders have no chain of {k} "
                     f"recorded followers; the field comparison uses the other {len(fields)}")
    field_m = evaluate(field_rollout(fields))
    leaders_only = [_leader_only(p) for p in fields]
    module_m = run("module", leaders_only)
    sec = section("field", field_m, (1,) * k, fallback=None, missing=missing, requested=True,
                  platoon_ids=[p.id for p in fields])
    sec["module_on_field_leaders"] = section("module", module_m, (0,) * k)
    return sec


# ------------------------------------------------------------------------------ targets
def _last(sec: dict, key: str):
    return sec["vehicles"][-1].get(key) if sec.get("vehicles") else None


def _finite(x) -> bool:
    return isinstance(x, (int, float, np.number)) and not isinstance(x, bool) and \
        bool(np.isfinite(x))


def _row(name, value, target, passed, unit="", note=""):
    if passed and not (_finite(value) and _finite(target)):
        passed, note = False, f"no finite value ({value}): never a pass"
    return {"target": name, "value": value, "threshold": target, "unit": unit,
            "status": "n/a" if passed is None else ("pass" if passed else "fail"), "note": note}


def check_targets(result: dict) -> list[dict]:
    """The evaluation targets as pass / fail / n/a rows with the numbers."""
    k = result["module"]["k"]
    rows = []
    dr5 = _last(result, "dampening_ratio")
    rows.append(_row("DR at CAV 5 (M_5) <= 0.32", dr5, TARGET_DR_CAV5,
                     None if k != 5 or dr5 is None else dr5 <= TARGET_DR_CAV5,
                     note="" if k == 5 else f"applies to k = 5 (this run: k = {k})"))
    lead_fuel = result["vehicles"][0].get("fuel_ml_per_s")
    dec = reduction(_last(result, "fuel_ml_per_s"), lead_fuel)
    rows.append(_row("fuel decrease leader -> CAV 5 >= 28 %", dec, TARGET_FUEL_DECREASE_PCT,
                     None if k != 5 or dec is None else dec >= TARGET_FUEL_DECREASE_PCT, "%",
                     note="" if k == 5 else f"applies to k = 5 (this run: k = {k})"))
    field = result["baselines"].get("field")
    for key, thr in TARGET_FIELD_REDUCTIONS_PCT.items():
        value, note, ok = None, "", None
        if k != 1:
            note = f"applies to M_1 (this run: k = {k})"
        elif field is None or field.get("fallback"):
            note = "no recorded followers for these leaders"
        else:
            mod = field["module_on_field_leaders"]["platoon"].get(key)
            value = reduction(mod, field["platoon"].get(key))
            ok = value is not None and value >= thr
            note = f"module {mod:.4g} vs field {field['platoon'].get(key):.4g}" \
                if mod is not None else ""
        rows.append(_row(f"M_1 vs field: {key} reduction >= {thr} %", value, thr, ok, "%",
                         note))
    ctg = result["baselines"]["ctg"]
    for key, label in (("dampening_ratio", "DR at last CAV"), ("running_cost", "running cost"),
                       ("fuel_ml_per_s", "fuel")):
        if key == "dampening_ratio":
            mine, theirs = _last(result, key), _last(ctg, key)
        else:
            mine, theirs = result["platoon"].get(key), ctg["platoon"].get(key)
        ok = None if mine is None or theirs is None else mine < theirs * (1 - BETTER_RTOL)
        rows.append(_row(f"better than ctg on {label}", mine, theirs, ok,
                         note=f"ctg {theirs:.4g}" if theirs is not None else ""))
    # zero collisions counts only on finite trajectories (NaN positions never "collide")
    finite_run = _finite(result["platoon"].get("running_cost"))
    rows.append(_row("zero collisions", result["n_collided"] if finite_run else None, 0,
                     result["n_collided"] == 0, "leaders", note=", ".join(result["collided"][:5])))
    share = result["platoon"].get("share_time_gap_below_0_6_pooled")
    ok_share = None if share is None else (1.0 - share) >= TARGET_TIME_GAP_SHARE
    rows.append(_row(f"time gap >= {SAFE_TIME_GAP_S} s in >= 99 % of CAV steps",
                     None if share is None else 100.0 * (1.0 - share), 99.0, ok_share, "%"))
    return rows


# ------------------------------------------------------------------------------ printing
def _f(x, spec=".3f"):
    return "-" if x is None else format(x, spec)


def comparison_rows(result: dict) -> list[dict]:
    """Module vs baselines: DR at the last CAV, running cost, fuel, min time gap, share of
    steps < 0.6 s, collided leaders."""
    secs = [("module", result)]
    for name, sec in result["baselines"].items():
        if sec.get("requested", True) or name == "ctg":
            secs.append((name + (" (idm fallback)" if sec.get("fallback") else ""), sec))
            if "module_on_field_leaders" in sec:
                secs.append(("module on field leaders", sec["module_on_field_leaders"]))
    rows = []
    for name, sec in secs:
        p = sec["platoon"]
        rows.append({"controller": name, "n": sec["n_leaders"],
                     "dr_last": _last(sec, "dampening_ratio"),
                     "running_cost": p.get("running_cost"), "fuel": p.get("fuel_ml_per_s"),
                     "min_time_gap": p.get("min_time_gap_s"),
                     "share_below": p.get("share_time_gap_below_0_6_pooled"),
                     "collided": sec["n_collided"]})
    return rows


def format_comparison(result: dict) -> str:
    head = (f"{'controller':<26} {'n':>4} {'DR last':>8} {'running':>8} {'fuel':>7} "
            f"{'tg_min':>7} {'<0.6 s':>7} {'coll':>5}")
    units = f"{'':<26} {'':>4} {'':>8} {'ft2':>8} {'ml/s':>7} {'s':>7} {'%':>7} {'':>5}"
    lines = [head, units]
    for r in comparison_rows(result):
        share = None if r["share_below"] is None else 100 * r["share_below"]
        lines.append(f"{r['controller']:<26} {r['n']:>4} {_f(r['dr_last']):>8} "
                     f"{_f(r['running_cost'], '.2f'):>8} {_f(r['fuel']):>7} "
                     f"{_f(r['min_time_gap'], '.2f'):>7} {_f(share, '.2f'):>7} "
                     f"{r['collided']:>5}")
    return "\n".join(lines)


def format_targets(rows: list[dict]) -> str:
    lines = [f"{'target':<48} {'value':>9} {'thresh.':>9} {'status':>6}  note"]
    for r in rows:
        lines.append(f"{r['target']:<48} {_f(r['value']):>9} {_f(r['threshold']):>9} "
                     f"{r['status']:>6}  {r['note']}")
    return "\n".join(lines)


def write_result(out_dir, result: dict) -> Path:
    """DIR/metrics.json (module + all sections) and DIR/baseline_<name>.json, atomically."""
    from mixedplatoon.fileio import atomic_write_json, json_safe

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clean = json_safe(result)
    files = {}
    for name, sec in clean["baselines"].items():
        path = out / f"baseline_{name}.json"
        atomic_write_json(path, sec)
        files[name] = path.name
    clean["files"] = files
    atomic_write_json(out / "metrics.json", clean)
    return out / "metrics.json"
