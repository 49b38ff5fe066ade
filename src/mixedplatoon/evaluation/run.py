"""`evaluate_module`: the whole evaluation on the experiments' harness, as a JSON-ready dict."""

from __future__ import annotations

import functools
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

from mixedplatoon.data import FieldPlatoon
from mixedplatoon.evaluation.inputs import (
    BASELINES,
    DEFAULT_MIN_DURATION_S,
    HDV_PLATOONS,
    TARGET_BASELINE,
    EvaluationError,
    load_leaders,
    module_controller,
    parse_module_size,
    strategy_sizes,
)
from mixedplatoon.evaluation.sections import field_section, section
from mixedplatoon.evaluation.targets import check_targets
from mixedplatoon.experiments import common as C
from mixedplatoon.metrics import RunMetrics, evaluate


def harness(engine: str, hdv: Any = None) -> C.Harness:
    """The experiments' harness for an evaluation (engine and HDV model checked here)."""
    try:
        return C.make_harness((), engine, hdv)
    except ValueError as exc:
        raise EvaluationError(f"--engine: {exc}") from exc


def check_baselines(baselines: Sequence[str]) -> list[str]:
    """Baseline names: those of BASELINES, or any CAV controller (a registered name, an
    installed plugin, file.py:factory, package.module:factory, policy.onnx: loaded now), run
    on the same pure-CAV subsystem. Unknown names raise EvaluationError."""
    from mixedplatoon.controllers.registry import UnknownControllerError, resolve

    out = []
    for b in baselines:
        key = b.strip().lower()
        if key in BASELINES:
            out.append(key)
            continue
        try:
            out.append(resolve(b))
        except UnknownControllerError as exc:
            raise EvaluationError(f"unknown baseline {b!r}: use {', '.join(BASELINES)} or a "
                                  f"CAV controller ({exc})") from exc
    return list(dict.fromkeys(out))


def evaluate_module(k: int | str, strategy: str = "cooperative",
                    leaders: str | Sequence = "heldout",
                    baselines: Sequence[str] = (), energy_weight: float = 2.5,
                    preset: str = "default", module_file: str | Path | None = None,
                    modules_dir: str | Path | None = None,
                    engine: str = "internal", min_duration_s: float | None =
                    DEFAULT_MIN_DURATION_S, hdv: Any = None, limits: bool = True,
                    progress: bool | None = None, units: str = "m") -> dict:
    """The whole evaluation as a JSON-ready dict (see the package doc). With ``limits`` the
    best linear law, the preview-QP limit and the fuel floor on the same leaders are added.

    ``progress``: a bar / lines over the controllers, each one batched rollout over all the
    leaders (None: unless quiet). ``units``: of a plain pair CSV given as ``leaders``."""
    from mixedplatoon.data import leader_profiles
    from mixedplatoon.progress import progress as progress_bar

    k = parse_module_size(k)
    strategy = strategy.strip().lower()
    sizes = strategy_sizes(strategy, k)
    baselines = check_baselines(baselines)
    h = harness(engine, hdv)
    h_idm = functools.cache(lambda: harness(engine, "idm:calibrated"))
    if isinstance(leaders, str):
        spec = leaders
        platoons = load_leaders(leaders, min_duration_s, units)
    else:
        spec, platoons = "given", list(cast(Sequence[FieldPlatoon], leaders))
    if not platoons:
        raise EvaluationError("no leaders to evaluate on")
    ctrl = module_controller(k, strategy, energy_weight, preset, module_file, modules_dir)
    topo = (0,) * k

    def run(name: str, plats: Sequence[FieldPlatoon]) -> RunMetrics:
        lp = leader_profiles(list(plats))
        if name == "module":
            c = module_controller(k, strategy, energy_weight, preset, module_file, modules_dir)
            return evaluate(C.simulate(h, lp, topo, c))
        if name in HDV_PLATOONS:  # every follower an HDV
            return evaluate(C.simulate(h if name == "hdv" else h_idm(), lp, (1,) * k, None))
        return evaluate(C.simulate(h, lp, topo, name))

    needed = list(dict.fromkeys([*baselines, TARGET_BASELINE]))  # always: the targets' own
    bar = progress_bar(total=1 + len(needed) + (k == 1 and "field" not in needed) + limits,
                       desc=f"evaluate ({len(platoons)} leaders)", unit="controller",
                       quiet=None if progress is None else not progress)
    lp = leader_profiles(platoons)
    module_metrics = evaluate(C.simulate(h, lp, topo, ctrl))
    bar.update()
    result: dict[str, Any] = {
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
            result["baselines"]["field"] = field_section(platoons, k, run, h.notes)
            bar.update()
            continue
        sec = section(name, run(name, platoons), (1,) * k if name in HDV_PLATOONS else topo)
        sec["requested"] = name in baselines
        result["baselines"][name] = sec
        bar.update()
    if k == 1 and "field" not in result["baselines"]:  # the M_1 targets compare with field
        sec = field_section(platoons, k, run, h.notes)
        sec["requested"] = False
        result["baselines"]["field"] = sec
        bar.update()
    if limits:
        from mixedplatoon.experiments.limit_sections import limit_sections

        lim = limit_sections(h, lp, k, result["platoon"].get("running_cost"))
        for n in lim.pop("notes"):
            h.note(n)
        result["limits"] = lim
        bar.update()
    bar.close()
    result["targets"] = check_targets(result)
    result["notes"] = h.notes
    return result


def result_files(result: dict) -> dict[str, str]:
    """Baseline name -> the file write_result writes its section to (baseline_<name>.json; a
    controller given as path/file.py:factory gets one safe file name)."""
    return {name: f"baseline_{re.sub(r'[^A-Za-z0-9_.+-]+', '_', name).strip('_.')}.json"
            for name in result["baselines"]}


def write_result(out_dir: str | Path, result: dict) -> Path:
    """DIR/metrics.json (module + all sections) and DIR/baseline_<name>.json, atomically."""
    from mixedplatoon.fileio import atomic_write_json, json_safe

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clean = json_safe(result)
    files = result_files(clean)
    for name, sec in clean["baselines"].items():
        atomic_write_json(out / files[name], sec)
    clean["files"] = files
    atomic_write_json(out / "metrics.json", clean)
    return out / "metrics.json"
