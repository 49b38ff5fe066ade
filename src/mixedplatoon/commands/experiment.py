"""`mixedplatoon experiment NAME --out DIR [--quick]`: one study (docs/experiments.md).

This is the one way to run a study: each subcommand offers exactly the options that its
experiment's ``run()`` takes (read from the signature), so an option that does not apply is an
error ("no such option"), never dropped. Each writes DIR/metrics.json, a table and
DIR/figures/*.png, and prints the paper-vs-project lines.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from mixedplatoon import api
from mixedplatoon.commands.errors import Command, Group
from mixedplatoon.commands.options import (
    MODULE_RANGE,
    SEED,
    SEED_RANGE,
    OptionDecorator,
    bounded_int,
    engine_option,
    finite,
    out_option,
    ray_address_option,
)

# Experiments whose ``seed`` draws sensor noise / packet loss, not topologies.
NOISE_SEED = ("robustness",)


def _seed_option(name: str) -> OptionDecorator:
    if name in NOISE_SEED:
        return click.option("--noise-seed", "seed", type=SEED, default=0, show_default=True,
                            help="Seed of the sensor-noise and packet-loss draws.")
    return click.option("--topology-seed", "seed", type=SEED, default=0, show_default=True,
                        help="First topology seed of the random CAV/HDV orders (with --quick "
                             "2 seeds from it, else 5), unless --topology-seeds is given.")


def _float(flag: str, param: str, help_text: str, high: float, unit: str,
           min_open: bool = True, low: float = 0.0, max_open: bool = False
           ) -> Callable[[str], OptionDecorator]:
    def make(name: str) -> OptionDecorator:
        return click.option(flag, param, type=finite(low, high, min_open=min_open,
                                                     max_open=max_open, unit=unit),
                            default=None, help=help_text + " [default: the study's]")
    return make


def _hdv_options(name: str) -> OptionDecorator:
    """--idm PRESET (IDM HDVs), and except for robustness (whose HDV-shift conditions are
    defined on IDM's parameters) --hdv-model / --hdv-params (any physics.hdv model)."""
    def deco(f: Callable[..., Any]) -> Callable[..., Any]:
        if name != "robustness":
            f = click.option("--hdv-params", default=None,
                             help="Named parameter set of the HDV model [default: "
                                  "calibrated].")(f)
            f = click.option("--hdv-model", default=None,
                             help="HDV car-following model: " + ", ".join(api.hdv_models())
                                  + " [default: the validated default, docs/hdv_models.md].")(f)
        return click.option("--idm", "hdv", default=None,
                            type=click.Choice(api.idm_presets(), case_sensitive=False),
                            help="HDVs by IDM with this preset.")(f)
    return deco


# run() parameter -> factory(experiment name) of its click option
OPTIONS = {
    "quick": lambda n: click.option("--quick", is_flag=True,
                                    help="Few leaders / seeds / frequencies (a smoke run)."),
    "engine": lambda n: engine_option(),
    "seed": _seed_option,
    "controllers": lambda n: click.option(
        "--controllers", default=None,
        help=f"Comma list of CAV controllers (default {','.join(api.default_controllers())}; "
             "'<name>+safety' wraps one in the safety filter where the study allows it; also "
             "an installed plugin, path/to/file.py:factory, package.module:factory or "
             "path/to/policy.onnx; the all-HDV platoon and the field always run)."),
    "max_leaders": lambda n: click.option("--max-leaders", type=click.IntRange(min=1),
                                          default=None,
                                          help="Use only the first N held-out leaders."),
    "skip_missing": lambda n: click.option(
        "--skip-missing", is_flag=True,
        help="Skip a controller that cannot be built (missing or corrupt module file) with a "
             "note, instead of stopping with an error."),
    "hdv": lambda n: _hdv_options(n),
    "figures": lambda n: click.option("--figures/--no-figures", default=True,
                                      show_default=True, help="Write the PNG figures."),
    "min_duration_s": lambda n: click.option(
        "--min-duration", "min_duration_s", type=finite(0.0, 3600.0, unit="s"), default=None,
        help="Leaders shorter than this are left out (s) [default: 30]."),
    # sweeps
    "seeds": lambda n: click.option("--topology-seeds", "--seeds", "seeds", type=SEED_RANGE,
                                    default=None,
                                    help="Topology seeds, e.g. '0-4' or '0,3'."),
    "workers": lambda n: click.option("--workers", type=bounded_int("workers"), default=1,
                                      show_default=True,
                                      help="Local worker processes for the sweep cells."),
    "ray_address": lambda n: ray_address_option(),
    "leaders_per_cell": lambda n: click.option("--leaders-per-cell",
                                               type=bounded_int("leaders_per_cell"),
                                               default=None,
                                               help="Leaders batched in one cell [default: 16]."),
    # strategies / generalisation / training curves
    "strategies": lambda n: click.option(
        "--strategies", default=None,
        help="Comma list: cooperative, non-cooperative, partitions like 2-2-1."),
    "module_controllers": lambda n: click.option(
        "--module-controllers", default=None,
        help="Module sets to compare under each strategy (default rl,rl0)."),
    "module_controller": lambda n: click.option(
        "--module-controller", default=None, help="Module set run under the strategies "
                                                  "(default rl)."),
    "modules_dir": lambda n: click.option(
        "--modules-dir", type=click.Path(file_okay=False), default=None,
        help="Folder with module cards and episode logs (default: the package's "
             "resources/modules)."),
    # robustness
    "conditions": lambda n: click.option(
        "--conditions", default=None,
        help="Comma list of condition names or families (lag, delay, loss, speed-noise, "
             "position-noise, hdv-T, hdv-ab, leader, combined). Default: all (quick: the quick "
             "subset). 'nominal' always runs."),
    "safety": lambda n: click.option(
        "--safety", is_flag=True,
        help="Also run every CAV controller wrapped in the safety filter ('<name>+safety')."),
    # limits
    "sizes": lambda n: click.option("--sizes", type=MODULE_RANGE, default=None,
                                    help="Module sizes k, e.g. '1,5' or '1-5' [default: 1,5]."),
    # string stability
    "followers": lambda n: click.option("--followers", type=bounded_int("followers"),
                                        default=None,
                                        help="Followers of each pure platoon [default: 5]."),
    "speed_mps": _float("--speed", "speed_mps", "Equilibrium speed (m/s).", 60.0, "m/s"),
    "f_min_hz": _float("--f-min", "f_min_hz", "Lowest frequency (Hz).", 5.0, "Hz",
                       min_open=False, low=0.001, max_open=True),
    "f_max_hz": _float("--f-max", "f_max_hz", "Highest frequency (Hz).", 5.0, "Hz",
                       max_open=True),
    "n_frequencies": lambda n: click.option(
        "--n-freq", "n_frequencies", type=bounded_int("n_frequencies"), default=None,
        help="Log-spaced frequencies, one platoon each [default: 25, quick 8]."),
    "speed_amplitude_mps": _float("--amplitude", "speed_amplitude_mps",
                                  "Leader speed amplitude cap (m/s).", 30.0, "m/s"),
    "accel_amplitude_mps2": _float("--accel-amplitude", "accel_amplitude_mps2",
                                   "Leader acceleration amplitude cap (m/s^2): speed amplitude "
                                   "= min(--amplitude, this / (2 pi f)).", 10.0, "m/s^2"),
    "warmup_s": _float("--warmup", "warmup_s", "Seconds discarded before the fit.",
                       3600.0, "s", min_open=False),
    "tolerance": _float("--tolerance", "tolerance",
                        "String stable iff every link gain <= 1 + tolerance.", 1.0, "",
                        min_open=False),
}
LIST_OPTIONS = ("strategies", "module_controllers")


def run_parameters(name: str) -> list[str]:
    """The keyword parameters of experiment ``name``'s run() (after out_dir)."""
    return list(api.experiment_parameters(name))


def _run(name: str, out_dir: Path, kw: dict) -> None:
    """The options as the study takes them (comma lists as lists, the HDV options as one
    spec), then the run and its lines."""
    from mixedplatoon.progress import is_quiet

    for key in LIST_OPTIONS:
        if kw.get(key) is not None:
            kw[key] = [s.strip() for s in kw[key].split(",") if s.strip()]
    model, preset = kw.pop("hdv_model", None), kw.pop("hdv_params", None)
    if kw.get("hdv") is not None:  # --idm P; robustness takes the IDM preset itself
        kw["hdv"] = f"idm:{kw['hdv']}" if name != "robustness" else kw["hdv"]
    elif model is not None or preset is not None:
        kw["hdv"] = api.hdv_spec(model, preset)
    if "progress" in run_parameters(name):
        kw["progress"] = not is_quiet()
    run = api.run_experiment(name, out_dir, **kw)
    click.echo(run.summary())
    click.echo(f"wrote {out_dir}/metrics.json and {len(run.figures)} figures")


def make_command(name: str, help_text: str, cli_name: str | None = None) -> click.Command:
    """The click command of experiment ``name``, with one option per run() parameter."""
    params = run_parameters(name)

    def callback(out_dir: Path, **kw: Any) -> None:
        _run(name, out_dir, kw)

    f = callback
    if "controllers" in params:
        f = click.option(
            "--slow-budget/--no-slow-budget", default=True, show_default=True,
            help="Run controllers of cost class slow ("
                 + ", ".join(r.name for r in api.controllers() if r.cost == "slow")
                 + ") on the first few leaders and seeds only (noted); --no-slow-budget: "
                 "behind every one, like the others.")(f)
    for p in reversed(params):
        if p in OPTIONS:
            f = OPTIONS[p](name)(f)
    f = out_option("Output directory (created; a rerun resumes from its finished cells)."
                   if api.is_sweep(name) else "Output directory (created).")(f)
    return click.command(name=cli_name or name.replace("_", "-"), cls=Command, help=help_text,
                         short_help=help_text)(f)


@click.group(name="experiment", cls=Group)
def command() -> None:
    """Run one study: the paper's experiments (Sec. 4, Figs. 9-22) and the robustness and
    string-stability studies."""


for _name in api.experiment_names():
    command.add_command(make_command(_name, api.experiment_help(_name)))
