"""The one-page HTML report: a verdict table first (report.verdict: each headline result of the
paper, the project's number, the physical limit, a status), then every experiment's section
with the paper's numbers beside the project's, an explanation of each difference generated
from the numbers, figures embedded as base64 PNG (the file is self-contained), a compute-cost
section and a figure list."""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mixedplatoon.fileio import atomic_write_text

# Known causes of differences, one fixed sentence per experiment (docs/spec.md §9, §6).
KNOWN_CAUSES = {
    "training_curves": "Episode rewards depend on the reward variant and the episode length of "
                       "each preset, so their scale differs from the paper's.",
    "two_vehicle": "The data are two smoothed reconstructions of the same NGSIM period, not the "
                   "paper's filtered set; simulated followers start in equilibrium while the "
                   "recorded follower starts as recorded; and the project's HDV/field baseline "
                   "is the recorded human, whose smoothing lowers its accelerations.",
    "six_vehicle": "The held-out data give very few six-vehicle chains (the paper had 191), so "
                   "one chain stands for the figure; the modules' reward variant (docs/spec.md §6) "
                   "changes the trade-off between spacing and dampening.",
    "strategies": "Strategy comparisons use held-out leaders of the project's split and the "
                  "project's trained modules; classical controllers ignore the strategy.",
    "generalisation": "The paper validated on 260/224/191 field platoons; the project's held-out "
                      "split has far fewer chains (see the data counts), so the field "
                      "reductions rest on few platoons.",
    "long_platoon": "The HDV platoon uses the default HDV model, Gipps (1981) with a 1.3 s "
                    "reaction time, chosen because it passes oscillations on like the recorded "
                    "drivers (docs/hdv_models.md); the calibrated IDM, which damps them, is a "
                    "named alternative (--hdv-model idm), and the sensitivity section compares.",
    "penetration": "Improvements are against the all-HDV platoon of the default HDV model "
                   "(Gipps, 1.3 s reaction time); the held-out split has few leaders of "
                   ">= 50 s, so the intervals are wide.",
    "orders": "Same HDV model as the penetration sweep; with few held-out leaders of >= 50 s "
              "the confidence intervals are wide.",
}


def _fmt(x: Any, unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, int):
        return f"{x}{unit}"
    return f"{x:.4g}{unit}" if abs(x) < 1000 else f"{x:.0f}{unit}"


def explain(comp: Mapping) -> str:
    """One generated sentence for a paper-vs-project line."""
    q, p, v, unit = comp["quantity"], comp.get("paper"), comp.get("project"), comp.get("unit", "")
    u = "" if unit in ("", None) else (" " + unit if unit != "%" else " %")
    if v is None:
        return f"{q}: the project has no value (the controller it needs did not run)."
    if p is None:
        base = f"{q}: the project measures {_fmt(v)}{u}; the paper gives no number."
        return base + (f" ({comp['note']})" if comp.get("note") else "")
    diff = v - p
    better = (diff > 0) == bool(comp.get("higher_is_better", True))
    if abs(diff) < 1e-12:
        return f"{q}: the project matches the paper ({_fmt(v)}{u})."
    rel = f", {abs(diff) / abs(p) * 100:.0f} % of the paper's value" if p else ""
    if unit == "%":
        gap = f"{abs(diff):.2f} percentage points"
    else:
        gap = f"{abs(diff):.3g}{u}"
    word = "higher" if diff > 0 else "lower"
    text = f"{q}: the project's {_fmt(v)}{u} is {word} than the paper's {_fmt(p)}{u} by {gap}{rel}"
    if comp.get("higher_is_better") is None:
        return text + " (a property of the data, not of a controller)."
    return text + f", i.e. {'better than' if better else 'worse than'} the paper."


def _img(path: Path, alt: str, fig_id: str = "") -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    ident = f' id="{html.escape(fig_id)}"' if fig_id else ""
    return (f'<figure{ident}><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"/>'
            f"<figcaption>{html.escape(alt)}</figcaption></figure>")


def figure_id(name: str, fig: str) -> str:
    """The anchor of one figure of a section (the figure list links to it)."""
    return f"fig-{name}-{Path(fig).stem}"


# Module pages and the frontier figure of the limits experiment they show (k CAVs).
FRONTIER_ON_PAGES = {"two_vehicle": 1, "six_vehicle": 5, "generalisation": 5}


def _table(rows: Sequence[Mapping], columns: Sequence[str]) -> str:
    if not rows:
        return "<p><em>no rows</em></p>"
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = []
    for r in rows:
        cells = []
        for c in columns:
            v = r.get(c)
            if isinstance(v, Mapping) and "mean" in v:
                lo, hi = v.get("lo"), v.get("hi")
                v = _fmt(v["mean"]) + (f" [{_fmt(lo)}, {_fmt(hi)}]" if lo is not None else "")
            elif isinstance(v, (list, tuple)):
                v = " ".join(map(str, v[:3])) + (" ..." if len(v) > 3 else "")
            else:
                v = _fmt(v) if isinstance(v, (int, float)) or v is None else str(v)
            cells.append(f"<td>{html.escape(v)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


TABLE_COLUMNS = {
    "training_curves": ("controller", "k", "energy_weight", "episodes",
                        "final_moving_average_per_cav", "max_moving_average_per_cav", "preset",
                        "reward_variant"),
    "penetration": ("controller", "penetration", "travel_efficiency_pct",
                    "energy_efficiency_pct", "last_dampening_ratio", "share_string_stable",
                    "n_runs", "n_collided"),
    "orders": ("controller", "penetration", "order", "travel_efficiency_pct",
               "energy_efficiency_pct", "n_collided", "topologies"),
}
DEFAULT_COLUMNS = ("controller", "n_platoons", "n_collided", "dampening_ratio",
                   "last_dampening_ratio", "control_efficiency_cost", "comfort_cost",
                   "running_cost", "fuel_ml_per_s", "mean_speed_mps", "min_time_gap_s")
EXTRA_COLUMNS = {
    "two_vehicle": ("reduction_vs_field_dampening_ratio_pct",
                    "reduction_vs_field_comfort_cost_pct", "reduction_vs_field_fuel_ml_per_s_pct"),
    "six_vehicle": ("reduction_vs_reference_dampening_ratio_pct",
                    "reduction_vs_reference_fuel_ml_per_s_pct"),
    "generalisation": ("k",),
    "long_platoon": ("travel_efficiency_pct", "energy_efficiency_pct"),
}


def section_html(name: str, result: Mapping, exp_dir: Path,
                 extra_figures: Sequence[tuple[Path, str]] = ()) -> str:
    title = result.get("title", name)
    parts = [f'<section id="{name}"><h2>{html.escape(title)}</h2>']
    if result.get("error"):
        parts.append(f'<p class="error">This experiment failed: {html.escape(result["error"])}'
                     "</p></section>")
        return "".join(parts)
    comps = result.get("comparisons", [])
    if comps:
        parts.append("<h3>Paper vs project</h3>")
        parts.append(_table([{"quantity": c["quantity"], "paper": c.get("paper"),
                              "project": c.get("project"), "unit": c.get("unit", "")}
                             for c in comps], ("quantity", "paper", "project", "unit")))
        parts.append("<ul class='explain'>" + "".join(
            f"<li>{html.escape(explain(c))}</li>" for c in comps) + "</ul>")
    if name in KNOWN_CAUSES:
        parts.append(f"<p class='causes'>Known causes of differences: "
                     f"{html.escape(KNOWN_CAUSES[name])}</p>")
    beats = result.get("classical_beats_rl", [])
    skipped = result.get("skipped", {})
    rl_missing = [k for k in ("rl", "rl0") if k in skipped]
    if rl_missing:
        parts.append("<p class='rl'><strong>RL modules:</strong> "
                     + html.escape("; ".join(skipped[k] for k in rl_missing))
                     + ". Classical controllers are shown without the RL comparison.</p>")
    if beats:
        parts.append("<p class='rl'><strong>Where a classical controller beats the RL "
                     "modules:</strong></p><ul>" + "".join(
                         f"<li>{html.escape(b)}</li>" for b in beats[:30]) + "</ul>"
                     + (f"<p>... and {len(beats) - 30} more (metrics.json).</p>"
                        if len(beats) > 30 else ""))
    elif not rl_missing and name not in ("training_curves", "hdv_validation", "hdv_sensitivity"):
        parts.append("<p class='rl'>No classical controller beats the RL modules on the "
                     "indexes checked here.</p>")
    cols = result.get("table_columns") or TABLE_COLUMNS.get(
        name, DEFAULT_COLUMNS + EXTRA_COLUMNS.get(name, ()))
    parts.append("<h3>Table</h3>" + _table(result.get("table", []), cols))
    notes = result.get("notes", [])
    if notes:
        parts.append("<h3>Notes</h3><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes)
                     + "</ul>")
    for fig in result.get("figures", []):
        p = exp_dir / fig
        if p.is_file():
            parts.append(_img(p, f"{name}: {Path(fig).stem}", figure_id(name, fig)))
    for p, alt in extra_figures:
        if p.is_file():
            parts.append(_img(p, alt))
    parts.append(f"<p class='meta'>wall time {result.get('wall_s', 'n/a')} s, engine "
                 f"{html.escape(str(result.get('engine', '')))}, quick {result.get('quick')}</p>")
    parts.append("</section>")
    return "".join(parts)


CSS = """body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em;color:#222}
table{border-collapse:collapse;font-size:12px;margin:0.5em 0}td,th{border:1px solid #ccc;
padding:2px 6px}th{background:#eee}img{max-width:100%}figure{margin:0.5em 0}
.error{color:#a00}.rl{background:#fff6e0;padding:4px}.causes{color:#555;font-style:italic}
figcaption{font-size:11px;color:#666}.verdict td{font-size:13px}.verdict .met{background:#e6f4e6}
.verdict .missed{background:#fdecea}.verdict .beyond{background:#eef0f8}"""


def verdict_html(results: Mapping[str, Mapping]) -> str:
    """The summary table that opens the page (report.verdict)."""
    from mixedplatoon.report.verdict import verdict_rows

    rows = verdict_rows(results)
    head = "".join(f"<th>{c}</th>" for c in ("figure", "headline result", "paper", "project",
                                              "physical limit on this data", "status"))
    body = []
    for r in rows:
        u = r["unit"] if r["unit"] not in ("", None) else ""
        u = (" %" if u == "%" else f" {u}") if u else ""
        limit = (f"{_fmt(r['limit'])}{u} ({r['limit_label']})" if r["limit"] is not None
                 else r["limit_label"])
        cls = "met" if r["status"] == "met" else ("beyond" if r["status"].startswith("beyond")
                                                   else "missed")
        link = f'<a href="#{r["experiment"]}">{html.escape(r["headline"])}</a>'
        body.append(f"<tr class='{cls}'><td>{r['figure']}</td><td>{link}</td>"
                    f"<td>{html.escape(_fmt(r['paper']) + u)}</td>"
                    f"<td>{html.escape(_fmt(r['project']) + u)}</td>"
                    f"<td>{html.escape(limit)}</td><td><strong>{html.escape(r['status'])}"
                    "</strong></td></tr>")
    n_met = sum(r["status"] == "met" for r in rows)
    n_beyond = sum(r["status"] == "beyond the limit on this data" for r in rows)
    return ('<section id="verdict"><h2>Verdict: does the project reproduce the paper?</h2>'
            f"<p>{n_met} of {len(rows)} headline results met; {n_beyond} lie beyond the "
            "physical limit computed on this data (experiment limits: the full-preview QP, "
            "which knows every future leader state, and the fuel floor of a follower cruising "
            "at the leader's mean speed).</p>"
            f"<table class='verdict'><thead><tr>{head}</tr></thead><tbody>{''.join(body)}"
            "</tbody></table></section>")


def figure_list_html(results: Mapping[str, Mapping], out_dir: Path) -> str:
    items = []
    for name, r in results.items():
        for fig in r.get("figures", []):
            if (out_dir / name / fig).is_file():
                items.append(f'<li><a href="#{figure_id(name, fig)}">'
                             f"{html.escape(r.get('title', name))}: "
                             f"{html.escape(Path(fig).stem)}</a></li>")
    return ('<section id="figures"><h2>Figure list</h2><ol>' + "".join(items)
            + "</ol></section>")


def _frontier_figures(name: str, results: Mapping[str, Mapping], out: Path
                      ) -> tuple[tuple[Path, str], ...]:
    k = FRONTIER_ON_PAGES.get(name)
    lim = results.get("limits") or {}
    fig = f"figures/frontier_k{k}.png"
    if k is None or fig not in lim.get("figures", []):
        return ()
    return ((out / "limits" / fig, f"{name}: frontier of DR against running cost for k = {k} "
             "(experiment limits; preview QP = the limit)"),)


def render(results: Mapping[str, Mapping], out_dir: str | os.PathLike[str], meta: Mapping) -> str:
    out = Path(out_dir)
    toc = "".join(f'<li><a href="#{n}">{html.escape(r.get("title", n))}</a></li>'
                  for n, r in results.items())
    body = [f"<h1>mixedplatoon: reproduction of Shi et al. (paper Sec. 4)</h1>"
            f"<p>{html.escape(meta.get('summary', ''))}</p>", verdict_html(results),
            f'<ul>{toc}<li><a href="#data">Data counts</a></li>'
            '<li><a href="#compute">Compute cost</a></li>'
            '<li><a href="#figures">Figure list</a></li></ul>']
    for name, r in results.items():
        body.append(section_html(name, r, out / name, _frontier_figures(name, results, out)))
    data = meta.get("data_counts", [])
    body.append('<section id="data"><h2>Data counts</h2>'
                + _table(data, ("quantity", "paper", "project")) + "</section>")
    comp = meta.get("compute", {})
    body.append('<section id="compute"><h2>Compute cost</h2>'
                + _table(comp.get("experiments", []), ("experiment", "wall_s", "status"))
                + f"<p>{html.escape(comp.get('latency_source', ''))}</p>"
                + _table(comp.get("latency", []), ("controller", "k", "median_us", "p99_us",
                                                   "calls"))
                + f"<p>total wall time {comp.get('total_wall_s', 'n/a')} s on "
                  f"{html.escape(str(comp.get('machine', '')))}</p></section>")
    body.append(figure_list_html(results, out))
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>mixedplatoon report"
            f"</title><style>{CSS}</style></head><body>{''.join(body)}</body></html>")


def write(out_dir: str | os.PathLike[str], results: Mapping[str, Mapping], meta: Mapping) -> Path:
    path = Path(out_dir) / "report.html"
    atomic_write_text(path, render(results, out_dir, meta))
    path.chmod(0o644)  # a page to share (the atomic temp file is created 0600)
    return path
