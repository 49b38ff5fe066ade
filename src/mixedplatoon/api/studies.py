"""Studies: one experiment of the paper (or a robustness / string-stability study), the whole
reproduction with its HTML report, and the tuning of the linear baselines
(`mixedplatoon experiment`, `mixedplatoon reproduce`, `mixedplatoon tune-baselines` call
these functions)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, cast

from mixedplatoon.api.base import ApiError, Engine

__all__ = ["ExperimentRun", "ReproduceRun", "Tuning", "check_latency_json", "experiment_help",
           "experiment_names", "experiment_parameters", "is_sweep", "rerender_report",
           "reproduce", "run_experiment", "tunable_baselines", "tune_baselines"]

SWEEP_ARRAYS = 12  # float64 arrays per vehicle and step of a rollout (estimate)
MAX_LATENCY_JSON_BYTES = 1024 * 1024


# --------------------------------------------------------------------------------- experiments
def experiment_names() -> tuple[str, ...]:
    """Every study `run_experiment` runs, in the catalogue's order (names with '_')."""
    from mixedplatoon.experiments.catalog import EXPERIMENTS

    return tuple(EXPERIMENTS)


def experiment_help(name: str) -> str:
    """The one-line description of study ``name``."""
    from mixedplatoon.experiments.catalog import EXPERIMENTS

    return EXPERIMENTS[_experiment_key(name)][1]


def is_sweep(name: str) -> bool:
    """Whether study ``name`` is a sweep of cells (a rerun resumes from its finished cells)."""
    from mixedplatoon.experiments.catalog import SWEEPS

    return _experiment_key(name) in SWEEPS


def _experiment_key(name: str) -> str:
    from mixedplatoon.experiments.catalog import EXPERIMENTS

    key = name.strip().lower().replace("-", "_")
    if key not in EXPERIMENTS:
        raise ApiError(f"unknown experiment {name!r}: use one of {', '.join(EXPERIMENTS)}")
    return key


def experiment_parameters(name: str) -> tuple[str, ...]:
    """The options study ``name`` takes (its run()'s keyword parameters, after out_dir)."""
    from mixedplatoon.experiments.catalog import options_of

    return options_of(_experiment_key(name))


def _format_string_stability(result: Mapping[str, Any]) -> str:
    """One verdict line per controller: the worst link of the platoon, the last vehicle's
    head-to-tail gain."""
    lines = []
    for r in result.get("table", []):
        verdict = "string stable" if r.get("platoon_string_stable") else "NOT string stable"
        worst = r.get("platoon_max_link_gain", r["max_link_gain"])
        lines.append(f"{r['controller']}: {verdict} (max link gain {worst:.4f}; head-to-tail "
                     f"gain at vehicle {r['vehicle']} up to {r['max_gain']:.4f}, at "
                     f"{r['f_max_gain_hz']:.3g} Hz)")
    return "\n".join(lines)


def _format_robustness(result: Mapping[str, Any]) -> str:
    from mixedplatoon.experiments.robustness import format_table

    return str(format_table(result))


@dataclass(frozen=True)
class ExperimentRun:
    """One study's run: what it wrote in ``out_dir`` (metrics.json, a table, figures/*.png),
    its title, wall time (s), notes and the paper-vs-project comparisons."""

    name: str
    out_dir: Path
    metrics_path: Path
    title: str
    wall_s: float | None
    figures: tuple[str, ...]
    notes: tuple[str, ...]
    comparisons: tuple[Mapping[str, object], ...]
    result: Mapping[str, object] = field(repr=False, compare=False)

    def to_dict(self) -> dict[str, object]:
        """The study's metrics.json content."""
        return dict(self.result)

    def summary(self) -> str:
        """The lines `mixedplatoon experiment NAME` prints: title and wall time, the study's
        own table (string stability, robustness), the paper-vs-project comparisons, notes
        and where classical controllers beat RL."""
        from mixedplatoon.report.page import explain

        result = dict(self.result)
        lines = [f"{result.get('title', result.get('experiment'))}  ({result.get('wall_s')} s)"]
        formatter = {"string_stability": _format_string_stability,
                     "robustness": _format_robustness}.get(self.name)
        if formatter is not None:
            lines.append(formatter(result))
        lines += ["  " + explain(c) for c in self.comparisons]
        lines += [f"  note: {n}" for n in self.notes]
        beats = cast(Sequence[str], result.get("classical_beats_rl", []))
        lines += [f"  classical beats RL: {b}" for b in beats[:10]]
        return "\n".join(lines)


def _check_sweep_memory(kw: Mapping[str, Any]) -> None:
    """The string-stability sweep holds n_freq platoons of followers + 1 vehicles over
    warmup + max(100 s, 2 / f_min) seconds: refuse one that would not fit in memory."""
    from mixedplatoon.budget import MemoryBudgetError, check_memory
    from mixedplatoon.experiments.string_stability.sweep import SweepConfig

    d = SweepConfig()
    n_freq = kw.get("n_frequencies") or (8 if kw.get("quick") else d.n_frequencies)
    followers = kw.get("followers") or d.n_followers
    f_min = kw.get("f_min_hz") or d.f_min_hz
    seconds = kw.get("warmup_s", d.warmup_s) + max(100.0, 2.0 / f_min)
    try:
        check_memory(f"a sweep of {n_freq} frequencies x {followers} followers over "
                     f"{seconds:g} s", n_freq * (followers + 1) * (seconds / d.dt_s)
                     * SWEEP_ARRAYS, "lower --n-freq, --followers or --warmup, or raise --f-min")
    except MemoryBudgetError as exc:
        raise ApiError(str(exc)) from exc


def run_experiment(name: str, out_dir: str | Path, *, slow_budget: bool = True,
                   **options: object) -> ExperimentRun:
    """Run study ``name`` (``experiment_names()``) into ``out_dir``, holding the folder's run
    lock. ``options``: the keyword options the study takes (``experiment_parameters(name)``:
    quick, engine, seed, controllers, max_leaders, hdv, figures, workers, ...; None means
    the study's default); an option it does not take is an ApiError, never dropped.
    ``slow_budget`` False: controllers of cost class slow (the MPC, DeeP-LCC) run behind
    every leader and topology seed like the others, not on the first few (noted).
    `mixedplatoon experiment NAME` calls this function."""
    from mixedplatoon.experiments.catalog import UnknownOptionError, run
    from mixedplatoon.experiments.common import SLOW_BUDGET
    from mixedplatoon.runlock import run_lock

    key = _experiment_key(name)
    kw = {k: v for k, v in options.items() if v is not None}
    if key == "string_stability":
        _check_sweep_memory(kw)
    token = SLOW_BUDGET.set(bool(slow_budget))
    try:
        with run_lock(Path(out_dir), "experiment"):
            result = run(key, out_dir, **kw)
    except UnknownOptionError as exc:
        raise ApiError(str(exc)) from exc
    finally:
        SLOW_BUDGET.reset(token)
    out = Path(out_dir)
    return ExperimentRun(
        name=key, out_dir=out, metrics_path=out / "metrics.json",
        title=str(result.get("title", result.get("experiment"))),
        wall_s=None if result.get("wall_s") is None else float(result["wall_s"]),
        figures=tuple(str(f) for f in result.get("figures", [])),
        notes=tuple(str(n) for n in result.get("notes", [])),
        comparisons=tuple(MappingProxyType(dict(c)) for c in result.get("comparisons", [])),
        result=MappingProxyType(dict(result)))


# ---------------------------------------------------------------------------------- reproduce
@dataclass(frozen=True)
class ReproduceRun:
    """The whole reproduction: the report page, each experiment's status, the wall time (s)
    and the experiments that failed."""

    report: Path
    total_wall_s: float | None
    status: tuple[Mapping[str, object], ...]
    failed: tuple[str, ...]
    summary: Mapping[str, object] = field(repr=False, compare=False)


def check_latency_json(path: str | Path) -> None:
    """A latency JSON file must be a JSON list of rows with a controller name and finite
    numbers (benchmarks/bench_controllers.py --json): checked before any experiment runs."""
    option = "--latency-json"
    where = f"{option} {path}"
    p = Path(path)
    if not p.is_file():
        raise ApiError(f"{path} is not a regular file", option)
    with open(p, "rb") as fh:
        raw = fh.read(MAX_LATENCY_JSON_BYTES + 1)
    if len(raw) > MAX_LATENCY_JSON_BYTES:
        raise ApiError(f"{path} is over {MAX_LATENCY_JSON_BYTES} bytes", option)
    try:
        rows = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ApiError(f"{path} is not JSON ({type(exc).__name__}: {str(exc)[:80]})",
                       option) from None
    if not isinstance(rows, list):
        raise ApiError(f"{path}: expected a JSON list of rows", option)
    for i, row in enumerate(rows):
        if not isinstance(row, dict) or not isinstance(row.get("controller"), str):
            raise ApiError(f"{where}: row {i} is not an object with a 'controller' name",
                           option)
        for key in ("k", "median_us", "p99_us", "calls"):
            value = row.get(key)
            if value is not None and (isinstance(value, bool)
                                      or not isinstance(value, (int, float))
                                      or not math.isfinite(value) or value < 0):
                raise ApiError(f"{where}: row {i} {key} = {str(value)[:40]!r} is not a finite "
                               "number >= 0", option)


def reproduce(out_dir: str | Path, *, quick: bool = False, engine: Engine = "internal",
              workers: int = 1, jobs: int = 1, ray_address: str | None = None,
              controllers: str | Sequence[str] | None = None,
              only: Sequence[str] | None = None, latency_json: str | Path | None = None,
              max_leaders: int | None = None, skip_missing: bool = False,
              hdv: str | None = None) -> ReproduceRun:
    """Run the paper's experiments (all, or ``only``) into ``out_dir`` (one folder each) and
    write DIR/report.html, holding the folder's run lock. ``jobs``: experiments at a time
    (processes); ``workers``: processes for the sweep cells; ``latency_json``: controller
    timings for the compute section (default: measured here); ``hdv``: an HDV spec
    ('model:preset', see ``hdv_spec``). `mixedplatoon reproduce` calls this function."""
    from mixedplatoon.report.reproduce import reproduce as run_all
    from mixedplatoon.runlock import run_lock

    if latency_json is not None:
        check_latency_json(latency_json)
    with run_lock(Path(out_dir), "reproduce run"):
        summary = run_all(out_dir, quick=quick, engine=engine, workers=workers, jobs=jobs,
                          ray_address=ray_address, controllers=controllers,
                          max_leaders=max_leaders, only=only,
                          latency_json=None if latency_json is None else str(latency_json),
                          skip_missing=skip_missing, hdv=hdv)
    status = tuple(MappingProxyType(dict(s)) for s in summary["status"])
    return ReproduceRun(
        report=Path(summary["report"]),
        total_wall_s=(None if summary.get("total_wall_s") is None
                      else float(summary["total_wall_s"])),
        status=status,
        failed=tuple(str(s["experiment"]) for s in status if s["status"] == "failed"),
        summary=MappingProxyType(dict(summary)))


def rerender_report(out_dir: str | Path) -> Path:
    """Draw DIR/report.html again from the results already in DIR (nothing runs)."""
    from mixedplatoon.report.reproduce import rerender
    from mixedplatoon.runlock import run_lock

    out = Path(out_dir)
    if not any(out.glob("*/metrics.json")):
        raise ApiError(f"{out}: no experiment results (DIR/<experiment>/metrics.json) to draw "
                       "the page from")
    with run_lock(out, "reproduce run"):
        return rerender(out)


# ----------------------------------------------------------------------------- baseline tuning
def tunable_baselines() -> tuple[str, ...]:
    """The linear laws `tune_baselines` tunes (mixedplatoon.baselines.DEFAULT_GAINS)."""
    from mixedplatoon.baselines import DEFAULT_GAINS

    return tuple(DEFAULT_GAINS)


@dataclass(frozen=True)
class Tuning:
    """The tuned gains (k_s, k_v, k_a) of each baseline on the training split, with the
    held-out check when it ran."""

    gains: Mapping[str, tuple[float, float, float]]
    result: Mapping[str, object] = field(repr=False, compare=False)

    def to_dict(self) -> dict[str, object]:
        """The JSON `mixedplatoon tune-baselines --out FILE` writes."""
        return dict(self.result)

    def summary(self) -> str:
        """The table `mixedplatoon tune-baselines` prints, then the tuned gains of each."""
        from mixedplatoon.baselines import format_tuning

        lines = [str(format_tuning(dict(self.result)))]
        sections = cast(Mapping[str, Mapping[str, Any]], self.result["baselines"])
        for name, e in sections.items():
            b = e["tuned"]
            lines.append(f"{name}: tuned k_s={b['k_s']:g} k_v={b['k_v']:g} k_a={b['k_a']:g} "
                         f"({e['wall_s']} s)")
        return "\n".join(lines)

    def write(self, path: str | Path) -> Path:
        """The result as JSON at ``path`` (atomically)."""
        from mixedplatoon.fileio import atomic_write_json

        atomic_write_json(Path(path), dict(self.result))
        return Path(path)


def tune_baselines(baselines: Sequence[str] | None = None, *, max_leaders: int | None = None,
                   heldout_check: bool = True, robust: bool = True) -> Tuning:
    """Grid-search the gains of the linear ``baselines`` (default: ``tunable_baselines()``)
    on the training split (the first ``max_leaders`` leaders); ``heldout_check``: also report
    them on the held-out split; ``robust``: keep the lag 0.5 s + delay 0.2 s constraint.
    `mixedplatoon tune-baselines` calls this function."""
    from mixedplatoon.baselines import training_profiles, tune

    tunable = tunable_baselines()
    names = tuple(c.strip().lower() for c in (baselines or tunable) if c.strip())
    bad = [n for n in names if n not in tunable]
    if bad or not names:
        raise ApiError(f"{', '.join(bad) or 'nothing'}: tunable baselines are "
                       + " and ".join(tunable), "--controllers")
    result = tune(names, training_profiles(max_leaders), heldout_check=heldout_check,
                  robust=robust)
    gains = {name: (float(e["tuned"]["k_s"]), float(e["tuned"]["k_v"]),
                    float(e["tuned"]["k_a"])) for name, e in result["baselines"].items()}
    return Tuning(MappingProxyType(gains), MappingProxyType(dict(result)))
