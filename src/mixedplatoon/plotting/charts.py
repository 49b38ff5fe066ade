"""Figures of the paper experiments (Figs. 9-22 style), matplotlib Agg, PNG written atomically.

All functions take plain arrays / dicts (no simulator objects) and return the PNG path.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from mixedplatoon.plotting.save import save_figure  # noqa: E402
from mixedplatoon.units import m_to_ft  # noqa: E402

PathLike = str | os.PathLike[str]

METRIC_LABELS = {
    "dampening_ratio": "cumulative dampening ratio",
    "control_efficiency_cost": "control-efficiency cost (ft$^2$)",
    "comfort_cost": "comfort cost (ft$^2$/s$^4$)",
    "running_cost": "running cost",
    "fuel_ml_per_s": "energy (ml/s)",
    "mean_speed_mps": "mean speed (m/s)",
    "min_speed_mps": "min speed (m/s)",
}


def _finish_axes(fig: Figure, ax: Axes, xlabel: str, ylabel: str, title: str, path: PathLike,
                 dpi: int) -> Path:
    """Labels, grid, legend and title of a one-panel line chart, then the PNG."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title)
    return save_figure(fig, path, dpi)


def plot_kinematics(time_s: np.ndarray, series: Mapping[str, Mapping[str, np.ndarray]],
                    path: str | os.PathLike, title: str = "", dpi: int = 110) -> Path:
    """Position / speed / acceleration over time (Fig. 10 / 11): series label -> dict with
    'position_m', 'speed_mps', 'accel_mps2' (1-D over time_s). Shown in ft as in the paper."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True, constrained_layout=True)
    for label, s in series.items():  # plotting: one line per series
        n = min(len(time_s), len(s["speed_mps"]))
        lw = 1.8 if label.lower().startswith("leader") else 1.1
        axes[0].plot(time_s[:n], m_to_ft(np.asarray(s["position_m"][:n])), lw=lw, label=label)
        axes[1].plot(time_s[:n], m_to_ft(np.asarray(s["speed_mps"][:n])), lw=lw)
        axes[2].plot(time_s[: n - 1], m_to_ft(np.asarray(s["accel_mps2"][: n - 1])), lw=lw)
    for ax, lab in zip(axes, ("position (ft)", "speed (ft/s)", "acceleration (ft/s$^2$)"),
                       strict=True):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[2].set_xlabel("time (s)")
    axes[0].legend(fontsize=7, ncol=3)
    fig.suptitle(title)
    return save_figure(fig, path, dpi)


def plot_panels(time_s: np.ndarray, panels: Mapping[str, np.ndarray], path: PathLike, ylabel: str,
                title: str = "", labels: Sequence[str] | None = None, dpi: int = 110) -> Path:
    """One panel per entry (e.g. controller), each a (V, T) array drawn as lines per vehicle."""
    n = max(len(panels), 1)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.3 * n + 0.6), sharex=True, squeeze=False,
                             constrained_layout=True)
    for ax, (name, arr) in zip(axes[:, 0], panels.items(), strict=False):
        arr = np.atleast_2d(arr)
        for i, row in enumerate(arr):
            m = min(len(time_s), len(row))
            ax.plot(time_s[:m], row[:m], lw=1.0,
                    label=(labels[i] if labels and i < len(labels) else f"veh {i + 1}"))
        ax.set_title(name, fontsize=9)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=6)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title)
    return save_figure(fig, path, dpi)


def plot_per_vehicle(rows: Mapping[str, Mapping[str, Sequence[float]]], keys: Sequence[str],
                     path: PathLike, title: str = "", dpi: int = 110) -> Path:
    """Per-vehicle index curves (Fig. 13 / 15 / 17 / 21): rows label -> per_vehicle dict."""
    fig, axes = plt.subplots(1, len(keys), figsize=(3.6 * len(keys), 3.4), squeeze=False,
                             constrained_layout=True)
    for ax, key in zip(axes[0], keys, strict=True):
        for label, per in rows.items():
            y = np.array([np.nan if v is None else v for v in per.get(key, [])], dtype=float)
            if y.size:
                ax.plot(np.arange(y.size), y, marker="o", ms=3, lw=1.2, label=label)
        ax.set_xlabel("vehicle (0 = leader)")
        ax.set_title(METRIC_LABELS.get(key, key), fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title)
    return save_figure(fig, path, dpi)


def plot_grouped_bars(groups: Mapping[str, Mapping[str, float | None]], path: PathLike, ylabel: str,
                      title: str = "", paper: Mapping[str, float] | None = None,
                      dpi: int = 110) -> Path:
    """Grouped bars (Fig. 14 / 22): groups x-label -> {series label: value}; optional paper
    values drawn as black ticks per group."""
    xs = list(groups)
    series = sorted({s for g in groups.values() for s in g}, key=lambda s: list(
        dict.fromkeys(k for g in groups.values() for k in g)).index(s))
    series = [s for s in series if any(groups[x].get(s) is not None for x in xs)]
    width = 0.8 / max(len(series), 1)
    fig, ax = plt.subplots(figsize=(min(14, max(6, 1.3 * len(xs) * max(1, len(series) / 3))),
                                    4), constrained_layout=True)
    for j, s in enumerate(series):
        vals = [groups[x].get(s) for x in xs]
        y = np.array([np.nan if v is None else v for v in vals], dtype=float)
        ax.bar(np.arange(len(xs)) + (j - (len(series) - 1) / 2) * width, y, width, label=s)
    if paper:
        for i, x in enumerate(xs):
            if x in paper and paper[x] is not None:
                ax.hlines(paper[x], i - 0.45, i + 0.45, colors="black", lw=2,
                          label="paper" if i == 0 else "_nolegend_")
    ax.set_xticks(np.arange(len(xs)), xs, fontsize=8, rotation=15)
    ax.axhline(0, color="grey", lw=0.6)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(title)
    return save_figure(fig, path, dpi)


def plot_ci(x: Sequence[float], series: Mapping[str, Sequence[Mapping]], path: PathLike,
            xlabel: str, ylabel: str, title: str = "", paper: Mapping[float, float] | None = None,
            dpi: int = 110) -> Path:
    """Means with 95 % confidence intervals over x (Fig. 20): series label -> list of
    {'mean', 'lo', 'hi'} aligned with x."""
    fig, ax = plt.subplots(figsize=(6.5, 4), constrained_layout=True)
    xs = np.asarray(x, dtype=float)
    for label, pts in series.items():
        m = np.array([np.nan if p["mean"] is None else p["mean"] for p in pts], dtype=float)
        lo = np.array([np.nan if p.get("lo") is None else p["lo"] for p in pts], dtype=float)
        hi = np.array([np.nan if p.get("hi") is None else p["hi"] for p in pts], dtype=float)
        (line,) = ax.plot(xs, m, marker="o", label=label)
        ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2)
    if paper:
        ax.plot(list(paper), list(paper.values()), "k*", ms=10, label="paper")
    ax.axhline(0, color="grey", lw=0.6)
    return _finish_axes(fig, ax, xlabel, ylabel, title, path, dpi)


def plot_curves(curves: Mapping[str, tuple[np.ndarray, np.ndarray]], path: PathLike, xlabel: str,
                ylabel: str, title: str = "", raw: Mapping[str, np.ndarray] | None = None,
                dpi: int = 110) -> Path:
    """Line curves label -> (x, y), optional faint raw series (training curves, Fig. 9)."""
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for label, (x, y) in curves.items():
        (line,) = ax.plot(x, y, lw=1.8, label=label)
        if raw and label in raw:
            ax.plot(x, raw[label], lw=0.5, alpha=0.25, color=line.get_color())
    return _finish_axes(fig, ax, xlabel, ylabel, title, path, dpi)
