"""Throughput and agreement of the SUMO engine against the internal engine.

    python benchmarks/bench_sumo.py [--steps 3000] [--repeats 5] [--batch 1 8]

For each batch size B: the same B platoons of 16 vehicles (leader + 15 followers, topology
"011010011101001", ctg CAVs, Treiber 2000 IDM HDVs) behind sinusoidal leaders with a braking
phase, run by `engines.sumo.simulate_sumo` and by `physics.rollout.simulate`. Prints the median
wall time of --repeats runs (SUMO: whole call, netconvert cached after the first run, libsumo
start and close included), steps/s (platoon steps, B per SUMO step) and vehicle-steps/s, and the
largest state difference between the two engines.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from mixedplatoon.controllers.linear import ConstantTimeGap
from mixedplatoon.engines.internal import simulate
from mixedplatoon.engines.sumo import simulate_sumo
from mixedplatoon.physics.idm import (
    SETA_LANE2_QUICKFIT,
    TREIBER2000,
    IDMParams,
    idm_acceleration,
    idm_equilibrium_gap,
)
from mixedplatoon.physics.kinematics import ballistic_step, bound_acceleration
from mixedplatoon.physics.rollout import LeaderProfiles

TOPOLOGY = "011010011101001"  # 15 followers: 8 HDVs, 7 CAVs


def leaders(batch: int, steps: int, dt: float = 0.1) -> LeaderProfiles:
    t = np.arange(steps) * dt
    speeds = []
    for k in range(batch):
        v = 15.0 + 2.5 * np.sin(2 * np.pi * t / (30.0 + k)) - np.sin(2 * np.pi * t / 7.0)
        k0 = steps // 2
        v[k0:] = np.maximum(v[k0 - 1] - 0.3 * np.arange(1, steps - k0 + 1), 3.0)
        speeds.append(v)
    return LeaderProfiles.from_speeds(speeds, initial_positions_m=np.arange(batch) * 10.0)


def single_follower_agreement(steps: int) -> None:
    """One SUMO IDM follower vs physics.idm + kinematics stepped by hand (no rollout)."""
    lp = leaders(1, steps)
    print(f"\nOne IDM follower, {steps} steps: SUMO vs physics.idm + physics.kinematics")
    print("| IDM set | max dx m | max dv m/s | follower a range m/s^2 |")
    print("|---|---|---|---|")
    sets = {"treiber2000": TREIBER2000, "seta-lane2-quickfit": SETA_LANE2_QUICKFIT,
            "delta2": IDMParams(25.0, 1.0, 1.5, 1.5, 2.0, 2.0)}
    for name, p in sets.items():
        ro = simulate_sumo(lp, "1", None, p)
        xl, vl, ll = lp.position_m[0], lp.speed_mps[0], float(lp.length_m[0])
        v = vl[0]
        x = xl[0] - ll - float(idm_equilibrium_gap(v, p))
        xs, vs = [x], [v]
        for t in range(steps - 1):
            a = bound_acceleration(v, idm_acceleration(v, xl[t] - ll - x, vl[t], p))
            x, v, _ = ballistic_step(x, v, a)
            xs.append(float(x))
            vs.append(float(v))
        dx = np.max(np.abs(ro.position[0, :, 1] - xs))
        dv = np.max(np.abs(ro.speed[0, :, 1] - vs))
        a = ro.accel[0, :-1, 1]
        print(f"| {name} | {dx:.2e} | {dv:.2e} | [{a.min():.2f}, {a.max():.2f}] |")


def timed(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 8])
    args = ap.parse_args()
    ctg = ConstantTimeGap()
    v_count = len(TOPOLOGY) + 1
    print(f"16-vehicle platoons, {args.steps} steps, median of {args.repeats} runs")
    print("| engine | B | wall s | steps/s | vehicle-steps/s | max dx m | max dv m/s |")
    print("|---|---|---|---|---|---|---|")
    for b in args.batch:
        lp = leaders(b, args.steps)
        simulate_sumo(lp, TOPOLOGY, ctg, TREIBER2000)  # warm-up: builds and caches the road
        t_int, ri = timed(lambda lp=lp: simulate(lp, TOPOLOGY, ctg, TREIBER2000), args.repeats)
        t_sumo, rs = timed(lambda lp=lp: simulate_sumo(lp, TOPOLOGY, ctg, TREIBER2000),
                           args.repeats)
        dx = float(np.max(np.abs(rs.position - ri.position)))
        dv = float(np.max(np.abs(rs.speed - ri.speed)))
        for name, t in (("internal", t_int), ("sumo", t_sumo)):
            steps = b * (args.steps - 1)
            print(f"| {name} | {b} | {t:.3f} | {steps / t:,.0f} | {steps * v_count / t:,.0f} "
                  f"| {dx:.2e} | {dv:.2e} |")
    single_follower_agreement(args.steps)


if __name__ == "__main__":
    main()
