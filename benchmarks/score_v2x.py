"""Score modules with the V2X option (module.v2x) beside ctg-ff and modules without it.

    python benchmarks/score_v2x.py --split train RUN_DIR [RUN_DIR ...] [--json OUT.jsonl]
    python benchmarks/score_v2x.py --split heldout RUN_DIR ...

RUN_DIR: a `mixedplatoon train` output, or a module's base path (e.g. a shipped M1).

The leaders are the split's recorded pairs (>= 30 s, as benchmarks/score_runs.py): the pair's
follower is the platoon leader (vehicle 0) and the pair's leader, treated as a connected
vehicle, broadcasts ahead of it (env.leaders.connected_pool, the V2X training env's leaders).
Every run (V2X or not) drives the k CAVs (topology '0'*k) behind the same leaders, and ctg-ff
too; the indexes are score_runs.indexes. Choices are made on ``--split train`` only.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mixedplatoon.data import shipped_platoons
from mixedplatoon.env.leaders import connected_pool
from mixedplatoon.evaluation.inputs import DEFAULT_MIN_DURATION_S, FileModuleController
from mixedplatoon.evaluation.run import harness
from mixedplatoon.evaluation.sections import section
from mixedplatoon.experiments import common as C
from mixedplatoon.metrics import evaluate
from mixedplatoon.module.v2x import RecordedAhead
from score_runs import indexes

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


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", choices=tuple(SPLITS), required=True)
    ap.add_argument("--json", type=Path, default=None, help="append JSON lines here")
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args(argv)
    for row in score(args.runs, args.split):
        line = json.dumps(row)
        print(line, flush=True)
        if args.json:
            with open(args.json, "a") as fh:
                fh.write(line + "\n")


if __name__ == "__main__":
    sys.exit(main())
