"""Run every paper experiment into DIR/<name>/ and write the one-page DIR/report.html.

An experiment that fails is recorded (its section shows the error) and the others still run;
``reproduce`` returns the status of each so the command can exit non-zero.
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
              progress: bool | None = None, hdv: str | None = None) -> dict:
    """Run the experiments (all, or ``only``) and write DIR/report.html; returns a summary.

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
    bar = progress_bar(total=len(names), desc="reproduce", unit="experiment",
                       quiet=None if progress is None else not progress)
    for name in names:
        t0 = time.perf_counter()
        bar.note(f"running {name} ...")
        opts, dropped = catalog.split_options(name, options)
        if name == "robustness" and hdv is not None:  # its HDV-shift conditions are IDM's
            if hdv.startswith("idm:"):
                opts["hdv"] = hdv.partition(":")[2]
            else:
                dropped["hdv"] = opts.pop("hdv")
        note = not_applied_note(name, dropped)
        try:
            results[name] = catalog.run(name, out / name, **opts)
            state = "ok"
        except Exception as exc:  # noqa: BLE001 - recorded in the page and the summary
            results[name] = {"title": catalog.EXPERIMENTS[name][1], "error":
                             f"{type(exc).__name__}: {exc}", "traceback":
                             traceback.format_exc()}
            state = "failed"
        if note:
            results[name].setdefault("notes", []).append(note)
            bar.note(f"note: {note}")
        wall = round(time.perf_counter() - t0, 2)
        status.append({"experiment": name, "wall_s": wall, "status": state})
        bar.note(f"{name}: {state} in {wall} s")
        bar.update()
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
                               f"{platform.python_version()}, workers {workers}"},
    }
    path = page.write(out, results, meta)
    summary = {"report": str(path), "status": status, "total_wall_s": total, "quick": quick,
               "engine": engine}
    atomic_write_json(out / "report.json", summary)
    return summary
