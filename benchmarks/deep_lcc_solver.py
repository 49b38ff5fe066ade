"""DeeP-LCC's QP: the closed form against OSQP at its default tolerance, each judged against a
tight OSQP solve (eps 1e-8, polished) of the same QPs, recorded behind a training leader
(docs/deep_lcc.md, "Solver accuracy and cost"). Prints one JSON line per platoon and solver.

    python benchmarks/deep_lcc_solver.py [--states 60] [--duration 20]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from mixedplatoon.controllers.deep_lcc import DeepLCC
from mixedplatoon.data import training_leaders
from mixedplatoon.engines.internal import simulate
from mixedplatoon.physics.hdv.registry import resolve_hdv
from mixedplatoon.physics.rollout import LeaderProfiles
from mixedplatoon.units import DT_S

# one CAV followed by four HDVs (the published case) and a mixed 15-follower platoon (8 CAVs)
TOPOLOGIES = ("01111", "010011010110100")
MIN_DURATION_S = 50.0


class Recording(DeepLCC):
    """DeeP-LCC that keeps the (q, l, u) of every step's QP (platoon 0)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.qps: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def step_vectors(self, obs):  # type: ignore[no-untyped-def]
        q, lo, hi = super().step_vectors(obs)
        self.qps.append((q[0].copy(), lo[0].copy(), hi[0].copy()))
        return q, lo, hi


def osqp_commands(pr, qps, settings: dict) -> tuple[np.ndarray, float, float]:  # type: ignore[no-untyped-def]
    """First commands (n, m), median wall s per solve, median iterations: one OSQP problem
    warm-started along the recorded steps, as the controller's own."""
    import osqp

    solver = osqp.OSQP()
    solver.setup(pr.P, qps[0][0], pr.A, qps[0][1], qps[0][2], **settings)
    cmds, times, iters = [], [], []
    for q, lo, hi in qps:
        solver.update(q=q, l=lo, u=hi)
        t0 = time.perf_counter()
        res = solver.solve(raise_error=False)
        times.append(time.perf_counter() - t0)
        iters.append(res.info.iter)
        cmds.append(pr.first_input(res.x))
    return np.array(cmds), float(np.median(times)), float(np.median(iters))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=60, help="recorded QPs compared per platoon")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of the leader run")
    args = ap.parse_args(argv)
    leader = training_leaders(MIN_DURATION_S)[0]
    steps = int(round(args.duration / DT_S)) + 1
    lp = LeaderProfiles.from_speeds([leader.leader.speed_mps[:steps]],
                                    initial_positions_m=[float(leader.leader.position_m[0])],
                                    lengths_m=[leader.leader.length_m], ids=[leader.id])
    hdv = resolve_hdv(None)
    for topology in TOPOLOGIES:
        ctrl = Recording()
        simulate(lp, topology, ctrl, hdv)
        pr = ctrl.problem
        idx = np.linspace(10, len(ctrl.qps) - 1, args.states).astype(int)
        qps = [ctrl.qps[i] for i in idx]
        base = ctrl.settings()
        tight = dict(base, eps_abs=1e-8, eps_rel=1e-8, max_iter=400000, polishing=True)
        ref, t_ref, it_ref = osqp_commands(pr, qps, tight)
        default, t_def, it_def = osqp_commands(pr, qps, base)
        cf_cmds, ok, cf_times = [], [], []
        for q, lo, hi in qps:
            t0 = time.perf_counter()
            g, solved = pr.closed_form(q[None], lo[None], hi[None])
            cf_times.append(time.perf_counter() - t0)
            cf_cmds.append(pr.first_input(g[0]))
            ok.append(bool(solved[0]))
        ok_arr, cf = np.array(ok), np.array(cf_cmds)
        common = dict(topology=topology, leader=leader.id, states=len(qps), qp_variables=pr.n_g,
                      qp_rows=pr.n_rows, steps_closed_form_in_run=ctrl.n_closed_form,
                      steps_osqp_in_run=ctrl.n_osqp)
        print(json.dumps({**common, "solver": "osqp eps 1e-8 polished (reference)",
                          "median_ms": 1e3 * t_ref, "median_iterations": it_ref}))
        print(json.dumps({**common, "solver": "osqp eps 1e-4 (controller default)",
                          "median_ms": 1e3 * t_def, "median_iterations": it_def,
                          "max_abs_diff_mps2": float(np.abs(default - ref).max())}))
        print(json.dumps({**common, "solver": "closed form", "median_ms":
                          1e3 * float(np.median(cf_times)), "share_inactive": float(ok_arr.mean()),
                          "max_abs_diff_mps2": float(np.abs(cf[ok_arr] - ref[ok_arr]).max())
                          if ok_arr.any() else None}))


if __name__ == "__main__":
    main()
