"""`mixedplatoon calibrate-idm`: fit one pooled IDM set on the training-split recorded followers;
`mixedplatoon calibrate fit|validate|sensitivity|idm`: every HDV model (docs/hdv_models.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal, cast

import click

from mixedplatoon import api
from mixedplatoon.commands.errors import Command, Group
from mixedplatoon.commands.options import (
    OUT_DIR,
    OUT_FILE,
    SEED,
    bounded_int,
    finite,
)


@click.command("calibrate-idm", cls=Command)
@click.option("--source", type=click.Choice(["A", "B", "all"]), default="A", show_default=True,
              help="Training pairs to fit on (set A, set B or both).")
@click.option("--seed", type=SEED, default=42, show_default=True)
@click.option("--maxiter", type=bounded_int("generations"), default=60, show_default=True,
              help="Differential-evolution generations (longer fit: 300).")
@click.option("--popsize", type=bounded_int("members"), default=10, show_default=True,
              help="DE population per parameter (longer fit: 20).")
@click.option("--tol", type=finite(0.0, 1.0, min_open=True), default=1e-6, show_default=True)
@click.option("--no-polish", is_flag=True, help="Skip the Powell refinement after DE.")
@click.option("--out", type=OUT_FILE, default=None,
              help="Where to write the JSON (default: idm_calibrated.json in the user's data "
                   "directory, $XDG_DATA_HOME/mixedplatoon or ~/.local/share/mixedplatoon; the "
                   "package's own resources are never written).")
@click.option("--dry-run", is_flag=True, help="Fit and print, do not write the JSON.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def command(source: str, seed: int, maxiter: int, popsize: int, tol: float, no_polish: bool,
            out: Path | None, dry_run: bool, as_json: bool) -> None:
    """Fit IDM (delta = 4) to the recorded followers of the training split (gap RMSE, seeded
    differential evolution), report train / held-out errors beside the named presets."""
    fit = api.calibrate_idm(cast(Literal["A", "B", "all"], source), seed=seed, maxiter=maxiter,
                            popsize=popsize, tol=tol, polish=not no_polish, out=out,
                            write=not dry_run)
    click.echo(json.dumps(fit.to_dict(), indent=1) if as_json else fit.summary())


# ------------------------------------------------------------------ `mixedplatoon calibrate`
# every registered HDV model (the registry's records, installed plugins included)
MODEL_CHOICES = api.hdv_models()


@click.group("calibrate", cls=Group)
def group() -> None:
    """HDV car-following models: fit on the training pairs, validate on the held-out split."""


@group.command("fit")
@click.option("--model", "models", multiple=True, type=click.Choice(MODEL_CHOICES),
              help="Model(s) to fit (default: all).")
@click.option("--generations", type=bounded_int("generations"), default=120, show_default=True)
@click.option("--members", type=bounded_int("members", min=2), default=24, show_default=True,
              help="DE population per fit (per driver for the population).")
@click.option("--seed", type=SEED, default=42, show_default=True)
@click.option("--no-drivers", is_flag=True, help="Skip the per-driver population fits.")
@click.option("--spectrum-weight", "spectrum_weight_m", type=finite(0.0, 1e6, unit="m"),
              default=0.0, show_default=True,
              help="Weight (m) of the acceleration-spectrum term of the objective "
                   "(calibration.fit; 0: gap RMSE only).")
@click.option("--out", "--out-dir", "out_dir", type=OUT_DIR, default=None,
              help="Where to write <model>.json (default: hdv/ in the user's data directory, "
                   "$XDG_DATA_HOME/mixedplatoon or ~/.local/share/mixedplatoon; the package's "
                   "own resources/hdv/ are never written).")
def fit_command(models: tuple[str, ...], generations: int, members: int, seed: int,
                no_drivers: bool, spectrum_weight_m: float, out_dir: Path | None) -> None:
    """Global and per-driver fits of each model on the training pairs (set A), the reaction
    time chosen by the training rule (docs/hdv_models.md); writes <model>.json to --out (default:
    the user's data directory)."""
    api.fit_hdv_models(models, generations=generations, members=members, seed=seed,
                       drivers=not no_drivers, spectrum_weight_m=spectrum_weight_m,
                       out_dir=out_dir, log=click.echo)


@group.command("screen")
@click.option("--model", "models", multiple=True, type=click.Choice(MODEL_CHOICES),
              help="Model(s) whose population to screen (default: all).")
@click.option("--dir", "in_dir", type=OUT_DIR, default=None,
              help="Folder of <model>.json, rewritten with the screen (default: hdv/ in the "
                   "user's data directory, which starts from the package's own fit when it "
                   "holds none).")
def screen_command(models: tuple[str, ...], in_dir: Path | None) -> None:
    """Redo the training-data safety screen of a fitted population (heterogeneous drivers;
    `calibrate fit` runs it too) and rewrite <model>.json with it."""
    api.screen_hdv_populations(models, in_dir, log=click.echo)


@group.command("validate")
@click.option("--hdv", "specs", multiple=True,
              help="model[:preset] rows (default: every model's calibrated set).")
@click.option("--out", "--out-dir", "out_dir", type=OUT_DIR, default=None,
              help="Write validation.json and dr_by_position.png here.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def validate_command(specs: tuple[str, ...], out_dir: Path | None, as_json: bool) -> None:
    """Held-out pairs and chains (set A, trimmed at load), one row per model: per-link
    DR, cumulative DR by chain position beside the field (chains per position), stop-and-go
    band power ratio, gap/speed RMSE, and 15-HDV platoons behind every held-out leader."""
    res = api.validate_hdv_models(specs, out_dir)
    click.echo(json.dumps(res.to_dict(), indent=1) if as_json else res.summary())
    if res.files:
        click.echo(f"wrote {' and '.join(map(str, res.files))}")


group.add_command(command, "idm")


@group.command("sensitivity")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True)
@click.option("--hdv", "specs", multiple=True,
              help="HDV spec(s) to compare (default: experiments.hdv_sensitivity.FULL_SPECS, "
                   "or QUICK_SPECS with --quick).")
@click.option("--quick", is_flag=True, help="The reduced set of reproduce --quick.")
@click.option("--workers", type=bounded_int("workers"), default=1, show_default=True)
def sensitivity_command(out_dir: str, specs: tuple[str, ...], quick: bool, workers: int) -> None:
    """Long-platoon, penetration and orders headline numbers (each at its --quick size) under
    each HDV model, reaction time and driver seed (docs/hdv_models.md)."""
    click.echo(api.hdv_sensitivity(out_dir, specs, quick=quick, workers=workers,
                                   log=click.echo).summary())
