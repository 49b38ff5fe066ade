"""Throughput of the module environments and of PPO training on them (medians of runs).

    python benchmarks/bench_env.py [--k 5] [--repeats 3]

Prints env steps/s for the single gymnasium env and the batched SB3 VecEnv (B = 4, 64, 256),
then PPO training steps/s: SB3 PPO on one plain ModuleEnv (DummyVecEnv, SB3 defaults n_steps
2048, batch 64) vs the project's setups (preset 'default': B = 64; preset 'paper': B = 4),
same 64x64 network. Synthetic leaders (the numbers do not depend on the data). Last, where
the `default` preset's PPO time goes (env step, policy forward in the rollout, the rest of the
rollout, PPO's update), median seconds per 24,576 steps.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from mixedplatoon.env.leaders import synthetic_profiles
from mixedplatoon.env.module_env import ModuleEnv
from mixedplatoon.env.vector import ModuleVecEnv
from mixedplatoon.train.presets import DEFAULT, PAPER
from mixedplatoon.train.trainer import build_venv, make_model

torch.set_num_threads(1)
LEADERS = synthetic_profiles(32, 600, seed=0)


def env_single(k, steps):
    env = ModuleEnv(k=k, leaders=LEADERS, reward_variant="v2", obs_variant="v2")
    env.reset(seed=0)
    acts = np.random.default_rng(0).normal(0, 0.3, (steps, k)).astype(np.float32)
    t0 = time.perf_counter()
    for a in acts:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def env_batched(k, b, steps):
    venv = ModuleVecEnv(num_envs=b, k=k, leaders=LEADERS, reward_variant="v2", obs_variant="v2")
    venv.seed(0)
    venv.reset()
    n = max(1, steps // b)
    acts = np.random.default_rng(0).normal(0, 0.3, (n, b, k)).astype(np.float32)
    t0 = time.perf_counter()
    for a in acts:
        venv.step(a)
    return n * b / (time.perf_counter() - t0)


def ppo_plain(k, steps):
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: Monitor(ModuleEnv(k=k, leaders=LEADERS, reward_variant="v2",
                                                  obs_variant="v2"))])
    model = PPO("MlpPolicy", venv, seed=0, device="cpu", verbose=0,
                policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}})
    t0 = time.perf_counter()
    model.learn(steps)
    return model.num_timesteps / (time.perf_counter() - t0)


def ppo_ours(k, preset, steps):
    venv = build_venv(k, 2.5, preset, LEADERS)
    model = make_model(venv, preset, seed=0)
    t0 = time.perf_counter()
    model.learn(steps)
    return model.num_timesteps / (time.perf_counter() - t0)


def ppo_breakdown(k, preset, steps, repeats):
    """Median seconds per phase over ``repeats`` learn() calls of ``steps`` (one warm model)."""
    venv = build_venv(k, 2.5, preset, LEADERS)
    model = make_model(venv, preset, seed=0)
    model.learn(preset.n_envs * preset.n_steps)  # warm: the first rollout allocates
    acc: dict[str, float] = {}

    def timed(obj, name, key):
        fn = getattr(obj, name)

        def wrapper(*a, **kw):
            t0 = time.perf_counter()
            out = fn(*a, **kw)
            acc[key] = acc.get(key, 0.0) + time.perf_counter() - t0
            return out
        setattr(obj, name, wrapper)

    timed(venv, "step", "env step (with VecNormalize)")
    timed(model.policy, "forward", "policy forward (rollout)")
    timed(model, "collect_rollouts", "rollout")
    timed(model, "train", "PPO update")
    runs = []
    for _ in range(repeats):
        acc.clear()
        t0 = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        runs.append({"total": time.perf_counter() - t0, **acc})
    med = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
    med["rest of the rollout"] = (med["rollout"] - med["env step (with VecNormalize)"]
                                  - med["policy forward (rollout)"])
    return med


def median(fn, repeats):
    return statistics.median(fn() for _ in range(repeats))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    k, r = args.k, args.repeats
    print(f"module k = {k}, obs/reward variant v2, medians of {r} runs, torch threads 1\n")
    print("| environment | env steps/s |")
    print("|---|---|")
    print(f"| ModuleEnv (single gymnasium env) | {median(lambda: env_single(k, 20000), r):,.0f} |")
    for b in (4, 64, 256):
        s = median(lambda b=b: env_batched(k, b, 200_000 if b > 4 else 50_000), r)
        print(f"| ModuleVecEnv B = {b} | {s:,.0f} |")
    print("\n| PPO training (64x64 MLP) | steps/s |")
    print("|---|---|")
    print(f"| SB3 PPO, one plain ModuleEnv (n_steps 2048, batch 64, 10 epochs) | "
          f"{median(lambda: ppo_plain(k, 2048 * 3), r):,.0f} |")
    for name, p, steps in (("paper", PAPER, 2048 * 4), ("default", DEFAULT, 4096 * 6)):
        print(f"| ours, preset {name} (B = {p.n_envs}, n_steps {p.n_steps}, batch "
              f"{p.batch_size}, {p.n_epochs} epochs) | "
              f"{median(lambda p=p, steps=steps: ppo_ours(k, p, steps), r):,.0f} |")
    steps = 4096 * 6
    med = ppo_breakdown(k, DEFAULT, steps, r)
    print(f"\n| preset default, s per {steps:,} steps | median of {r} |")
    print("|---|---|")
    for key in ("env step (with VecNormalize)", "policy forward (rollout)",
                "rest of the rollout", "PPO update", "total"):
        print(f"| {key} | {med[key]:.3f} |")
    print(f"| = steps/s | {steps / med['total']:,.0f} |")


if __name__ == "__main__":
    main()
