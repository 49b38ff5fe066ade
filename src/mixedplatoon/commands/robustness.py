"""`mixedplatoon robustness`: the controllers under actuator lag, V2X delay, sensor noise,
packet loss, HDV parameter shift and hard braking of the leader (docs/robustness.md).

Writes DIR/metrics.json, DIR/robustness_table.csv, DIR/robustness_platoons.csv,
DIR/figures/*.png and resumable cells under DIR/cells; prints the table.
"""

from __future__ import annotations

from pathlib import Path

import click

from mixedplatoon.physics.idm import IDM_PRESETS


@click.command("robustness")
@click.option("--out", "out_dir", required=True,
              type=click.Path(file_okay=False, path_type=Path),
              help="Output folder (re-running it resumes from its finished cells).")
@click.option("--quick", is_flag=True,
              help="Quick suite: 8 conditions, 4 held-out leaders, no MPC by default.")
@click.option("--controllers", default=None,
              help="Comma-separated controller names (e.g. ctg,cacc,rl; 'name+safety' for a "
                   "filtered one; 'idm' for the all-HDV reference). Default: rl, rl0, ctg, "
                   "ctg-ff, acc, acc-paper, cacc, cacc-paper, mpc (rl/rl0 skipped with a note "
                   "when their module files are missing).")
@click.option("--conditions", default=None,
              help="Comma-separated condition names or families (lag, delay, loss, "
                   "speed-noise, position-noise, hdv-T, hdv-ab, leader, combined). "
                   "Default: all (quick: the quick subset). 'nominal' is always run.")
@click.option("--safety", is_flag=True,
              help="Also run every controller wrapped in the safety filter ('<name>+safety').")
@click.option("--engine", default="internal", show_default=True,
              type=click.Choice(["internal", "sumo"], case_sensitive=False))
@click.option("--idm", "hdv", default="calibrated", show_default=True,
              type=click.Choice(IDM_PRESETS, case_sensitive=False), help="HDV model preset.")
@click.option("--max-leaders", default=None, type=click.IntRange(min=1),
              help="Use only the first N held-out leaders.")
@click.option("--seed", default=0, show_default=True, type=int,
              help="Seed of the sensor noise and packet loss draws.")
@click.option("--workers", default=1, show_default=True, type=click.IntRange(min=1),
              help="Local worker processes.")
@click.option("--ray-address", default=None,
              help="Run the cells as Ray tasks ('auto', 'ray://host:port' or 'local').")
@click.option("--no-figures", is_flag=True, help="Skip the PNG figures.")
@click.option("--markdown", is_flag=True, help="Print the Markdown summary instead of the table.")
def command(out_dir, quick, controllers, conditions, safety, engine, hdv, max_leaders, seed,
            workers, ray_address, no_figures, markdown):
    """Robustness suite: every controller x condition x platoon, as resumable cells."""
    from mixedplatoon.controllers.registry import UnknownControllerError
    from mixedplatoon.experiments import robustness as R

    try:
        R.check_controllers(controllers)
        R.select_conditions(conditions, quick)
    except UnknownControllerError as exc:
        raise click.BadParameter(str(exc), param_hint="--controllers") from exc
    except R.RobustnessError as exc:
        raise click.BadParameter(str(exc), param_hint="--conditions") from exc
    try:
        result = R.run(out_dir, quick=quick, controllers=controllers, conditions=conditions,
                       safety=safety, engine=engine.lower(), hdv=hdv, max_leaders=max_leaders,
                       seed=seed, workers=workers, ray_address=ray_address,
                       figures=not no_figures, progress=True)
    except R.RobustnessError as exc:
        raise click.ClickException(str(exc)) from exc
    for note in result["notes"]:
        click.echo(f"note: {note}", err=True)
    click.echo(R.summary_markdown(result) if markdown else R.format_table(result))
    click.echo(f"\n{result['n_cells']} cells in {result['wall_s']} s; wrote "
               f"{out_dir / 'metrics.json'}, {out_dir / 'robustness_table.csv'}, "
               f"{len(result['figures'])} figures", err=True)
