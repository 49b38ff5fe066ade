"""Run every paper experiment into DIR/<name>/ and write the one-page DIR/report.html.

An experiment that fails is recorded (its section shows the error) and the others still run;
``reproduce`` returns the status of each so the command can exit non-zero. With ``jobs`` > 1
the experiments run that many at a time, each in its own process (they share nothing but the
read-only package data, so the numbers are those of the serial run).
"""

from __future__ import annotations

import json
import os
import platform
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mixedplatoon.experiments import catalog
from mixedplatoon.fileio import atomic_write_json
from mixedplatoon.physics.rollout import Controller, Observation
from mixedplatoon.units import DT_S, MIN_LEADER_DURATION_S


def measure_latency(controllers: Any, k: int = 5, steps: int = 300) -> list[dict]:
    """Per-call latency of each available controller inside a real rollout: k CAVs behind a
    sinusoidal leader, one platoon (controller.__call__ timed with perf_counter_ns)."""
    from mixedplatoon.engines.internal import simulate
    from mixedplatoon.experiments import common as C
    from mixedplatoon.physics.rollout import LeaderProfiles

    t = np.arange(steps) * DT_S
    leaders = LeaderProfiles.from_speeds([10.0 + 2.0 * np.sin(2 * np.pi * t / 20.0)])
    h = C.make_harness(controllers)
    rows = []
    for name in h.available:
        ctrl = C.build(name, "cooperative")
        times: list[int] = []

        class Timed:
            def reset(self, b: int, topo: tuple[int, ...], _c: Controller = ctrl) -> None:
                _c.reset(b, topo)

            def __call__(self, obs: Observation, _c: Controller = ctrl, _t: list[int] = times
                         ) -> np.ndarray:
                t0 = time.perf_counter_ns()
                out = _c(obs)
                _t.append(time.perf_counter_ns() - t0)
                return out

        simulate(leaders, "0" * k, Timed(), h.hdv)
        us = np.array(times[10:] or times, dtype=float) / 1e3
        rows.append({"controller": name, "k": k, "median_us": float(np.median(us)),
                     "p99_us": float(np.percentile(us, 99)), "calls": int(us.size)})
    return rows


def data_counts() -> list[dict]:
    """The data's counts beside the paper's (docs/spec.md §9); never faked."""
    from mixedplatoon.data import chains, heldout_leaders

    rows = [
        {"quantity": "held-out leader trajectories >= 30 s", "paper": 333,
         "project": len(heldout_leaders(MIN_LEADER_DURATION_S))},
        {"quantity": "held-out leader trajectories >= 50 s", "paper": 180,
         "project": len(heldout_leaders(50.0))},
    ]
    for n, paper in ((4, 260), (5, 224), (6, 191)):
        rows.append({"quantity": f"held-out {n}-vehicle field platoons >= 30 s",
                     "paper": paper,
                     "project": len(chains("heldout", min_vehicles=n, max_vehicles=n))})
    return rows


# reproduce's options and their defaults: a non-default one that an experiment does not take
# is named in a note on that experiment (never dropped without a word)
REPRODUCE_DEFAULTS = {"quick": False, "engine": "internal", "controllers": None,
                      "max_leaders": None, "workers": 1, "ray_address": None,
                      "skip_missing": False, "hdv": None}


def _failure(name: str, exc: BaseException, why: str = "") -> dict:
    """The result of a failed experiment: its error and traceback, for the page."""
    return {"title": catalog.EXPERIMENTS[name][1], "error": f"{type(exc).__name__}: {exc}{why}",
            "traceback": traceback.format_exc()}


def run_experiment(name: str, out_dir: str, opts: dict) -> tuple[dict, str, float]:
    """One experiment into ``out_dir``: (result, 'ok' or 'failed', wall s); never raises."""
    t0 = time.perf_counter()
    try:
        result, state = catalog.run(name, Path(out_dir), **opts), "ok"
    except Exception as exc:  # noqa: BLE001 - recorded in the page and the summary
        result, state = _failure(name, exc), "failed"
    return result, state, round(time.perf_counter() - t0, 2)


def _run_quiet(name: str, out_dir: str, opts: dict) -> tuple[dict, str, float]:
    # in a worker process of --jobs: the experiments' own progress bars would interleave
    os.environ["MIXEDPLATOON_QUIET"] = "1"
    return run_experiment(name, out_dir, opts)


def _run_experiments(plan: list[tuple[str, dict]], out: Path, jobs: int,
                     done: Any) -> None:
    """Run ``plan`` ([(name, options)]) serially or ``jobs`` at a time; ``done(name, result,
    state, wall_s)`` as each ends."""
    if jobs <= 1 or len(plan) <= 1:
        for name, opts in plan:
            done(name, *run_experiment(name, str(out / name), opts))
        return
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from multiprocessing import get_context

    from mixedplatoon.worker_lifetime import die_with_parent

    with ProcessPoolExecutor(max_workers=min(jobs, len(plan)), mp_context=get_context("spawn"),
                             initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
        futures = {pool.submit(_run_quiet, name, str(out / name), opts): name
                   for name, opts in plan}
        for fut in as_completed(futures):
            name = futures[fut]
            try:
                done(name, *fut.result())
            except Exception as exc:  # noqa: BLE001 - a worker died: that experiment failed
                done(name, _failure(name, exc, " (its worker process ended)"), "failed", None)


def not_applied_note(name: str, dropped: dict) -> str | None:
    """A note naming the options set for reproduce that experiment ``name`` does not take."""
    given = {k: v for k, v in dropped.items() if v != REPRODUCE_DEFAULTS.get(k)}
    if not given:
        return None
    text = ", ".join(f"{k.replace('_', '-')} {v}" for k, v in given.items())
    return f"{text}: does not apply to {name} (it does not take that option), not used there"


def _read_earlier(path: Path) -> dict | None:
    """An earlier run's metrics.json, or None if it is truncated or not a JSON object."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) and data else None


def reproduce(out_dir: str | os.PathLike[str], *, quick: bool = False, engine: str = "internal",
              workers: int = 1,
              ray_address: str | None = None, controllers: Any = None,
              max_leaders: int | None = None,
              only: Sequence[str] | None = None,
              latency_json: str | os.PathLike[str] | None = None, skip_missing: bool = False,
              progress: bool | None = None, hdv: str | None = None, jobs: int = 1) -> dict:
    """Run the experiments (all, or ``only``) and write DIR/report.html; returns a summary.

    ``jobs``: experiments run at a time, each in its own process (1: one after the other, in
    this process); ``workers``: processes for the sweep cells inside each experiment.
    ``progress``: a bar / progress lines over the experiments (None: unless quiet)."""
    from mixedplatoon.engines import check_engine
    from mixedplatoon.experiments.common import check_controllers
    from mixedplatoon.progress import progress as progress_bar
    from mixedplatoon.report import page

    check_controllers(controllers)  # fail fast on a bad name
    check_engine(engine)
    for n in only or ():
        catalog.get(n)  # an unknown name raises here, named
    names = [n.strip().lower().replace("-", "_") for n in only] if only \
        else list(catalog.EXPERIMENTS)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    results: dict[str, dict] = {}
    status: list[dict[str, Any]] = []
    options = {"quick": quick, "engine": engine, "controllers": controllers,
               "max_leaders": max_leaders, "workers": workers, "ray_address": ray_address,
               "skip_missing": skip_missing}
    if hdv is not None:
        options["hdv"] = hdv
    if int(jobs) < 1:
        raise ValueError(f"jobs must be >= 1 (experiments run at a time), got {jobs}")
    bar = progress_bar(total=len(names), desc="reproduce", unit="experiment",
                       quiet=None if progress is None else not progress)
    plan, notes = [], {}
    for name in names:
        opts, dropped = catalog.split_options(name, options)
        if name == "robustness" and hdv is not None:  # its HDV-shift conditions are IDM's
            if hdv.startswith("idm:"):
                opts["hdv"] = hdv.partition(":")[2]
            else:
                dropped["hdv"] = opts.pop("hdv")
        plan.append((name, opts))
        notes[name] = not_applied_note(name, dropped)
    if jobs > 1:
        bar.note(f"running {len(names)} experiments, {jobs} at a time ...")
    elif names:
        bar.note(f"running {names[0]} ...")

    def done(name: str, result: dict, state: str, wall: float | None) -> None:
        results[name] = result
        if notes[name]:
            result.setdefault("notes", []).append(notes[name])
            bar.note(f"note: {notes[name]}")
        status.append({"experiment": name, "wall_s": wall, "status": state})
        bar.note(f"{name}: {state} in {wall} s")
        bar.update()
        upcoming = [n for n in names if n not in results]
        if upcoming and jobs <= 1:
            bar.note(f"running {upcoming[0]} ...")
        elif upcoming:  # the pool starts them in order: the first J unfinished are running
            queued = len(upcoming) - jobs
            bar.note(f"running {', '.join(upcoming[:jobs])}"
                     + (f" ({queued} queued)" if queued > 0 else ""))

    _run_experiments(plan, out, int(jobs), done)
    status.sort(key=lambda s: names.index(s["experiment"]))  # the serial run's order
    bar.close()
    # experiments not run now but finished earlier in DIR stay on the page (marked)
    for name in catalog.EXPERIMENTS:
        prev = out / name / "metrics.json"
        if name not in results and prev.is_file():
            earlier = _read_earlier(prev)
            if earlier is None:
                bar.note(f"note: {prev} is damaged (not a JSON object); left off the page, "
                         f"rerun it with --only {name.replace('_', '-')}")
                continue
            results[name] = earlier
            results[name].setdefault("notes", []).append(
                "from an earlier run in this directory (not rerun by this command)")
            status.append({"experiment": name, "wall_s": results[name].get("wall_s"),
                           "status": "earlier run"})
    results = {n: results[n] for n in catalog.EXPERIMENTS if n in results}
    if latency_json and Path(latency_json).is_file():
        latency = json.loads(Path(latency_json).read_text())
        source = f"controller latency from {latency_json} (benchmarks/bench_controllers.py)"
    else:
        latency = measure_latency(controllers)
        source = ("controller latency measured here: one call per step for 5 CAVs behind a "
                  "sinusoidal leader, 300 steps, one platoon, this machine")
    total = round(time.perf_counter() - t_all, 2)
    meta = {
        "summary": (f"{'Quick' if quick else 'Full'} run, engine {engine}, "
                    f"{len(names)} experiments run now, {sum(s['status'] == 'ok' for s in status)} "
                    "ok. Every number in a 'project' column was computed by this run on the "
                    "held-out split; 'paper' numbers are quoted from Shi et al., Sec. 4."),
        "data_counts": data_counts(),
        "compute": {"experiments": status, "latency": latency, "latency_source": source,
                    "total_wall_s": total,
                    "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, Python "
                               f"{platform.python_version()}, workers {workers}, jobs {jobs}"},
    }
    path = page.write(out, results, meta)
    summary = {"report": str(path), "status": status, "total_wall_s": total, "quick": quick,
               "engine": engine}
    atomic_write_json(out / "report.json", summary)
    return summary
