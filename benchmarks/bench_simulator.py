"""Simulator throughput in vehicle-steps/s: batched engine vs a plain per-vehicle Python loop.

    python benchmarks/bench_simulator.py [--repeats 5] [--steps 600]

Platoons of 16 vehicles (leader + 15 followers, mixed topology, IDM HDVs and ctg CAVs), on one
core. Each cell is the median of --repeats runs, all measured in this one run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from mixedplatoon.controllers.linear import ConstantTimeGap  # noqa: E402
from mixedplatoon.engines.internal import simulate  # noqa: E402
from mixedplatoon.physics.idm import SETA_LANE2_QUICKFIT  # noqa: E402
from mixedplatoon.physics.reference import reference_rollout  # noqa: E402
from mixedplatoon.physics.rollout import LeaderProfiles  # noqa: E402

TOPOLOGY = "010110100101101"  # 15 followers: 16 vehicles with the leader


def leader_speeds(n_platoons: int, n_steps: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n_steps) * 0.1
    periods = rng.uniform(10, 40, n_platoons)
    return [10 + 3 * np.sin(2 * np.pi * t / p) for p in periods]


def time_batched(n_platoons: int, n_steps: int, repeats: int, record: bool) -> float:
    leaders = LeaderProfiles.from_speeds(leader_speeds(n_platoons, n_steps))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate(leaders, TOPOLOGY, ConstantTimeGap(), SETA_LANE2_QUICKFIT, record=record)
        rates.append(n_platoons * 16 * (n_steps - 1) / (time.perf_counter() - t0))
    return statistics.median(rates)


def time_reference(n_steps: int, repeats: int) -> float:
    speed = list(leader_speeds(1, n_steps)[0])
    topo = [int(c) for c in TOPOLOGY]
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        reference_rollout(speed, 0.0, 4.572, topo, SETA_LANE2_QUICKFIT)
        rates.append(16 * (n_steps - 1) / (time.perf_counter() - t0))
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--batches", default="1,64,4096")
    args = parser.parse_args()
    ref = time_reference(args.steps, args.repeats)
    print(f"platoons of 16 vehicles, {args.steps} steps, median of {args.repeats} runs")
    print(f"{'implementation':<34}{'platoons':>9}{'vehicle-steps/s':>18}{'x loop':>9}")
    print(f"{'per-vehicle Python loop':<34}{1:>9}{ref:>18.3g}{1.0:>9.1f}")
    for b in (int(x) for x in args.batches.split(",")):
        for record in (False, True):
            if record and b > 1024:
                continue  # the recorded arrays would take GBs
            rate = time_batched(b, args.steps, args.repeats, record)
            label = "batched numpy" + (" (recording)" if record else "")
            print(f"{label:<34}{b:>9}{rate:>18.3g}{rate / ref:>9.1f}")


if __name__ == "__main__":
    main()
