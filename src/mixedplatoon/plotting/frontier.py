"""The frontier figure: DR at the last CAV against running cost, every controller a point, the
preview QP's curve as the limit, the train-selected linear front beside it (experiment limits).

Takes plain data: ``{"points": [(running_cost, dr, label)], "curves": {label: [(x, y,
weight | None)]}}``; a preview weight is drawn as a multiple of the comfort weight M.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mixedplatoon.plotting.save import save_figure  # noqa: E402

CURVE_STYLE = {"preview": dict(color="black", lw=2.0, marker="o", ms=4),
               "last CAV": dict(color="dimgray", lw=1.4, ls="--", marker="s", ms=3),
               "linear": dict(color="tab:blue", lw=1.2, ls=":", marker=".", ms=5)}


def _style(label: str) -> dict:
    if "last CAV" in label:
        return CURVE_STYLE["last CAV"]
    if label.startswith("preview"):
        return CURVE_STYLE["preview"]
    return CURVE_STYLE["linear"]


def plot_frontier(series: Mapping, path: str | os.PathLike, title: str = "", dpi: int = 110
                  ) -> Path:
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    for label, pts in series.get("curves", {}).items():
        xs = [p[0] for p in pts]
        ys = [p[1] for p in pts]
        ax.plot(xs, ys, label=label, **_style(label))
        if label.startswith("preview"):
            for x, y, w in pts:
                if w is not None:
                    ax.annotate(f"{w:g}M", (x, y), fontsize=6, xytext=(3, 3),
                                textcoords="offset points", color="gray")
    markers = "v^<>DPX*hp8"
    for i, (x, y, label) in enumerate(series.get("points", [])):
        ax.scatter([x], [y], marker=markers[i % len(markers)], s=45, zorder=3, label=label)
    ax.set_xscale("log")  # controllers on another spacing policy (acc, cacc, IDM) cost 10-100x
    ax.set_xlabel("running cost (control efficiency + comfort, ft units), mean over CAVs, "
                  "log scale")
    ax.set_ylabel("dampening ratio at the last CAV")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(title, fontsize=10)
    return save_figure(fig, path, dpi)
