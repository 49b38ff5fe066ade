"""The verdict table at the top of the report: each headline result of the paper (Figs. 10,
14, 15, 20, 22), the paper's number, the project's, the physical limit where the limits
experiment computes one, and a status word.

Status: ``met`` (the project's number is at least as good as the paper's), ``missed by X``,
or ``beyond the limit on this data`` when the computed limit itself does not reach the paper's
number (so no controller in the limit's class could on these leaders). ``not measured`` when the
experiment or the controller did not run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

MET = "met"
BEYOND = "beyond the limit on this data"
NOT_MEASURED = "not measured"

# (figure, experiment, the comparison's quantity in that experiment's result, limit key in
# limits' "verdict_limits" or None)
HEADLINES = (
    ("Fig. 10", "two_vehicle", "dampening ratio reduction vs field, M_1 (M_k)",
     "field_reduction_dampening_ratio_pct"),
    ("Fig. 10", "two_vehicle", "comfort cost reduction vs field, M_1 (M_k)",
     "field_reduction_comfort_cost_pct"),
    ("Fig. 10", "two_vehicle", "energy reduction vs field, M_1 (M_k)",
     "field_reduction_fuel_ml_per_s_pct"),
    ("Fig. 14", "generalisation", "min DR / comfort reduction vs field over k (M_k)", None),
    ("Fig. 14", "generalisation", "min energy reduction vs field over k (M_k)", None),
    ("Fig. 15", "generalisation", "DR at CAV 5 (M_k)", "dr_cav5"),
    ("Fig. 15", "generalisation", "energy at CAV 5 (M_k)", "energy_cav5_ml_s"),
    ("Fig. 15", "limits", "fuel decrease leader -> CAV 5 (M_k)", "fuel_decrease_cav5_pct"),
    ("Fig. 20", "penetration", "travel efficiency at 100 % (M_k)", None),
    ("Fig. 20", "penetration", "energy efficiency at 100 % (M_k)", None),
    ("Fig. 22", "orders", "CAV first vs HDV first, travel efficiency at 47 % (M_k)", None),
    ("Fig. 22", "orders", "CAV first vs HDV first, energy efficiency at 47 % (M_k)", None),
)


def _finite(x: object) -> float | None:
    """``x`` when it is a finite number, else None."""
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None


def reaches(value: float, paper: float, higher_is_better: bool) -> bool:
    return value >= paper if higher_is_better else value <= paper


def status(paper: float | None, project: float | None, limit: float | None = None,
           higher_is_better: bool = True, unit: str = "") -> str:
    """The status word of one headline (see the module doc)."""
    paper, project, limit = _finite(paper), _finite(project), _finite(limit)
    if project is None or paper is None:
        return NOT_MEASURED
    if reaches(project, paper, higher_is_better):
        return MET
    if limit is not None and not reaches(limit, paper, higher_is_better):
        return BEYOND
    gap = abs(project - paper)
    return f"missed by {gap:.3g} {'pp' if unit == '%' else unit}".rstrip()


def verdict_rows(results: Mapping[str, Mapping]) -> list[dict]:
    """One row per headline from the experiments' results (missing ones: not measured)."""
    limits = (results.get("limits") or {}).get("verdict_limits", {})
    rows = []
    for fig, exp, quantity, limit_key in HEADLINES:
        comp = next((c for c in (results.get(exp) or {}).get("comparisons", [])
                     if c.get("quantity") == quantity), None)
        lim = limits.get(limit_key) if limit_key else None
        paper = comp.get("paper") if comp else None
        project = comp.get("project") if comp else None
        hib = comp.get("higher_is_better", True) if comp else True
        unit = comp.get("unit", "") if comp else ""
        rows.append({
            "figure": fig, "headline": quantity.replace(" (M_k)", ""), "experiment": exp,
            "paper": paper, "project": project, "unit": unit,
            "limit": lim.get("value") if lim else None,
            "limit_label": lim.get("label", "") if lim else "not computed",
            "status": status(paper, project, lim.get("value") if lim else None,
                             True if hib is None else bool(hib), unit),
        })
    return rows
