"""`mixedplatoon tune-baselines`: grid search of the ctg / ctg-ff gains on the training split
(mixedplatoon.baselines; docs/evaluate.md)."""

from __future__ import annotations

from pathlib import Path

import click

from mixedplatoon import api
from mixedplatoon.commands.errors import Command
from mixedplatoon.commands.options import OUT_FILE

# the linear laws mixedplatoon.baselines tunes (its DEFAULT_GAINS), in its order
TUNABLE = api.tunable_baselines()


@click.command("tune-baselines", cls=Command)
@click.option("--controllers", default=",".join(TUNABLE), show_default=True,
              help="Comma list of the baselines to tune: " + ", ".join(TUNABLE) + ".")
@click.option("--out", "out_file", type=OUT_FILE, default=None,
              help="Write the full result as JSON.")
@click.option("--max-leaders", type=click.IntRange(min=1), default=None,
              help="Use only the first N training leaders.")
@click.option("--no-heldout-check", is_flag=True,
              help="Do not report the tuned gains on the held-out split.")
@click.option("--no-robust", is_flag=True,
              help="Drop the lag 0.5 s + delay 0.2 s robustness constraint.")
def command(controllers: str, out_file: Path | None, max_leaders: int | None,
            no_heldout_check: bool, no_robust: bool) -> None:
    """Tune the ctg / ctg-ff gains on the training split (never on the held-out split)."""
    tuning = api.tune_baselines(controllers.split(","), max_leaders=max_leaders,
                                heldout_check=not no_heldout_check, robust=not no_robust)
    click.echo(tuning.summary())
    if out_file:
        tuning.write(out_file)
        click.echo(f"wrote {out_file}")
