"""Score training runs on the training split (for choices) and the held-out split (report only).

    python benchmarks/score_runs.py --split train RUN_DIR [RUN_DIR ...] [--json OUT.jsonl]
    python benchmarks/score_runs.py --split heldout RUN_DIR ...

Each RUN_DIR is a `mixedplatoon train` output (module.safetensors + module.json). The module is
evaluated by mixedplatoon.evaluation.evaluate_module (k CAVs, topology '0'*k, leaders >= 30 s)
beside ctg-ff on the same leaders; for k = 1 also the recorded follower (reductions in DR,
comfort and fuel). One JSON line per run: collisions, DR at CAV k, running cost, comfort,
fuel (ml/s, CAV mean), share of CAV steps with time gap >= 0.6 s, ctg-ff's numbers, wall time.
Choices (seed shipped, settings) are made on ``--split train`` only.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mixedplatoon.evaluation import evaluate_module


def _num(x):
    return None if x is None else round(float(x), 5)


def indexes(sec: dict) -> dict:
    p = sec["platoon"]
    last = sec["vehicles"][-1] if sec.get("vehicles") else {}
    share = p.get("share_time_gap_below_0_6_pooled")
    return {"collided": int(sec["n_collided"]), "dr_last": _num(last.get("dampening_ratio")),
            "running_cost": _num(p.get("running_cost")), "comfort": _num(p.get("comfort_cost")),
            "fuel_ml_s": _num(p.get("fuel_ml_per_s")),
            "tgap_ok_share": None if share is None else _num(1.0 - share),
            "min_time_gap_s": _num(p.get("min_time_gap_s"))}


def score_run(run_dir: Path, split: str) -> dict:
    card = json.loads((run_dir / "module.json").read_text())
    k = int(card["module_k"])
    res = evaluate_module(k, leaders=split, baselines=("ctg-ff",),
                          energy_weight=float(card["energy_weight"]),
                          module_file=run_dir / "module.safetensors", limits=False,
                          progress=False)
    row = {"run": run_dir.name, "split": split, "k": k, "seed": card.get("seed"),
           "preset": card.get("preset"), "F": card["energy_weight"],
           "timesteps": card.get("timesteps"), "wall_time_s": card.get("wall_time_s"),
           "n_leaders": res["n_leaders"], **indexes(res),
           "ctg_ff": indexes(res["baselines"]["ctg-ff"])}
    field = res["baselines"].get("field")
    if k == 1 and field and not field.get("fallback"):
        mod = field["module_on_field_leaders"]["platoon"]
        fp = field["platoon"]
        row["vs_field_pct"] = {key: _num(100 * (fp[key] - mod[key]) / fp[key])
                               for key in ("dampening_ratio", "comfort_cost", "fuel_ml_per_s")}
    return row


def emit_row(row: dict, json_path: Path | None) -> None:
    """Print one result row as a JSON line and append it to ``json_path`` if given."""
    line = json.dumps(row)
    print(line, flush=True)
    if json_path:
        with open(json_path, "a") as fh:
            fh.write(line + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", choices=("train", "heldout"), required=True)
    ap.add_argument("--json", type=Path, default=None, help="append JSON lines here")
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args(argv)
    for d in args.runs:
        emit_row(score_run(d, args.split), args.json)


if __name__ == "__main__":
    sys.exit(main())
