"""Side by side: modules trained with preset 'paper' vs 'default', and the linear baselines,
scored by the docs/spec.md §8 indexes on the TRAINING leaders (whole trajectories; no held-out
data).

    python benchmarks/bench_presets.py RUN_DIR [RUN_DIR ...]
    python benchmarks/bench_presets.py --ship RUN_DIR [RUN_DIR ...]

``--ship``: each RUN_DIR named ``<preset>-M<k>`` or ``<preset>-M<k>_0`` is copied into
``mixedplatoon/resources/modules/<preset>/`` (module, card, ``.episodes.csv``) and the card gets
``training_split_metrics`` (mixedplatoon.metrics.evaluate: the module, its prior alone for a
residual module, the registry's ctg and ctg-ff) — how the shipped modules were made.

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
from mixedplatoon.engines.internal import simulate
from mixedplatoon.fuel import vt_micro
from mixedplatoon.physics.idm import IDMParams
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
                          ("ctg-ff", ConstantTimeGap(feedforward_gain=0.4, name="ctg-ff"))):
            rows.append((f"{name} k={k}", score(simulate(leaders, "0" * k, ctl, IDMParams()), k)))
    keys = list(rows[0][1])
    print(f"{leaders.n_platoons} training leaders >= 30 s, whole trajectories\n")
    print("| run | " + " | ".join(keys) + " |")
    print("|---" * (len(keys) + 1) + "|")
    for name, s in rows:
        print(f"| {name} | " + " | ".join(f"{s[key]:.3f}" if not isinstance(s[key], int)
                                          else str(s[key]) for key in keys) + " |")


class _Module:
    """The module (or, with zero=True, its action prior alone) on CAVs 1..k behind vehicle 0."""

    name = "rl"

    def __init__(self, policy, k, zero=False):
        self.policy, self.k, self.zero = policy, k, zero
        self.sub = Subsystem(0, tuple(range(1, k + 1)))

    def reset(self, n_platoons, topology):
        return None

    def __call__(self, obs):
        from mixedplatoon.env.action import command_from_platoon
        from mixedplatoon.env.observation import observation_from_platoon

        a = np.zeros_like(obs.speed)
        x = observation_from_platoon(obs, self.sub, self.policy.obs_variant)
        u = np.zeros((x.shape[0], self.k)) if self.zero else self.policy.act(x)
        a[:, 1:self.k + 1] = command_from_platoon(u, obs, self.sub, self.policy.action)
        return a


def _num(x, digits=4):
    x = float(x)
    return round(x, digits) if np.isfinite(x) else None


def evaluate_indexes(leaders, controller, k):
    """docs/spec.md §8 indexes (metrics.evaluate) of k CAVs behind the leaders; non-colliding
    runs."""
    from mixedplatoon.metrics import evaluate
    from mixedplatoon.physics.idm import idm_preset

    roll = simulate(leaders, "0" * k, controller, idm_preset())
    df = evaluate(roll).vehicles
    ok = ~df.collided
    last = df[(df["index"] == k) & ok]
    cav = df[(df.role == "cav") & ok]
    lead = df[(df["index"] == 0) & ok]
    steps = cav.valid_steps.sum()
    share = (cav.share_time_gap_below_0_6 * cav.valid_steps).sum() / steps if steps else np.nan
    fl, fz = lead.fuel_ml_per_s.mean(), last.fuel_ml_per_s.mean()
    return {"collided": int((roll.collision_step >= 0).sum()),
            "dampening_ratio_last": _num(last.dampening_ratio.mean()),
            "control_cost": _num(cav.control_efficiency_cost.mean()),
            "comfort_cost": _num(cav.comfort_cost.mean()),
            "running_cost": _num(cav.running_cost.mean()),
            "fuel_ml_s": _num(cav.fuel_ml_per_s.mean()), "fuel_leader_ml_s": _num(fl),
            "fuel_last_ml_s": _num(fz), "fuel_drop_leader_to_last_pct": _num(100 * (fl - fz) / fl),
            "min_time_gap_s": _num(cav.min_time_gap_s.min()),
            "share_time_gap_below_0_6": _num(share, 6)}


def ship(run_dirs):
    import json
    import shutil

    from mixedplatoon.controllers.registry import make_controller
    from mixedplatoon.controllers.rl import load_numpy_policy, modules_root
    from mixedplatoon.fileio import atomic_write_text

    pl = training_leaders(min_duration_s=30.0)
    leaders = leader_profiles(pl)
    baselines = {}
    for d in map(Path, run_dirs):
        preset, name = d.name.split("-", 1)
        pol = load_numpy_policy(d / "module")
        k = pol.k
        card = json.loads((d / "module.json").read_text())
        if k not in baselines:
            baselines[k] = {n: evaluate_indexes(leaders, make_controller(n), k)
                            for n in ("ctg", "ctg-ff")}
        m = {"module": evaluate_indexes(leaders, _Module(pol, k), k), **baselines[k]}
        if pol.action.residual:
            m["prior_alone"] = evaluate_indexes(leaders, _Module(pol, k, zero=True), k)
        card["training_split_metrics"] = m
        card["metrics_note"] = (
            f"docs/spec.md §8 indexes over the whole trajectories of the {len(pl)} TRAINING "
            "leaders >= 30 s "
            "(mixedplatoon.data.training_leaders), topology '0'*k, vehicle 0 = module leader; "
            "costs in ft units averaged over CAVs; dampening ratio of CAV k; no held-out data used")
        card["data_split"] = {"split": "training",
                              "training_leaders_used": card.get("training_leaders"),
                              "training_leaders_scored": len(pl)}
        out = modules_root() / preset
        out.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(d / "module.safetensors", out / f"{name}.safetensors")
        atomic_write_text(out / f"{name}.json", json.dumps(card, indent=2, sort_keys=True) + "\n")
        shutil.copyfile(d / "episodes.csv", out / f"{name}.episodes.csv")
        print(f"{preset} {name}: " + " ".join(f"{a}={b}" for a, b in m["module"].items()))


if __name__ == "__main__":
    if sys.argv[1:2] == ["--ship"]:
        ship(sys.argv[2:])
    else:
        main(sys.argv[1:])
