"""Score modules with the V2X option (module.v2x) beside ctg-ff and modules without it.

    python benchmarks/score_v2x.py --split train RUN_DIR [RUN_DIR ...] [--json OUT.jsonl]
    python benchmarks/score_v2x.py --split heldout RUN_DIR ...

RUN_DIR: a `mixedplatoon train` output, or a module's base path (e.g. a shipped M1).

The leaders are the split's recorded pairs (>= 30 s, as benchmarks/score_runs.py): the pair's
follower is the platoon leader (vehicle 0) and the pair's leader, treated as a connected
vehicle, broadcasts ahead of it (env.leaders.connected_pool, the V2X training env's leaders).
Every run (V2X or not) drives the k CAVs (topology '0'*k) behind the same leaders, and ctg-ff
too; the indexes are score_runs.indexes. Choices are made on ``--split train`` only.

``--mixed TOPOLOGY`` (e.g. 010) scores the modules where the simulation meets the V2X option:
a mixed platoon behind the split's recorded leaders (the pairs' leaders), the HDVs driven by the
default HDV model, the first subsystem always by the shipped `default` module and every later
subsystem by the run's module (so the vehicles upstream of it are the same in every row; the
V2X module observes the nearest CAV in front of its leader). 'ctg-ff' is the registry's law as
a linear module file in those subsystems. DR is the last CAV's, against the platoon leader;
``last_running_cost`` / ``last_fuel_ml_s`` are the last CAV's (the platoon's are over every
follower, HDVs included).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mixedplatoon.baselines import write_linear_module
from mixedplatoon.controllers.rl import ModuleController, load_module, load_numpy_policy
from mixedplatoon.data import leader_profiles, shipped_platoons
from mixedplatoon.env.leaders import connected_pool
from mixedplatoon.evaluation.inputs import DEFAULT_MIN_DURATION_S, FileModuleController
from mixedplatoon.evaluation.run import harness
from mixedplatoon.evaluation.sections import section
from mixedplatoon.experiments import common as C
from mixedplatoon.metrics import evaluate
from mixedplatoon.module.decision import compile_decision
from mixedplatoon.module.v2x import RecordedAhead, uses_v2x
from mixedplatoon.topology import parse_topology
from score_runs import emit_row, indexes

SPLITS = {"train": "train", "heldout": "heldout"}


def leaders_with_ahead(split: str):
    """(LeaderProfiles of the module leaders, RecordedAhead of the vehicles ahead)."""
    pool = connected_pool(shipped_platoons(SPLITS[split], min_duration_s=DEFAULT_MIN_DURATION_S))
    assert pool.ahead is not None  # connected_pool always sets it
    return pool.to_profiles(), RecordedAhead.from_profiles(pool.ahead)


def score(run_dirs: list[Path], split: str) -> list[dict]:
    lp, ahead = leaders_with_ahead(split)
    h = harness("internal")
    rows, seen_k = [], set()
    for d in run_dirs:
        base = d / "module" if d.is_dir() else d  # a run directory or a module's base path
        card = json.loads(base.with_suffix(".json").read_text())
        k = int(card["module_k"])
        topo = (0,) * k
        if k not in seen_k:  # the classical reference once per k
            seen_k.add(k)
            rows.append({"run": "ctg-ff", "split": split, "k": k, "n_leaders": lp.n_platoons,
                         **indexes(section("ctg-ff", evaluate(C.simulate(h, lp, topo, "ctg-ff")),
                                           topo))})
        ctrl = FileModuleController(base.with_suffix(".safetensors"),
                                    energy_weight=float(card.get("energy_weight", 2.5)),
                                    leader_ahead=ahead)
        sec = section("module", evaluate(C.simulate(h, lp, topo, ctrl)), topo)
        rows.append({"run": str(d), "split": split, "k": k, "seed": card.get("seed"),
                     "preset": card.get("preset"), "obs_extra": card.get("obs_extra"),
                     "wall_time_s": card.get("wall_time_s"), "n_leaders": lp.n_platoons,
                     **indexes(sec)})
    return rows


class DownstreamModule(ModuleController):
    """Subsystem 1 by the shipped `default` module of its size, every later one by ``base``'s
    module (a V2X module observes the nearest CAV in front of its subsystem's leader)."""

    def __init__(self, base: Path):
        super().__init__()
        self.file_policy = load_numpy_policy(base)

    def policy_for(self, k: int):
        return self.file_policy

    def reset(self, n_platoons, topology):
        first = load_module(self.file_policy.k)  # subsystem 1 of every row: shipped default
        self.fallback_preset = "default" if uses_v2x(self.file_policy.spec) else None
        super().reset(n_platoons, topology)
        self.policies[0] = first
        self.decisions[0] = compile_decision(first, self.subsystems[0], n_platoons, self.name)


def score_mixed(bases: list[Path], split: str, topology: str, tmp: Path) -> list[dict]:
    topo = parse_topology(topology)
    lp = leader_profiles(shipped_platoons(SPLITS[split], min_duration_s=DEFAULT_MIN_DURATION_S))
    h = harness("internal")
    ctg = write_linear_module(tmp / "ctgff", load_numpy_policy(bases[0]).k, 0.2, 0.6, 0.4)
    rows = []
    for base in [ctg, *bases]:
        ctrl = DownstreamModule(base)
        sec = section("module", evaluate(C.simulate(h, lp, topo, ctrl)), topo)
        last = sec["vehicles"][-1]  # the last CAV, driven by the run's module
        rows.append({"run": "ctg-ff" if base == ctg else str(base), "split": split,
                     "topology": topology, "n_leaders": lp.n_platoons, **indexes(sec),
                     "last_running_cost": last.get("running_cost"),
                     "last_fuel_ml_s": last.get("fuel_ml_per_s")})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", choices=tuple(SPLITS), required=True)
    ap.add_argument("--json", type=Path, default=None, help="append JSON lines here")
    ap.add_argument("--mixed", default=None, help="a mixed topology, e.g. 010 (see above)")
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args(argv)
    if args.mixed:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            bases = [d / "module" if d.is_dir() else d for d in args.runs]
            rows = score_mixed(bases, args.split, args.mixed, Path(tmp))
    else:
        rows = score(args.runs, args.split)
    for row in rows:
        emit_row(row, args.json)


if __name__ == "__main__":
    sys.exit(main())
