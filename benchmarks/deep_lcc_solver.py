"""DeeP-LCC's QP: the controller's closed form (no inequality row binds) and active set (one
does) against OSQP at its default tolerance, each judged against a tight OSQP solve (eps 1e-8,
polished) of the same QPs, recorded behind a training leader (docs/deep_lcc.md, "Solver
accuracy and cost"). Prints one JSON line per platoon, kind of state and solver.

    python benchmarks/deep_lcc_solver.py [--states 60] [--duration S]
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

# one CAV followed by four HDVs (the published case) and two mixed 15-follower platoons (8 and
# 6 CAVs)
TOPOLOGIES = ("01111", "010011010110100", "011110010101110")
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
    ap.add_argument("--states", type=int, default=60,
                    help="recorded QPs compared per platoon and kind")
    ap.add_argument("--duration", type=float, default=None,
                    help="seconds of the leader run (default: all of it)")
    args = ap.parse_args(argv)
    leader = training_leaders(MIN_DURATION_S)[0]
    steps = None if args.duration is None else int(round(args.duration / DT_S)) + 1
    lp = LeaderProfiles.from_speeds([leader.leader.speed_mps[:steps]],
                                    initial_positions_m=[float(leader.leader.position_m[0])],
                                    lengths_m=[leader.leader.length_m], ids=[leader.id])
    hdv = resolve_hdv(None)
    for topology in TOPOLOGIES:
        ctrl = Recording()
        simulate(lp, topology, ctrl, hdv)
        pr = ctrl.problem
        base = ctrl.settings()
        tight = dict(base, eps_abs=1e-8, eps_rel=1e-8, max_iter=400000, polishing=True)
        inactive = [bool(pr.closed_form(q[None], lo[None], hi[None])[1][0])
                    for q, lo, hi in ctrl.qps]
        common = dict(topology=topology, leader=leader.id, qp_variables=pr.n_g,
                      qp_rows=pr.n_rows, run_steps=len(ctrl.qps),
                      run_closed_form=ctrl.n_closed_form, run_active_set=ctrl.n_active_set,
                      run_osqp=ctrl.n_osqp)
        # the states where no inequality binds (closed form) and where one does (active set)
        for kind, want in (("closed form", True), ("active set", False)):
            pool = [i for i, ok in enumerate(inactive) if ok is want]
            if not pool:
                print(json.dumps({**common, "states": 0, "solver": kind}))
                continue
            pick = [pool[j] for j in np.unique(np.linspace(0, len(pool) - 1, args.states)
                                               .astype(int))]
            qps = [ctrl.qps[i] for i in pick]
            ref, t_ref, it_ref = osqp_commands(pr, qps, tight)
            default, t_def, it_def = osqp_commands(pr, qps, base)
            ours, times, certified = [], [], []
            for q, lo, hi in qps:
                t0 = time.perf_counter()
                g, ok = pr.closed_form(q[None], lo[None], hi[None])
                g, ok = g[0], bool(ok[0])
                if not ok:
                    g, ok = pr.active_set(g, lo[pr.n_eq:], hi[pr.n_eq:])
                times.append(time.perf_counter() - t0)
                ours.append(pr.first_input(g))
                certified.append(ok)
            cert = np.array(certified)
            got = np.array(ours)
            row = {**common, "states": len(qps)}
            print(json.dumps({**row, "solver": f"osqp eps 1e-8 polished (reference), {kind} "
                              "states", "median_ms": 1e3 * t_ref, "median_iterations": it_ref}))
            print(json.dumps({**row, "solver": f"osqp eps 1e-4 (default), {kind} states",
                              "median_ms": 1e3 * t_def, "median_iterations": it_def,
                              "max_abs_diff_mps2": float(np.abs(default - ref).max())}))
            print(json.dumps({**row, "solver": kind, "median_ms":
                              1e3 * float(np.median(times)), "share_certified":
                              float(cert.mean()), "max_abs_diff_mps2":
                              float(np.abs(got[cert] - ref[cert]).max()) if cert.any()
                              else None}))


if __name__ == "__main__":
    main()
