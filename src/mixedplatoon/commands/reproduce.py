"""`mixedplatoon reproduce --out DIR`: every paper experiment and the one-page DIR/report.html.

See docs/experiments.md for the sections, the timings and how to resume an interrupted run.
"""

from __future__ import annotations

from pathlib import Path
from typing import cast

import click

from mixedplatoon import api
from mixedplatoon.commands.errors import Command
from mixedplatoon.commands.options import (
    bounded_int,
    engine_option,
    out_option,
    ray_address_option,
    skip_missing_option,
)


@click.command(name="reproduce", cls=Command)
@out_option("Output directory (one folder per experiment, report.html).")
@click.option("--quick", is_flag=True, help="Few leaders / seeds: the whole run in minutes.")
@engine_option()
@ray_address_option()
@click.option("--workers", type=bounded_int("workers"), default=1, show_default=True,
              help="Local worker processes for the sweep cells.")
@click.option("--jobs", type=bounded_int("workers"), default=1, show_default=True,
              help="Experiments run at a time, each in its own process (the numbers do not "
                   "change; 2 on a 2-core machine).")
@click.option("--controllers", default=None,
              help=f"Comma list of CAV controllers (default {','.join(api.default_controllers())};"
                   " also an installed plugin, path/to/file.py:factory, package.module:factory "
                   "or path/to/policy.onnx).")
@click.option("--only", default=None, help="Comma list of experiments to run (default: all).")
@click.option("--latency-json", type=click.Path(dir_okay=False, exists=True), default=None,
              help="JSON rows from `python benchmarks/bench_controllers.py --json` for the "
                   "compute section (default: measure a small table here).")
@click.option("--max-leaders", type=click.IntRange(min=1), default=None, hidden=True,
              help="Test-only: cap the number of leaders of every experiment.")
@skip_missing_option()
@click.option("--hdv-model", default=None,
              help="HDV car-following model of every experiment: " + ", ".join(api.hdv_models())
                   + " (default: the validated default, docs/hdv_models.md).")
@click.option("--hdv-params", default=None,
              help="Named parameter set of the HDV model (default: calibrated).")
@click.option("--render-only", is_flag=True,
              help="Run nothing: draw DIR/report.html again from the results already in DIR.")
def command(out_dir: Path, quick: bool, engine: str, ray_address: str | None, workers: int,
            jobs: int, controllers: str | None, only: str | None, latency_json: str | None,
            max_leaders: int | None, skip_missing: bool, hdv_model: str | None,
            hdv_params: str | None, render_only: bool) -> None:
    """Run the paper's experiments (Sec. 4) and write one self-contained HTML page.

    Options that an experiment does not take (e.g. --engine sumo for the string-stability
    sweep) are named in a note on that experiment."""
    if render_only:
        page = api.rerender_report(out_dir)
        click.echo(f"report: {page}  (drawn again, nothing run)")
        return

    names = None
    if only is not None:
        names = [n for n in only.split(",") if n.strip()]
        if not names:
            raise click.BadParameter(
                f"{only!r} names no experiment (leave --only out to run all): the experiments "
                f"are {', '.join(n.replace('_', '-') for n in api.experiment_names())}",
                param_hint="--only")
    run = api.reproduce(out_dir, quick=quick, engine=cast(api.Engine, engine), workers=workers,
                        jobs=jobs, ray_address=ray_address, controllers=controllers,
                        max_leaders=max_leaders, only=names, latency_json=latency_json,
                        skip_missing=skip_missing, hdv=api.hdv_spec(hdv_model, hdv_params))
    click.echo(f"report: {run.report}  (total {run.total_wall_s} s)")
    if run.failed:
        raise click.ClickException(f"experiments failed: {', '.join(run.failed)} (see the "
                                   "report)")
