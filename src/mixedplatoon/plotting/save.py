"""Saving a matplotlib figure as a PNG atomically."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from mixedplatoon.fileio import atomic_path  # noqa: E402


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int, tight: bool = True) -> Path:
    """Write ``fig`` to ``path`` as PNG atomically and close it. ``tight=False`` skips
    bbox_inches='tight', whose text measuring dominates the time of small figures."""
    with atomic_path(path) as tmp:
        if tight:
            fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
        else:
            fig.savefig(tmp, format="png", dpi=dpi)
    plt.close(fig)
    return Path(path)
