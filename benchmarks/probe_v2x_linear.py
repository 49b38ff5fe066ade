"""How much a linear law gains from the V2X broadcast (module.v2x), on the training split.

    python benchmarks/probe_v2x_linear.py --split train [--gains 0,0.1,0.2,0.3] [--json OUT]

M_1 = the registry's ctg-ff (k_s 0.2, k_v 0.6, k_a 0.4) + k_ahead * the latest acceleration of
the connected vehicle ahead of the module leader, written as a linear module file
(baselines.write_linear_module) and scored by benchmarks/score_v2x.py behind the split's
recorded pairs (the pair's follower leads, its leader broadcasts). k_ahead = 0 is ctg-ff itself
(a check: it must give ctg-ff's numbers). Choose k_ahead on ``--split train`` only.
``--mixed TOPOLOGY`` (e.g. 010): the same laws in score_v2x's mixed-platoon scoring.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from mixedplatoon.baselines import write_linear_module
from score_runs import emit_row
from score_v2x import score, score_mixed


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", choices=("train", "heldout"), required=True)
    ap.add_argument("--gains", default="0,0.1,0.2,0.3,0.4", help="k_ahead values, comma-separated")
    ap.add_argument("--json", type=Path, default=None, help="append JSON lines here")
    ap.add_argument("--mixed", default=None, help="a mixed topology, e.g. 010")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        bases = [write_linear_module(Path(tmp) / f"ctgff_ahead_{i}", 1, 0.2, 0.6, 0.4,
                                     ahead_gain=float(g))
                 for i, g in enumerate(args.gains.split(","))]
        rows = (score_mixed(bases, args.split, args.mixed, Path(tmp)) if args.mixed
                else score(bases, args.split))
        for row in rows:
            row["run"] = Path(row["run"]).name
            emit_row(row, args.json)


if __name__ == "__main__":
    sys.exit(main())
