"""`mixedplatoon evaluate`: a module M_k (any strategy) behind many leaders, with baselines.

Writes DIR/metrics.json (+ DIR/baseline_<name>.json) and prints the comparison table (with the
best linear law and the preview limit on the same leaders), the fuel floor and the targets
check. See docs/evaluate.md and mixedplatoon.evaluation.
"""

from __future__ import annotations

from pathlib import Path
from typing import cast

import click

from mixedplatoon import api
from mixedplatoon.commands.errors import Command
from mixedplatoon.commands.options import (
    controllers_list,
    engine_option,
    finite,
    out_option,
    variant_options,
    variant_weight,
)
from mixedplatoon.units import MIN_LEADER_DURATION_S


@click.command("evaluate", cls=Command)
@click.option("--module", "module_k", required=True,
              help="Module size k = 1..5: k CAVs behind every leader.")
@click.option("--strategy", default="cooperative", show_default=True,
              help="cooperative (one M_k), non-cooperative (k x M_1) or a partition like "
                   "2-2-1 that sums to k.")
@click.option("--leaders", "leaders_spec", default="heldout", show_default=True,
              help="heldout, train, a shipped pair/chain id, a synthetic spec, or a trajectory "
                   "file/directory in any supported format (`mixedplatoon data check FILE` "
                   "tells whether and how a file is read).")
@out_option()
@variant_options
@click.option("--preset", default="default", show_default=True,
              help="Shipped module set: default, paper or scratch.")
@click.option("--module-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Use this module (<name>.safetensors + <name>.json) for the subsystems of its "
                   "size instead of the shipped one.")
@click.option("--modules-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Directory with M<k>[_0].safetensors/.json instead of the shipped modules.")
@click.option("--controllers", default=None,
              help="Comma list of baselines on the same leaders: field, hdv (all-HDV platoon "
                   "of the default HDV model), idm (calibrated IDM platoon), or any CAV "
                   "controller (`mixedplatoon simulate --help` lists them; also an installed "
                   "plugin, path/to/file.py:factory, package.module:factory or "
                   "path/to/policy.onnx). ctg always runs (a target).")
@engine_option()
@click.option("--min-duration", "min_duration_s", default=MIN_LEADER_DURATION_S, show_default=True,
              type=finite(0.0, 3600.0, unit="s"),
              help="Leaders shorter than this are left out (s).")
@click.option("--limits/--no-limits", default=True, show_default=True,
              help="Also run the best linear law (gains chosen on the training split), the "
                   "full-preview QP limit and the fuel floor on the same leaders.")
@click.option("--units", type=click.Choice(["m", "ft"]), default="m", show_default=True,
              help="Units of a plain pair CSV given as --leaders (ft: ft, ft/s, ft/s^2).")
def command(module_k: str, strategy: str, leaders_spec: str, out_dir: Path,
            variant: str | None, energy_weight: float | None, preset: str, module_file: Path | None,
            modules_dir: Path | None, controllers: str | None, engine: str,
            min_duration_s: float, limits: bool, units: str) -> None:
    """Evaluate M_k on a pure-CAV subsystem behind every leader of a set."""
    from mixedplatoon.progress import is_quiet

    k = api.module_size(module_k)
    energy_weight = variant_weight(variant, energy_weight)
    ev = api.evaluate(k, leaders_spec, controllers_list(controllers) or [], strategy=strategy,
                      energy_weight=energy_weight, preset=preset,
                      engine=cast(api.Engine, engine), limits=limits,
                      min_duration_s=min_duration_s, module_file=module_file,
                      modules_dir=modules_dir, units=cast(api.Units, units),
                      progress=not is_quiet())
    path = ev.write(out_dir)
    click.echo(ev.summary())
    click.echo(f"wrote {path}")
