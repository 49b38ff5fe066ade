"""Side by side: modules trained with preset 'paper' vs 'default', and the linear baselines,
scored by the SPEC 8 indexes on the TRAINING leaders (whole trajectories; no held-out data).

    /work/venv/bin/python benchmarks/bench_presets.py RUN_DIR [RUN_DIR ...]

Each RUN_DIR is a `mixedplatoon train` output (module.safetensors + module.json). Indexes per
run, averaged over the CAVs of the module and over leaders that did not collide; the dampening
ratio is that of the LAST CAV against the module leader (vehicle 0).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from mixedplatoon import units
from mixedplatoon.controllers.linear import ConstantTimeGap
from mixedplatoon.data import leader_profiles, training_leaders
from mixedplatoon.fuel import vt_micro
from mixedplatoon.physics.idm import IDMParams
from mixedplatoon.physics.rollout import simulate
from mixedplatoon.topology import Subsystem
from mixedplatoon.train.export import load_policy
from mixedplatoon.train.guided import PolicyController


def score(roll, k):
    b, t, _ = roll.speed.shape
    n = roll.valid_steps  # transitions before the end or the collision
    mask = np.arange(t)[None, :] < n[:, None]  # (B, T) steps that count
    v, a, x = roll.speed, roll.accel, roll.position
    spacing = x[:, :, :-1] - x[:, :, 1:]
    dd = units.m_to_ft(spacing - units.equilibrium_spacing_m(v[:, :, 1:]))
    dv = units.m_to_ft(v[:, :, :-1] - v[:, :, 1:])
    a_ft = units.m_to_ft(a[:, :, 1:])
    m = mask[:, :, None]
    cnt = np.maximum(mask.sum(1), 1)[:, None]
    control = np.where(m, dd**2 + 0.5 * dv**2, 0).sum(1) / cnt
    comfort = np.where(m, 0.5 * a_ft**2, 0).sum(1) / cnt
    fuel = np.where(m, vt_micro(v[:, :, 1:], a[:, :, 1:]), 0).sum(1) / cnt
    a0 = np.sqrt(np.where(mask, a[:, :, 0] ** 2, 0).sum(1))
    dr = np.sqrt(np.where(mask, a[:, :, k] ** 2, 0).sum(1)) / a0
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = np.where(m & (v[:, :, 1:] > 0.5), roll.gap[:, :, 1:] / v[:, :, 1:], np.inf)
    ok = roll.collision_step < 0
    if not ok.any():
        return {"collided": int((~ok).sum()), **dict.fromkeys(
            ("DR_last", "control", "comfort", "running", "fuel_ml_s", "min_tgap_s"), np.nan)}
    return {"collided": int((~ok).sum()), "DR_last": dr[ok].mean(),
            "control": control[ok].mean(), "comfort": comfort[ok].mean(),
            "running": (control + comfort)[ok].mean(), "fuel_ml_s": fuel[ok].mean(),
            "min_tgap_s": tg[ok].min()}


def main(run_dirs):
    leaders = leader_profiles(training_leaders(min_duration_s=30.0))
    rows = []
    ks = set()
    for d in run_dirs:
        pol = load_policy(f"{d}/module")
        k = pol.k
        ks.add(k)
        ctrl = PolicyController(pol, Subsystem(0, tuple(range(1, k + 1))), pol.obs_variant)
        roll = simulate(leaders, "0" * k, ctrl, IDMParams())
        c = pol.card
        label = f"{Path(d).name}: M_{k} {c['preset']} (seed {c['seed']}, {c['timesteps']} steps)"
        rows.append((label, score(roll, k)))
    for k in sorted(ks):
        for name, ctl in (("ctg", ConstantTimeGap()),
                          ("ctg-ff 0.5", ConstantTimeGap(feedforward_gain=0.5, name="ctg-ff"))):
            rows.append((f"{name} k={k}", score(simulate(leaders, "0" * k, ctl, IDMParams()), k)))
    keys = list(rows[0][1])
    print(f"{leaders.n_platoons} training leaders >= 30 s, whole trajectories\n")
    print("| run | " + " | ".join(keys) + " |")
    print("|---" * (len(keys) + 1) + "|")
    for name, s in rows:
        print(f"| {name} | " + " | ".join(f"{s[key]:.3f}" if not isinstance(s[key], int)
                                          else str(s[key]) for key in keys) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
