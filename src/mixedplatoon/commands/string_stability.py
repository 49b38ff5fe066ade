"""`mixedplatoon string-stability`: frequency sweeps of pure platoons, one batched rollout per
controller; writes DIR/summary.csv, gains.csv, metrics.json and two figures (atomically) and
prints the summary table. See docs/string_stability.md.
"""

from __future__ import annotations

from pathlib import Path

import click

DEFAULT = "ctg,ctg-ff,acc,idm,idm:treiber2000"


def format_summary(table) -> str:
    """The summary table for the terminal."""
    cols = ["controller", "vehicle", "max_gain", "f_max_gain_hz", "max_link_gain",
            "f_max_link_hz", "link_stable"]
    if "analytic_max_link_gain" in table:
        cols.append("analytic_max_link_gain")
    return table[cols].to_string(
        index=False,
        na_rep="-",
        formatters={
            "max_gain": "{:.4f}".format,
            "max_link_gain": "{:.4f}".format,
            "f_max_gain_hz": "{:.4f}".format,
            "f_max_link_hz": "{:.4f}".format,
            "analytic_max_link_gain": "{:.4f}".format,
        },
    )


@click.command("string-stability")
@click.option("--controllers", default=DEFAULT, show_default=True,
              help="Comma-separated: CAV controller names of the registry, 'idm' (calibrated "
                   "preset, falls back to seta-lane2-quickfit with a note) or 'idm:<preset>'.")
@click.option("--followers", default=5, show_default=True, type=click.IntRange(min=1),
              help="Followers of each pure platoon.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output directory (created).")
@click.option("--speed", "speed_mps", default=10.0, show_default=True,
              type=click.FloatRange(min=0.0, min_open=True), help="Equilibrium speed (m/s).")
@click.option("--f-min", "f_min", default=0.01, show_default=True,
              type=click.FloatRange(min=0.0, min_open=True), help="Lowest frequency (Hz).")
@click.option("--f-max", "f_max", default=1.0, show_default=True,
              type=click.FloatRange(min=0.0, min_open=True), help="Highest frequency (Hz).")
@click.option("--n-freq", "n_freq", default=25, show_default=True, type=click.IntRange(min=1),
              help="Log-spaced frequencies (one platoon each).")
@click.option("--amplitude", "speed_amp", default=0.1, show_default=True,
              type=click.FloatRange(min=0.0, min_open=True),
              help="Leader speed amplitude cap (m/s).")
@click.option("--accel-amplitude", "accel_amp", default=0.05, show_default=True,
              type=click.FloatRange(min=0.0, min_open=True),
              help="Leader acceleration amplitude cap (m/s^2): speed amplitude = "
                   "min(--amplitude, this / (2 pi f)).")
@click.option("--warmup", "warmup_s", default=150.0, show_default=True,
              type=click.FloatRange(min=0.0), help="Seconds discarded before the fit.")
@click.option("--tolerance", default=1e-3, show_default=True, type=click.FloatRange(min=0.0),
              help="String stable iff every link gain <= 1 + tolerance.")
@click.option("--with-safety", is_flag=True,
              help="Also sweep each CAV controller wrapped in the SafetyFilter (safe-<name>).")
@click.option("--no-figures", is_flag=True, help="Skip the PNG figures.")
def command(controllers, followers, out_dir, speed_mps, f_min, f_max, n_freq, speed_amp,
            accel_amp, warmup_s, tolerance, with_safety, no_figures):
    """Frequency-domain string stability of pure CAV / HDV platoons (sinusoidal leader sweep)."""
    from mixedplatoon.controllers.registry import UnknownControllerError
    from mixedplatoon.experiments.string_stability import (
        SweepConfig,
        frequency_sweep,
        resolve_spec,
        summary_table,
        write_outputs,
    )

    names = [c.strip() for c in controllers.split(",") if c.strip()]
    if not names:
        raise click.BadParameter("give at least one controller", param_hint="--controllers")
    try:
        config = SweepConfig(f_min_hz=f_min, f_max_hz=f_max, n_frequencies=n_freq,
                             n_followers=followers, speed_mps=speed_mps,
                             speed_amplitude_mps=speed_amp, accel_amplitude_mps2=accel_amp,
                             warmup_s=warmup_s, ramp_s=min(60.0, warmup_s),
                             tolerance=tolerance)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    specs: dict[str, object] = {}
    for name in names:
        try:
            kind, ctrl, _ = resolve_spec(name)
        except (UnknownControllerError, ValueError, FileNotFoundError) as exc:
            raise click.BadParameter(f"{name!r}: {exc}", param_hint="--controllers") from exc
        specs[name] = name
        if with_safety and kind == "cav":
            from mixedplatoon.controllers.safety import SafetyFilter

            specs[f"safe-{name}"] = SafetyFilter(ctrl)
    results = []
    for label, spec in specs.items():
        try:
            results.append(frequency_sweep(spec, config, name=label))
        except ValueError as exc:  # e.g. no IDM equilibrium at --speed
            raise click.ClickException(f"{label}: {exc}") from exc
    written = write_outputs(results, out_dir, config, figures=not no_figures)
    click.echo(f"{len(config.frequencies_hz)} frequencies {f_min:g}-{f_max:g} Hz, "
               f"{followers} followers at {speed_mps:g} m/s, one batched rollout per controller "
               f"({config.n_steps} steps)")
    for r in results:
        for note in r.notes:
            click.echo(f"note ({r.name}): {note}", err=True)
    table = summary_table(results, tolerance)
    click.echo(format_summary(table))
    for name, worst in table.groupby("controller", sort=False)["max_link_gain"].max().items():
        verdict = "string stable" if worst <= 1 + tolerance else "NOT string stable"
        click.echo(f"{name}: {verdict} (max link gain {worst:.4f}, tolerance {tolerance:g})")
    click.echo(f"wrote {', '.join(written)} to {out_dir}")
