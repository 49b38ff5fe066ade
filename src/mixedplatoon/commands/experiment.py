"""`mixedplatoon experiment <name> --out DIR [--quick]`: one paper experiment (docs/experiments.md).

Each subcommand writes DIR/metrics.json, DIR/<name>_vehicles.csv (or the sweep table) and
DIR/figures/*.png, and prints the paper-vs-project lines.
"""

from __future__ import annotations

import click

from mixedplatoon.experiments.catalog import EXPERIMENTS, SWEEPS


def _common(f):
    opts = [
        click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
                     help="Output directory."),
        click.option("--quick", is_flag=True, help="Few leaders / seeds (a smoke run)."),
        click.option("--engine", type=click.Choice(["internal", "sumo"]), default="internal",
                     show_default=True),
        click.option("--seed", type=int, default=0, show_default=True,
                     help="First topology seed (sweeps)."),
        click.option("--controllers", default=None,
                     help="Comma list of CAV controllers (default: rl,rl0,ctg,ctg-ff,acc,cacc,"
                          "mpc; IDM HDVs and the field always run)."),
        click.option("--max-leaders", type=click.IntRange(min=1), default=None, hidden=True,
                     help="Test-only: cap the number of leaders."),
        click.option("--hdv-model", default=None,
                     help="HDV car-following model: idm, gipps, hdm, fvd (default: the "
                          "validated default, docs/hdv_models.md)."),
        click.option("--hdv-params", default=None,
                     help="Named parameter set of the HDV model (default: calibrated)."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def _sweep(f):
    f = click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
                     help="Local worker processes for the sweep cells.")(f)
    f = click.option("--ray-address", default=None,
                     help="Run cells as Ray tasks on this cluster ('auto', 'ray://h:p', "
                          "'local').")(f)
    f = click.option("--seeds", default=None, help="Topology seeds, e.g. '0-4' or '0,3'.")(f)
    f = click.option("--leaders-per-cell", type=click.IntRange(min=1), default=16,
                     show_default=True, help="Leaders batched in one cell.")(f)
    return f


def _echo(result: dict, out_dir: str) -> None:
    click.echo(f"{result.get('title', result.get('experiment'))}  ({result.get('wall_s')} s)")
    from mixedplatoon.report.page import explain

    for c in result.get("comparisons", []):
        click.echo("  " + explain(c))
    for n in result.get("notes", []):
        click.echo(f"  note: {n}")
    for b in result.get("classical_beats_rl", [])[:10]:
        click.echo(f"  classical beats RL: {b}")
    click.echo(f"wrote {out_dir}/metrics.json and {len(result.get('figures', []))} figures")


def _run(name: str, **kw) -> None:
    from mixedplatoon.controllers.registry import UnknownControllerError
    from mixedplatoon.experiments.catalog import run
    from mixedplatoon.runner import parse_range
    from mixedplatoon.topology import TopologyError

    if kw.get("seeds") is not None:
        kw["seeds"] = parse_range(kw["seeds"])
    if kw.get("strategies") is not None:
        kw["strategies"] = [s for s in kw["strategies"].split(",") if s.strip()]
    from mixedplatoon.physics.hdv.registry import hdv_spec_from_options

    try:
        kw["hdv"] = hdv_spec_from_options(kw.pop("hdv_model", None), kw.pop("hdv_params", None))
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    kw = {k: v for k, v in kw.items() if v is not None or k in ("controllers",)}
    out = kw.pop("out_dir_")
    try:
        result = run(name, out, **kw)
    except (UnknownControllerError, TopologyError, ValueError) as exc:
        raise click.UsageError(str(exc)) from exc
    _echo(result, out)


@click.group(name="experiment")
def command():
    """Run one of the paper's experiments (Sec. 4, Figs. 9-22)."""


def _make(name: str, help_text: str):
    def cb(out_dir, **kw):
        kw["out_dir_"] = out_dir
        _run(name, **kw)

    cb.__doc__ = help_text
    f = _common(cb)
    if name in SWEEPS:
        f = _sweep(f)
    if name == "strategies":
        f = click.option("--strategies", default=None,
                         help="Comma list: cooperative, non-cooperative, partitions like 2-2-1."
                         )(f)
        f = click.option("--module-controllers", default=None,
                         help="Module sets to compare under each strategy (default rl,rl0).")(f)
    if name == "generalisation":
        f = click.option("--module-controller", default=None,
                         help="Module set run under the strategies (default rl).")(f)
    if name == "training_curves":
        f = click.option("--modules-dir", type=click.Path(file_okay=False), default=None,
                         help="Folder with module cards and episode logs (default: the "
                              "package's resources/modules).")(f)
    return click.command(name=name.replace("_", "-"), help=help_text,
                         short_help=help_text)(f)


for _name, (_mod, _help) in EXPERIMENTS.items():
    command.add_command(_make(_name, _help))
