"""Per-control-decision latency of the CAV controllers, side by side on the same states.

    python benchmarks/bench_controllers.py [--steps 600] [--rounds 5] [--json out.json]

A "decision" is one controller call for one platoon (B = 1) whose CAVs form one subsystem of k
CAVs behind the platoon leader (k = 1: topology "0"; k = 5: "00000"): the controller returns
all k accelerations. The states are recorded once from a ctg rollout behind a sinusoidal leader
with a braking episode, and every controller sees the same sequence, in order (so the MPC's warm
start works as in closed loop). Rounds interleave the controllers, so machine noise hits them
alike; the table gives the median and p99 over all timed calls (the first 20 of each pass are
warm-up and not timed), in microseconds, on one core.

The RL rows time the shipped modules' full decision (module.decision: observation, policy,
residual prior, safety cap) on its default backend ('auto': numba where it is installed, else
Python scalar math) and, for k = 5, on the numba, scalar and numpy backends: the same commands
bit for bit, side by side with the MPC in one run. The numba kernels compile at their first
call in the process, inside the untimed warm-up of the first pass.

To add a controller, register a factory:

    BENCHMARKS["m5"] = Bench(lambda: MyPolicyController(...), sizes=(5,))

where the object has ``reset(n_platoons, topology)`` and ``__call__(obs) -> (B, V)``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from mixedplatoon.controllers.deep_lcc import DeepLCC  # noqa: E402
from mixedplatoon.controllers.linear import ConstantTimeGap  # noqa: E402
from mixedplatoon.controllers.milanes import SumoACC, SumoCACC  # noqa: E402
from mixedplatoon.controllers.mpc import MPCController  # noqa: E402
from mixedplatoon.controllers.rl import ModuleController  # noqa: E402
from mixedplatoon.engines.internal import simulate  # noqa: E402
from mixedplatoon.physics.idm import TREIBER2000  # noqa: E402
from mixedplatoon.physics.observe import copy_observation  # noqa: E402
from mixedplatoon.physics.rollout import LeaderProfiles, Observation  # noqa: E402

WARMUP = 20
# the "k" column counts CAVs; a row with hdvs_behind > 0 has that many HDVs behind them


class BackendController(ModuleController):
    """ModuleController whose decisions use one module.decision backend."""

    def __init__(self, backend: str):
        super().__init__(energy_weight=2.5)
        self.backend = backend

    def reset(self, n_platoons, topology):
        from mixedplatoon.module import decision

        default, decision.BACKEND = decision.BACKEND, self.backend
        try:
            super().reset(n_platoons, topology)
        finally:
            decision.BACKEND = default


@dataclass
class Bench:
    factory: Callable[[], object]  # -> a fresh Controller
    sizes: tuple[int, ...] = (1, 5)  # subsystem sizes k to time it on
    hdvs_behind: int = 0  # HDVs behind the k CAVs (topology "0" * k + "1" * hdvs_behind)

    def topology(self, k: int) -> str:
        return "0" * k + "1" * self.hdvs_behind


BENCHMARKS: dict[str, Bench] = {
    "acc": Bench(SumoACC),
    "cacc": Bench(SumoCACC),
    "acc spacing=paper": Bench(lambda: SumoACC(spacing="paper"), sizes=(5,)),
    "cacc spacing=paper": Bench(lambda: SumoCACC(spacing="paper"), sizes=(5,)),
    "ctg": Bench(ConstantTimeGap),
    "ctg-ff": Bench(lambda: ConstantTimeGap(feedforward_gain=0.4, name="ctg-ff"), sizes=(5,)),
    "mpc H=50 h=0.1": Bench(lambda: MPCController(horizon=50, step_s=0.1)),
    "mpc H=25 h=0.2": Bench(lambda: MPCController(horizon=25, step_s=0.2)),
    # the shipped RL modules (M_1 and M_5, F = 2.5), full decision: observation, policy,
    # residual prior and safety cap (module.decision; default backend 'auto': numba where it
    # imports, else scalar math)
    "rl (shipped M_k)": Bench(lambda: ModuleController(energy_weight=2.5)),
    # the same decision with its kernels compiled by numba, in Python scalar math (the
    # default without numba) and vectorised in numpy
    "rl numba backend": Bench(lambda: BackendController("numba"), sizes=(5,)),
    "rl scalar backend": Bench(lambda: BackendController("scalar"), sizes=(5,)),
    "rl numpy backend": Bench(lambda: BackendController("numpy"), sizes=(5,)),
    # DeeP-LCC over the whole mixed platoon: 1 CAV followed by 4 HDVs, and 5 CAVs
    "deep-lcc 1 CAV + 4 HDVs": Bench(lambda: DeepLCC(), sizes=(1,), hdvs_behind=4),
    "deep-lcc": Bench(lambda: DeepLCC(), sizes=(5,)),
}


def leader_speeds(n_steps: int) -> np.ndarray:
    t = np.arange(n_steps) * 0.1
    v = 15.0 + 2.0 * np.sin(2 * np.pi * t / 10.0) + 1.0 * np.sin(2 * np.pi * t / 3.7)
    k = n_steps // 2
    v[k:] = np.maximum(v[k - 1] - 0.3 * np.arange(1, n_steps - k + 1), 5.0)
    return v


def record_states(topology: str, n_steps: int) -> list[Observation]:
    """Observations (B = 1) of a platoon (CAVs driven by ctg), one per step."""
    states: list[Observation] = []

    class Recorder(ConstantTimeGap):
        def __call__(self, obs):
            states.append(copy_observation(obs))
            return super().__call__(obs)

    simulate(LeaderProfiles.from_speeds([leader_speeds(n_steps)]), topology, Recorder(),
             TREIBER2000)
    return states


def time_pass(ctrl, topology: str, states: list[Observation]
              ) -> tuple[list[float], list[float]]:
    """Wall-clock and process (CPU) seconds of each timed call."""
    ctrl.reset(1, tuple(int(c) for c in topology))
    out, cpu = [], []
    for i, obs in enumerate(states):
        c0 = time.process_time()
        t0 = time.perf_counter()
        ctrl(obs)
        dt = time.perf_counter() - t0
        dc = time.process_time() - c0
        if i >= WARMUP:
            out.append(dt)
            cpu.append(dc)
    return out, cpu


def run(n_steps: int, rounds: int, names: list[str] | None = None) -> list[dict]:
    names = names or list(BENCHMARKS)
    topos = sorted({BENCHMARKS[n].topology(k) for n in names for k in BENCHMARKS[n].sizes})
    states = {t: record_states(t, n_steps) for t in topos}
    samples: dict[tuple[str, int], list[float]] = {
        (n, k): [] for n in names for k in BENCHMARKS[n].sizes
    }
    cpu: dict[tuple[str, int], list[float]] = {key: [] for key in samples}
    for _ in range(rounds):
        for name in names:
            for k in BENCHMARKS[name].sizes:
                topo = BENCHMARKS[name].topology(k)
                wall, proc = time_pass(BENCHMARKS[name].factory(), topo, states[topo])
                samples[(name, k)] += wall
                cpu[(name, k)] += proc
    rows = []
    for (name, k), s in samples.items():
        us = np.array(s) * 1e6
        rows.append(
            {
                "controller": name,
                "k": k,
                "topology": BENCHMARKS[name].topology(k),
                "median_us": float(np.median(us)),
                "p99_us": float(np.percentile(us, 99)),
                "median_cpu_us": float(np.median(np.array(cpu[(name, k)]) * 1e6)),
                "calls": int(us.size),
            }
        )
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| controller | topology | median (us) | p99 (us) | median CPU (us) | calls |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['controller']} | {r['topology']} | {r['median_us']:.1f} | {r['p99_us']:.1f} "
            f"| {r['median_cpu_us']:.1f} | {r['calls']} |"
        )
    return "\n".join(lines)


def closed_loop(n_steps: int, names: list[str] | None = None, k: int = 5) -> str:
    """Indexes (docs/spec.md §8, metrics.evaluate) of each controller driving k CAVs behind the
    leader."""
    from mixedplatoon.metrics import evaluate

    leaders = LeaderProfiles.from_speeds([leader_speeds(n_steps)])
    lines = [
        f"| controller (k = {k}) | DR last CAV | mean running cost (ft) | min time gap (s) "
        "| collisions |",
        "|---|---|---|---|---|",
    ]
    for name in names or list(BENCHMARKS):
        r = simulate(leaders, "0" * k, BENCHMARKS[name].factory(), TREIBER2000)
        m = evaluate(r).platoons.iloc[0]
        tg = np.min(r.gap[0, :, 1:] / np.maximum(r.speed[0, :, 1:], 1e-9))
        lines.append(
            f"| {name} | {m['last_dampening_ratio']:.3f} | {m['running_cost']:.2f} | {tg:.2f} "
            f"| {int(r.collision_step[0] >= 0)} |"
        )
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--only", nargs="*", help="controller names (default: all)")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    ap.add_argument(
        "--closed-loop", action="store_true", help="also print closed-loop indexes (k = 5)"
    )
    args = ap.parse_args(argv)
    unknown = [n for n in args.only or [] if n not in BENCHMARKS]
    if unknown:
        ap.error(f"unknown controllers {unknown}; available: {', '.join(BENCHMARKS)}")
    rows = run(args.steps, args.rounds, args.only)
    print(table(rows))
    if args.closed_loop:
        print()
        print(closed_loop(args.steps, args.only))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
