"""Ablation of the `paper` preset's deviations from Table 1, on M_1, TRAINING leaders only.

    python benchmarks/ablate_paper.py --out runs/ablation [--seeds 0] [--only NAME ...]

Trains M_1 (F = 2.5) with the `paper` preset and with each deviation reverted to the paper's
value one at a time (and with all of them reverted: `paper-table1`), then scores every run on
the training split (benchmarks/score_runs.py). One JSON line per run in OUT/ablation.jsonl;
finished runs are skipped on a rerun.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mixedplatoon.train.presets import PAPER, PAPER_TABLE1
from mixedplatoon.train.trainer import train_module

# name -> (preset, timesteps or None for the preset's budget)
VARIANTS = {
    "paper": (PAPER, None),
    "safety cap on M_1 too (action direct-capped)": (PAPER.override(safety_cap_from_k=1), None),
    "lr 1e-5 (Table 1)": (PAPER.override(learning_rate=1e-5), None),
    "4 workers x 512 steps, minibatch 512, 10 epochs (Table 1)": (
        PAPER.override(n_envs=4, n_steps=512, batch_size=512, n_epochs=10), None),
    "no observation normalisation": (PAPER.override(norm_obs=False), None),
    "initial log std 0 (SB3 default)": (PAPER.override(log_std_init=0.0), None),
    "budget 400 episodes (Table 1)": (PAPER, 400 * 218),
    "all of Table 1 (paper-table1)": (PAPER_TABLE1, None),
}


def slug(name: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in name.lower()).strip("-")[:40]


def main(argv=None):  # noqa: C901
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from score_runs import score_run

    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--only", nargs="*", default=None)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "ablation.jsonl"
    done = set()
    if log.exists():
        done = {(r["variant"], r["seed"]) for r in map(json.loads, log.read_text().splitlines())}
    for name, (preset, steps) in VARIANTS.items():
        if args.only and not any(o in name for o in args.only):
            continue
        for seed in map(int, args.seeds.split(",")):
            if (name, seed) in done:
                continue
            run = args.out / f"{slug(name)}-s{seed}"
            if not (run / "module.json").exists():
                train_module(1, run, preset, 2.5, timesteps=steps, seed=seed, progress=False,
                             plot=False)
            row = {"variant": name, **score_run(run, "train")}
            print(json.dumps(row), flush=True)
            with open(log, "a") as fh:
                fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
