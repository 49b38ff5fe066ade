"""`mixedplatoon export --module K --format onnx --out FILE`: a module's actor as ONNX
(mixedplatoon.train.onnx_export builds the graph; docs there)."""

from __future__ import annotations

from pathlib import Path

import click

from mixedplatoon import api
from mixedplatoon.commands.errors import Command
from mixedplatoon.commands.options import OUT_FILE, variant_options, variant_weight


@click.command("export", cls=Command)
@click.option("--module", "module_k", default=None, help="Module size k = 1..5 (shipped module).")
@variant_options
@click.option("--preset", default="default", show_default=True, help="Shipped module set.")
@click.option("--module-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Export this module (<name>.safetensors + .json) instead of a shipped one.")
@click.option("--format", "fmt", default="onnx", show_default=True,
              type=click.Choice(["onnx"], case_sensitive=False))
@click.option("--out", "out_file", required=True, type=OUT_FILE, help="The .onnx file.")
@click.option("--prior/--no-prior", "include_prior", default=True, show_default=True,
              help="For residual modules on the v2 observation: add the 'command' output "
                   "(ctg-ff prior + residual, with the card's safety guard).")
@click.option("--check/--no-check", default=True, show_default=True,
              help="Compare onnxruntime with the numpy policy on 1000 random observations.")
def command(module_k: str | None, variant: str | None, energy_weight: float | None, preset: str,
            module_file: Path | None, fmt: str, out_file: Path, include_prior: bool,
            check: bool) -> None:
    """Export a module's actor (with its observation normalisation) for deployment."""
    weight = variant_weight(variant, energy_weight)
    if module_file is None and module_k is None:
        raise click.UsageError("give --module K (shipped module) or --module-file PATH")
    info = api.export_module(out_file, k=module_k, energy_weight=weight, preset=preset,
                             module_file=module_file, include_prior=include_prior, check=check)
    click.echo(f"wrote {info.path}: M_{info.k}, obs_dim {info.obs_dim}, outputs "
               f"{', '.join(info.outputs)}, action variant {info.action_variant} "
               f"(prior: {info.prior}), opset {info.opset}")
    if info.max_abs_difference is not None:
        diff = info.max_abs_difference
        click.echo(f"check: max |onnxruntime - NumpyPolicy.act| = {diff:.3g} m/s^2 over "
                   f"{info.check_observations} random observations")
        if not info.check_passed:
            raise click.ClickException(f"ONNX model differs from the module by {diff:.3g}")
