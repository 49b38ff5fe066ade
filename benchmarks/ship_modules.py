"""Ship trained modules: choose a seed on TRAINING leaders, card with held-out indexes over seeds.

    python benchmarks/ship_modules.py --preset paper --runs runs [--dry-run] [--table OUT.md]

For every module name N in M1..M5, M1_0..M5_0 the runs ``RUNS/<preset>-<N>-s<seed>`` that
finished (module.json present) are scored by benchmarks/score_runs.py on the training split and
on the held-out split. The seed shipped is chosen on the training split only: fewest collided
leaders, then time gap >= 0.6 s in >= 99 % of CAV steps, then the smallest
DR / DR_ctgff + running / running_ctgff + fuel / fuel_ctgff (each relative to ctg-ff on the same
leaders). Its module, card and episodes log are copied to
``mixedplatoon/resources/modules/<preset>/N.*``; the card gets ``training_split_metrics`` (the
shipped seed and ctg-ff), ``heldout_metrics`` (the shipped seed, ctg-ff, and every index over
all seeds: mean, 95 % CI of the mean with Student's t, per-seed values) and ``seed_selection``.
Held-out numbers are reported, never used for a choice.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from score_runs import score_run  # noqa: E402

KEYS = ("collided", "dr_last", "running_cost", "comfort", "fuel_ml_s", "tgap_ok_share",
        "min_time_gap_s")
RULE = ("seed chosen on the TRAINING split: fewest collided leaders, then time gap >= 0.6 s in "
        ">= 99 % of CAV steps, then the smallest DR/DR_ctgff + running/running_ctgff + "
        "fuel/fuel_ctgff")


def selection_key(row: dict) -> tuple:
    c = row["ctg_ff"]
    if row["dr_last"] is None:
        return (row["collided"], 1, np.inf)
    rel = (row["dr_last"] / c["dr_last"] + row["running_cost"] / c["running_cost"]
           + row["fuel_ml_s"] / c["fuel_ml_s"])
    return (row["collided"], 0 if (row["tgap_ok_share"] or 0) >= 0.99 else 1, rel)


def over_seeds(rows: list[dict]) -> dict:
    from scipy import stats

    out = {"n_seeds": len(rows), "seeds": [r["seed"] for r in rows]}
    keys = list(KEYS) + (["vs_field_pct." + k for k in rows[0].get("vs_field_pct", {})]
                         if all("vs_field_pct" in r for r in rows) else [])
    for key in keys:
        if key.startswith("vs_field_pct."):
            vals = [r["vs_field_pct"][key.split(".", 1)[1]] for r in rows]
        else:
            vals = [r[key] for r in rows]
        if any(v is None for v in vals):
            out[key] = {"per_seed": vals}
            continue
        x = np.asarray(vals, float)
        mean = float(x.mean())
        half = (float(stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size))
                if x.size > 1 else None)
        out[key] = {"mean": round(mean, 5), "ci95": None if half is None else
                    [round(mean - half, 5), round(mean + half, 5)],
                    "per_seed": [round(v, 5) for v in vals]}
    return out


def main(argv=None):
    from mixedplatoon.controllers.rl import modules_root
    from mixedplatoon.fileio import atomic_write_text

    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", required=True)
    ap.add_argument("--runs", type=Path, default=Path("runs"))
    ap.add_argument("--names", nargs="*", default=None)
    ap.add_argument("--dry-run", action="store_true")
    ap.add_argument("--table", type=Path, default=None, help="append a markdown table here")
    args = ap.parse_args(argv)
    names = args.names or [f"M{k}{s}" for s in ("", "_0") for k in range(1, 6)]
    lines = []
    for name in names:
        runs = sorted(d for d in args.runs.glob(f"{args.preset}-{name}-s*")
                      if (d / "module.json").exists() and d.name.split("-s")[-1].isdigit())
        if not runs:
            print(f"{args.preset} {name}: no finished run", flush=True)
            continue
        train = [score_run(d, "train") for d in runs]
        held = [score_run(d, "heldout") for d in runs]
        best = min(range(len(runs)), key=lambda i: selection_key(train[i]))
        card = json.loads((runs[best] / "module.json").read_text())
        card["training_split_metrics"] = {"module": {k: train[best][k] for k in KEYS},
                                          "ctg-ff": train[best]["ctg_ff"],
                                          "vs_field_pct": train[best].get("vs_field_pct"),
                                          "n_leaders": train[best]["n_leaders"]}
        card["heldout_metrics"] = {
            "shipped_seed": {k: held[best][k] for k in KEYS},
            "vs_field_pct": held[best].get("vs_field_pct"),
            "ctg-ff": held[best]["ctg_ff"], "n_leaders": held[best]["n_leaders"],
            "over_seeds": over_seeds(held),
            "wall_time_s_per_seed": [r["wall_time_s"] for r in held]}
        card["seed_selection"] = {"rule": RULE, "seed": card["seed"],
                                  "training_split_per_seed": [
                                      {"seed": r["seed"], **{k: r[k] for k in KEYS}}
                                      for r in train]}
        card["metrics_note"] = (
            "SPEC 8 indexes (mixedplatoon.evaluation.evaluate_module): k CAVs behind every "
            "leader >= 30 s of the split, topology '0'*k; costs in ft units averaged over CAVs, "
            "dampening ratio of CAV k against the module leader, fuel = CAV mean (ml/s)")
        o = held[best]
        s = card["heldout_metrics"]["over_seeds"]

        def ms(key, spec=".3f", s=s):
            v = s.get(key, {})
            if "mean" not in v:
                return "-"
            ci = v["ci95"]
            return (f"{v['mean']:{spec}}" + (f" [{ci[0]:{spec}}, {ci[1]:{spec}}]" if ci else ""))

        lines.append(f"| {args.preset} {name} | {card['seed']} ({len(runs)}) | {o['collided']} | "
                     f"{o['dr_last']} | {o['running_cost']} | {o['fuel_ml_s']} | "
                     f"{o['tgap_ok_share']} | {ms('collided', '.1f')} | {ms('dr_last')} | "
                     f"{ms('running_cost', '.2f')} | {ms('fuel_ml_s')} | "
                     f"{o['ctg_ff']['dr_last']} / {o['ctg_ff']['running_cost']} / "
                     f"{o['ctg_ff']['fuel_ml_s']} | {card['wall_time_s']} |")
        print(lines[-1], flush=True)
        if o.get("vs_field_pct"):
            print(f"   vs field (held-out, shipped seed): {o['vs_field_pct']}", flush=True)
        if args.dry_run:
            continue
        dest = modules_root() / args.preset
        dest.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(runs[best] / "module.safetensors", dest / f"{name}.safetensors")
        atomic_write_text(dest / f"{name}.json", json.dumps(card, indent=2, sort_keys=True) + "\n")
        shutil.copyfile(runs[best] / "episodes.csv", dest / f"{name}.episodes.csv")
    if args.table and lines:
        head = ("| module | seed shipped (seeds) | coll | DR_k | running | fuel | share >= 0.6 s "
                "| coll mean [95 % CI] | DR_k mean [CI] | running mean [CI] | fuel mean [CI] | "
                "ctg-ff DR / running / fuel | wall s |\n" + "|---" * 13 + "|\n")
        with open(args.table, "a") as fh:
            fh.write(head + "\n".join(lines) + "\n\n")


if __name__ == "__main__":
    main()
