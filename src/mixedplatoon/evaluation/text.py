"""What `mixedplatoon evaluate` prints: the comparison table (module, baselines, the best
linear law and the preview limit) and the targets."""

from __future__ import annotations

from mixedplatoon.evaluation.sections import last_vehicle


def _f(x: float | None, spec: str = ".3f") -> str:
    return "-" if x is None else format(x, spec)


def comparison_rows(result: dict) -> list[dict]:
    """Module vs baselines and limits: DR at the last CAV, running cost, fuel, min time gap,
    share of steps < 0.6 s, collided leaders."""
    secs = [("module", result)]
    for name, sec in result["baselines"].items():
        if sec.get("requested", True) or name == "ctg":
            secs.append((name + (" (hdv fallback)" if sec.get("fallback") else ""), sec))
            if "module_on_field_leaders" in sec:
                secs.append(("module on field leaders", sec["module_on_field_leaders"]))
    lim = result.get("limits") or {}
    for key in ("linear", "preview"):
        if lim.get(key):
            secs.append((lim[key]["label"], lim[key]))
    rows = []
    for name, sec in secs:
        p = sec["platoon"]
        rows.append({"controller": name, "n": sec["n_leaders"],
                     "dr_last": last_vehicle(sec, "dampening_ratio"),
                     "running_cost": p.get("running_cost"), "fuel": p.get("fuel_ml_per_s"),
                     "min_time_gap": p.get("min_time_gap_s"),
                     "share_below": p.get("share_time_gap_below_0_6_pooled"),
                     "collided": sec["n_collided"]})
    return rows


def format_comparison(result: dict) -> str:
    head = (f"{'controller':<30} {'n':>4} {'DR last':>8} {'running':>8} {'fuel':>7} "
            f"{'tg_min':>7} {'<0.6 s':>7} {'coll':>5}")
    units = f"{'':<30} {'':>4} {'':>8} {'ft2':>8} {'ml/s':>7} {'s':>7} {'%':>7} {'':>5}"
    lines = [head, units]
    for r in comparison_rows(result):
        share = None if r["share_below"] is None else 100 * r["share_below"]
        lines.append(f"{r['controller']:<30} {r['n']:>4} {_f(r['dr_last']):>8} "
                     f"{_f(r['running_cost'], '.2f'):>8} {_f(r['fuel']):>7} "
                     f"{_f(r['min_time_gap'], '.2f'):>7} {_f(share, '.2f'):>7} "
                     f"{r['collided']:>5}")
    return "\n".join(lines)


def format_limits(result: dict) -> str:
    """The preview sweep and the fuel floor, a few lines under the comparison."""
    lim = result.get("limits")
    if not lim:
        return ""
    fl = lim["fuel_floor"]
    lines = [f"fuel floor (cruise at each leader's mean speed, a = 0): "
             f"{fl['floor_ml_per_s']:.3f} ml/s vs the leaders' {fl['leader_ml_per_s']:.3f} "
             f"({fl['floor_vs_leader_pct']:.1f} % less): no follower that keeps pace without "
             "accelerating saves more",
             "preview QP (all future leader states known), DR last / running cost by weight "
             "on a^2 (x the comfort weight M; 'last': on the last CAV only): "
             + ", ".join(f"{r['weight']:g}M{' last' if r.get('on') == 'last' else ''}: "
                         f"{_f(r['dr_last'])} / {_f(r['running_cost'], '.2f')}"
                         for r in lim["preview_sweep"])]
    if lim.get("linear"):
        lines.append(f"best linear law: gains k_s/k_v/k_a = "
                     f"{'/'.join(format(g, 'g') for g in lim['linear']['gains'])}, "
                     f"{lim['linear']['source']}")
    return "\n".join(lines)


def format_targets(rows: list[dict]) -> str:
    lines = [f"{'target':<48} {'value':>9} {'thresh.':>9} {'status':>12}  note"]
    for r in rows:
        lines.append(f"{r['target']:<48} {_f(r['value']):>9} {_f(r['threshold']):>9} "
                     f"{r['status']:>12}  {r['note']}")
    return "\n".join(lines)
