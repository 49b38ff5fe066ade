"""Sensitivity of the headline mixed-platoon numbers to the HDV model: the long-platoon,
penetration and orders experiments rerun under each HDV model (and reaction time), their
comparison lines side by side. Held-out leaders, as in the experiments; nothing is tuned."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

EXPERIMENTS = ("long_platoon", "penetration", "orders")
DEFAULT_SPECS = ("idm:calibrated", "gipps:calibrated", "gipps:tau=0.9", "gipps:tau=1.5",
                 "hdm:calibrated", "fvd:calibrated")


def run(out_dir: str | Path, specs: Sequence[str] = DEFAULT_SPECS,
        experiments: Sequence[str] = EXPERIMENTS, quick: bool = True,
        log: Callable[[str], object] | None = None) -> dict:
    from mixedplatoon.experiments import catalog
    from mixedplatoon.fileio import atomic_write_json
    from mixedplatoon.physics.hdv.registry import hdv_spec

    out = Path(out_dir)
    rows = []
    for spec in specs:
        spec = hdv_spec(spec)
        for name in experiments:
            folder = out / spec.replace(":", "_").replace("=", "") / name
            result = catalog.run(name, folder, quick=quick, hdv=spec)
            for c in result.get("comparisons", []):
                rows.append({"hdv": spec, "experiment": name, "quantity": c["quantity"],
                             "project": c.get("project"), "paper": c.get("paper"),
                             "unit": c.get("unit")})
            if log:
                log(f"{spec} {name}: {result.get('wall_s')} s")
    data = {"quick": quick, "specs": list(specs), "experiments": list(experiments),
            "rows": rows}
    atomic_write_json(out / "sensitivity.json", data)
    return data


def table_lines(data: dict) -> list[str]:
    specs = [s for s in dict.fromkeys(r["hdv"] for r in data["rows"])]
    quantities = list(dict.fromkeys((r["experiment"], r["quantity"]) for r in data["rows"]))
    val = {(r["hdv"], r["experiment"], r["quantity"]): r["project"] for r in data["rows"]}
    lines = ["| experiment | quantity | " + " | ".join(specs) + " |",
             "|---|---|" + "---|" * len(specs)]
    for exp, q in quantities:
        cells = []
        for s in specs:
            v = val.get((s, exp, q))
            cells.append("-" if v is None else f"{v:.2f}" if isinstance(v, float) else str(v))
        lines.append(f"| {exp} | {q} | " + " | ".join(cells) + " |")
    return lines
