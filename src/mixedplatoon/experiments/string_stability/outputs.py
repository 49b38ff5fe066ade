"""Outputs of the sweeps: the summary table, the per-vehicle gains and the files."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from mixedplatoon.experiments.string_stability.sweep import (
    DEFAULT_TOLERANCE,
    SweepConfig,
    SweepResult,
)
from mixedplatoon.fileio import json_safe

if TYPE_CHECKING:  # pandas loads when a table is made
    import pandas as pd


# ----------------------------------------------------------------------------------- outputs
def _nanmax(a: npt.ArrayLike) -> float:
    """max ignoring NaN; NaN when nothing is left (then every '<=' verdict is False)."""
    a = np.asarray(a, dtype=float)
    return float(np.nanmax(a)) if np.isfinite(a).any() else float("nan")


def _argmax_f(a: npt.ArrayLike, freqs: np.ndarray) -> float:
    a = np.asarray(a, dtype=float)
    return float(freqs[int(np.nanargmax(a))]) if np.isfinite(a).any() else float("nan")


def summary_table(results: Sequence[SweepResult], tolerance: float = DEFAULT_TOLERANCE
                  ) -> pd.DataFrame:
    """pandas table, one row per controller and follower: max over frequency of the cumulative
    and link gains (with the frequency), and the verdicts."""
    import pandas as pd

    rows = []
    for r in results:
        gains, links = r.masked("gain"), r.masked("link")
        platoon_stable = bool(_nanmax(links) <= 1 + tolerance)
        for i in range(r.n_followers):
            g, lg = gains[:, i], links[:, i]
            row = {
                "controller": r.name,
                "vehicle": i + 1,
                "max_gain": _nanmax(g),
                "f_max_gain_hz": _argmax_f(g, r.frequencies_hz),
                "max_link_gain": _nanmax(lg),
                "f_max_link_hz": _argmax_f(lg, r.frequencies_hz),
                "link_stable": bool(_nanmax(lg) <= 1 + tolerance),
                "head_to_tail_stable": bool(_nanmax(g) <= 1 + tolerance),
                "platoon_string_stable": platoon_stable,
            }
            if r.analytic_link_gain is not None:
                row["analytic_max_link_gain"] = float(np.max(r.analytic_link_gain[:, i]))
                row["max_abs_error_vs_analytic"] = _nanmax(np.abs(lg - r.analytic_link_gain[:, i]))
            rows.append(row)
    return pd.DataFrame(rows)


def gains_frame(results: Sequence[SweepResult]) -> pd.DataFrame:
    """Long pandas table: controller, vehicle, frequency, amplitude, gains, phase lag."""
    import pandas as pd

    frames = []
    for r in results:
        f_count, n = r.gain.shape
        lag = np.rad2deg(np.angle(np.exp(1j * (r.phase[:, :-1] - r.phase[:, 1:]))))
        data = {
            "controller": r.name,
            "vehicle": np.tile(np.arange(1, n + 1), f_count),
            "frequency_hz": np.repeat(r.frequencies_hz, n),
            "accel_amplitude_mps2": r.amplitude[:, 1:].reshape(-1),
            "leader_accel_amplitude_mps2": np.repeat(r.amplitude[:, 0], n),
            "gain": r.gain.reshape(-1),
            "link_gain": r.link_gain.reshape(-1),
            "link_phase_lag_deg": lag.reshape(-1),
            "fit_residual": r.residual[:, 1:].reshape(-1),
            "reliable": r.reliable_link.reshape(-1),
        }
        for key, arr in (("analytic_link_gain", r.analytic_link_gain),
                         ("analytic_continuous_link_gain", r.analytic_continuous_link_gain)):
            data[key] = arr.reshape(-1) if arr is not None else np.nan
        frames.append(pd.DataFrame(data))
    return pd.concat(frames, ignore_index=True)


def write_outputs(results: Sequence[SweepResult], out_dir: str | Path, config: SweepConfig,
                  figures: bool = True) -> list[str]:
    """summary.csv, gains.csv, metrics.json (+ figures), each written atomically."""

    from mixedplatoon.fileio import atomic_write_text

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = summary_table(results, config.tolerance)
    atomic_write_text(out / "summary.csv", table.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(out / "gains.csv",
                      gains_frame(results).to_csv(index=False, float_format="%.6g"))
    payload = {
        "config": config.to_dict(),
        "definition": "string stable iff max over f and vehicles of |A_i/A_(i-1)| <= 1 + tol; "
                      "gain = |A_i/A_0| (vehicle 0 = platoon leader)",
        "controllers": [
            {
                "name": r.name,
                "kind": r.kind,
                "string_stable": bool(_nanmax(r.masked("link")) <= 1 + config.tolerance),
                "max_link_gain": json_safe(_nanmax(r.masked("link"))),
                "max_gain_last_vehicle": json_safe(_nanmax(r.masked("gain")[:, -1])),
                "collided": r.collided,
                "saturated": r.saturated,
                "min_speed_mps": r.min_speed_mps,
                "analytic_max_link_gain": (float(np.max(r.analytic_link_gain))
                                           if r.analytic_link_gain is not None else None),
                "analytic_sup_link_gain": r.analytic_peak[0] if r.analytic_peak else None,
                "analytic_sup_frequency_hz": r.analytic_peak[1] if r.analytic_peak else None,
                "notes": r.notes,
            }
            for r in results
        ],
        "vehicles": [json_safe(row) for row in table.to_dict(orient="records")],
    }
    atomic_write_text(out / "metrics.json", json.dumps(payload, indent=2, allow_nan=False))
    written = ["summary.csv", "gains.csv", "metrics.json"]
    if figures:
        from mixedplatoon.plotting.string_stability import plot_gains

        plot_gains(results, out / "string_stability.png", out / "string_stability_vehicles.png")
        written += ["string_stability.png", "string_stability_vehicles.png"]
    return written
