"""Text outputs of the robustness suite: the console table and the report's Markdown."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from mixedplatoon.experiments.robustness.conditions import TITLE


# ------------------------------------------------------------------------------ text output
def _f(x: float | None, fmt: str = ".3f") -> str:
    return "-" if x is None else format(x, fmt)


def table_rows_text(result: Mapping) -> list[list[str]]:
    head = ["topology", "condition", "controller", "collided", "min gap m", "min TG s",
            "CAV<0.6s", "DR last", "DR mean", "fuel ml/s"]
    body = [head]
    for r in result["table"]:
        body.append([r["topology"], r["condition"], r["controller"],
                     f"{r['n_collided']}/{r['n_platoons']}", _f(r["min_gap_m"], ".2f"),
                     _f(r["min_time_gap_s"], ".2f"),
                     "-" if r["cav_share_below_0_6"] is None
                     else f"{100 * r['cav_share_below_0_6']:.1f}%",
                     _f(r["last_dampening_ratio"]), _f(r["dampening_ratio"]),
                     _f(r["fuel_ml_per_s"])])
    return body


def format_table(result: Mapping) -> str:
    """The whole table as aligned plain text (what the CLI prints)."""
    body = table_rows_text(result)
    widths = [max(len(row[i]) for row in body) for i in range(len(body[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip()
                     for row in body)


def summary_markdown(result: Mapping, full: bool = True) -> str:
    """Markdown for the report: notes, then per topology a pivot (controller x condition:
    collided/n and min time gap), and with ``full`` the long table."""
    lines = [f"## {result.get('title', TITLE)}", ""]
    for n in result.get("notes", []):
        lines.append(f"- {n}")
    lines.append("")
    for topo in result["topologies"]:
        rows = rows_of(result, topo)
        conds = list(dict.fromkeys(r["condition"] for r in rows))
        ctrls = list(dict.fromkeys(r["controller"] for r in rows))
        by = {(r["controller"], r["condition"]): r for r in rows}
        lines += [f"### Topology {topo}: collided/n, min time gap (s), DR last vehicle", "",
                  "| controller | " + " | ".join(conds) + " |",
                  "|---|" + "---|" * len(conds)]
        for c in ctrls:
            cells = []
            for k in conds:
                r = by.get((c, k))
                cells.append("" if r is None else
                             f"{r['n_collided']}/{r['n_platoons']} {_f(r['min_time_gap_s'], '.2f')}"
                             f" {_f(r['last_dampening_ratio'], '.2f')}")
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
        lines.append("")
    if full:
        body = table_rows_text(result)
        lines += ["### Full table", "", "| " + " | ".join(body[0]) + " |",
                  "|" + "---|" * len(body[0])]
        lines += ["| " + " | ".join(row) + " |" for row in body[1:]]
        lines.append("")
    figs = result.get("figures", [])
    if figs:
        lines += [f"![{Path(f).stem}]({f})" for f in figs] + [""]
    return "\n".join(lines)


def rows_of(result: Mapping, topology: str) -> list[dict]:
    """The table rows of one topology."""
    return [r for r in result["table"] if r["topology"] == topology]
