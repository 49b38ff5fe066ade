"""DeeP-LCC's data length: the smallest T of the rank condition vs the default 3 x T_min, behind
the first training leaders (a setting is chosen on the training split, never on the held-out
one), one CAV followed by four default HDVs, beside ctg and lcc (docs/deep_lcc.md,
"Deviations"). Prints one JSON line per controller.

    python benchmarks/deep_lcc_data_length.py [--leaders 10]
"""

from __future__ import annotations

import argparse
import json
import time

from mixedplatoon.controllers.deep_lcc import DeepLCC
from mixedplatoon.controllers.registry import make_controller
from mixedplatoon.data import leader_profiles, training_leaders
from mixedplatoon.engines.internal import simulate
from mixedplatoon.metrics import evaluate
from mixedplatoon.physics.hdv.registry import resolve_hdv
from mixedplatoon.units import MIN_LEADER_DURATION_S

TOPOLOGY = "01111"
KEYS = ("running_cost", "fuel_ml_per_s", "last_dampening_ratio", "min_time_gap_s",
        "mean_speed_mps")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--leaders", type=int, default=10)
    args = ap.parse_args(argv)
    lp = leader_profiles(training_leaders(MIN_LEADER_DURATION_S)[:args.leaders])
    hdv = resolve_hdv(None)
    runs = {"deep-lcc T = T_min": DeepLCC(data_length_factor=1.0),
            "deep-lcc T = 3 T_min (default)": DeepLCC(),
            "ctg": make_controller("ctg"), "lcc": make_controller("lcc")}
    for label, ctrl in runs.items():
        c0 = time.process_time()
        out = simulate(lp, TOPOLOGY, ctrl, hdv)
        cpu = time.process_time() - c0
        s = evaluate(out).summary()
        row = {"controller": label, "topology": TOPOLOGY, "n_leaders": lp.n_platoons,
               "n_collided": s["n_collided"], **{k: s["means"].get(k) for k in KEYS},
               "cpu_ms_per_decision": 1e3 * cpu / (lp.n_platoons * lp.n_steps)}
        problem = getattr(ctrl, "problem", None)
        if problem is not None:
            row.update(data_length=int(problem.n_g and ctrl.data_for(out.topology).length),
                       qp_variables=problem.n_g, n_fallbacks=ctrl.n_fallbacks,
                       n_closed_form=ctrl.n_closed_form, n_active_set=ctrl.n_active_set,
                       n_osqp=ctrl.n_osqp)
        print(json.dumps(row))


if __name__ == "__main__":
    main()
