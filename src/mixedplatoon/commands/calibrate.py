"""`mixedplatoon calibrate-idm`: fit one pooled IDM set on the training-split recorded followers."""

from __future__ import annotations

import json

import click

from mixedplatoon.commands.errors import Command
from mixedplatoon.commands.options import OUT_FILE


@click.command("calibrate-idm", cls=Command)
@click.option("--source", type=click.Choice(["A", "B", "all"]), default="A", show_default=True,
              help="Training pairs to fit on (set A, set B or both).")
@click.option("--seed", type=int, default=42, show_default=True)
@click.option("--maxiter", type=int, default=60, show_default=True,
              help="Differential-evolution generations (longer fit: 300).")
@click.option("--popsize", type=int, default=10, show_default=True,
              help="DE population per parameter (longer fit: 20).")
@click.option("--tol", type=float, default=1e-6, show_default=True)
@click.option("--no-polish", is_flag=True, help="Skip the Powell refinement after DE.")
@click.option("--out", type=OUT_FILE, default=None,
              help="Where to write the JSON (default: the package's resources/"
                   "idm_calibrated.json, read by idm_preset('calibrated')).")
@click.option("--dry-run", is_flag=True, help="Fit and print, do not write the JSON.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def command(source, seed, maxiter, popsize, tol, no_polish, out, dry_run, as_json):
    """Fit IDM (delta = 4) to the recorded followers of the training split (gap RMSE, seeded
    differential evolution), report train / held-out errors beside the named presets."""
    from mixedplatoon.calibration import calibrate, evaluate, result_json, write_calibrated
    from mixedplatoon.data.shipped import shipped_platoons
    from mixedplatoon.physics.idm import idm_preset

    train = shipped_platoons("train", source)
    held = shipped_platoons("heldout", source)
    res = calibrate(train, seed=seed, maxiter=maxiter, popsize=popsize, tol=tol,
                    polish=not no_polish)
    held_rmse = evaluate(held, res.params)
    compare = {}
    for name in ("treiber2000", "seta-lane2-quickfit"):
        p = idm_preset(name)
        compare[name] = {"train_rmse_m": evaluate(train, p), "heldout_rmse_m": evaluate(held, p)}
    data = result_json(res, held_rmse, {
        "source": source, "n_heldout_pairs": len(held),
        "split": "resources/split.json (train for the fit, heldout only for the report)",
        "presets_compared": compare,
    })
    path = None if dry_run else write_calibrated(data, out)
    if as_json:
        click.echo(json.dumps(data, indent=1))
        return
    p = data["params"]
    click.echo(f"IDM pooled fit on {res.n_pairs} training pairs (source {source}), "
               f"seed {seed}, {res.seconds:.1f} s, {data['optimizer']['evaluations']} "
               f"objective evaluations")
    click.echo("  v0 {desired_speed_mps:.2f} m/s  T {time_gap_s:.3f} s  s0 {min_gap_m:.3f} m  "
               "a {max_accel_mps2:.3f} m/s^2  b {comfort_decel_mps2:.3f} m/s^2  "
               "delta {delta:g}".format(**p))
    click.echo(f"{'parameter set':<22}{'train RMSE (m)':>16}{'held-out RMSE (m)':>20}")
    click.echo(f"{'calibrated (this fit)':<22}{res.train_rmse_m:>16.3f}{held_rmse:>20.3f}")
    for name, c in compare.items():
        click.echo(f"{name:<22}{c['train_rmse_m']:>16.3f}{c['heldout_rmse_m']:>20.3f}")
    click.echo(f"held-out pairs: {len(held)}")
    if path is not None:
        click.echo(f"wrote {path}")
