"""`mixedplatoon simulate`: one mixed platoon behind one leader, scored and plotted.

Writes DIR/metrics.json, DIR/trajectories.csv, DIR/heatmaps.png and DIR/traces.png (each
atomically) and prints a per-vehicle table in SI units (costs on m, m/s, m/s^2, as the report).
``--controllers a,b`` (the syntax of evaluate and reproduce) runs each behind the same leader
and HDVs into DIR/a/, DIR/b/ and ends with a one-line-per-controller table; the old spelling
``--cav-controller`` still works, with a deprecation note. See docs/simulate.md.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, cast

import click

from mixedplatoon import api
from mixedplatoon.commands.errors import Command
from mixedplatoon.commands.options import (
    MAX_DURATION_S,
    SEED,
    TOPOLOGY,
    engine_option,
    finite,
    out_option,
)

FALLBACK_IDM = "seta-lane2-quickfit"  # mixedplatoon.evaluation.simulation's, for --help


def _fmt(x: float | None, spec: str) -> str:
    return format(x, spec) if x is not None else "-"


def _m2(x: float | None) -> float | None:
    """A cost the metrics hold on ft quantities, shown on metres like the report."""
    from mixedplatoon.units import ft2_to_m2

    return None if x is None else float(ft2_to_m2(x))


def format_table(records: list[dict]) -> str:
    """A short per-vehicle table for the terminal, SI units (costs on m, m/s, m/s^2)."""
    head = (f"{'veh':>3} {'role':<6} {'DR':>6} {'control':>8} {'comfort':>8} {'running':>8} "
            f"{'fuel':>6} {'v_mean':>6} {'v_min':>6} {'gap_min':>7} {'tg_min':>6} {'coll':>4}")
    units = (f"{'':>3} {'':<6} {'':>6} {'m2':>8} {'m2/s4':>8} {'m2':>8} "
             f"{'ml/s':>6} {'m/s':>6} {'m/s':>6} {'m':>7} {'s':>6} {'':>4}")

    lines = [head, units]
    for r in records:
        lines.append(
            f"{r['index']:>3} {r['role']:<6} {_fmt(r['dampening_ratio'], '6.3f'):>6} "
            f"{_fmt(_m2(r['control_efficiency_cost']), '8.3f'):>8} "
            f"{_fmt(_m2(r['comfort_cost']), '8.4f'):>8} "
            f"{_fmt(_m2(r['running_cost']), '8.3f'):>8} {_fmt(r['fuel_ml_per_s'], '6.3f'):>6} "
            f"{_fmt(r['mean_speed_mps'], '6.2f'):>6} {_fmt(r['min_speed_mps'], '6.2f'):>6} "
            f"{_fmt(r['min_gap_m'], '7.2f'):>7} {_fmt(r['min_time_gap_s'], '6.2f'):>6} "
            f"{r['collisions']:>4}"
        )
    return "\n".join(lines)


def format_runs(rows: list[tuple[str, dict]]) -> str:
    """One line per controller (several --controllers): the platoon's indexes, SI units."""
    width = max(10, *(len(name) for name, _ in rows))
    lines = [f"{'controller':<{width}} {'DR':>6} {'running':>8} {'fuel':>6} {'v_mean':>6} "
             f"{'tg_min':>6} {'collided':>8}",
             f"{'':<{width}} {'':>6} {'m2':>8} {'ml/s':>6} {'m/s':>6} {'s':>6} {'':>8}"]
    for name, p in rows:
        lines.append(f"{name:<{width}} {_fmt(p['dampening_ratio'], '6.3f'):>6} "
                     f"{_fmt(_m2(p['running_cost']), '8.3f'):>8} "
                     f"{_fmt(p['fuel_ml_per_s'], '6.3f'):>6} "
                     f"{_fmt(p['mean_speed_mps'], '6.2f'):>6} "
                     f"{_fmt(p.get('min_time_gap_s'), '6.2f'):>6} "
                     f"{'yes' if p['collided'] else 'no':>8}")
    return "\n".join(lines)


def parse_controllers(text: str, legacy: str | None) -> list[str]:
    """The --controllers comma list (each name once, in order; names in lower case, paths and
    module specs as given, each one checked: api.controller_key); ``legacy``: the deprecated
    --cav-controller value, used when --controllers was left at its default."""
    if legacy is not None:
        click.echo("note: --cav-controller is deprecated: use --controllers (one name or a "
                   "comma list, as in evaluate and reproduce)", err=True)
        text = legacy if text == DEFAULT_CONTROLLER else f"{text},{legacy}"
    names = list(dict.fromkeys(api.controller_spec(n) for n in text.split(",") if n.strip()))
    if not names:
        raise click.BadParameter("no controller named", param_hint="--controllers")
    return names


DEFAULT_CONTROLLER = api.simulate_default_controller()


@click.command("simulate", cls=Command)
@click.option("--topology", required=True, type=TOPOLOGY,
              help="Followers head first, 0 = CAV, 1 = HDV, e.g. 1010110.")
@click.option("--leader", "leader_spec", required=True,
              help="Shipped data id, a trajectory file (any supported format), or "
                   "synthetic:brake / synthetic:sine / synthetic:stopgo[?param=value&...].")
@click.option("--controllers", "controllers", default=DEFAULT_CONTROLLER, show_default=True,
              help=f"CAV controller, or a comma list: one run each behind the same leader, "
                   f"in DIR/<controller>/ when there are several. Each is a name "
                   f"({', '.join(api.controller_names())}; mixedplatoon.controllers.registry), an "
                   "installed plugin, path/to/file.py:factory, package.module:factory or "
                   "path/to/policy.onnx.")
@click.option("--cav-controller", "legacy_controller", default=None,
              help="Deprecated: the old spelling of --controllers (one controller).")
@click.option("--idm", "idm_name", default=None,
              type=click.Choice(api.idm_presets(), case_sensitive=False),
              help="HDVs by IDM with this preset (same as --hdv-model idm --hdv-params P); "
                   f"without the calibrated file it falls back to {FALLBACK_IDM} and says so.")
@click.option("--hdv-model", default=None,
              help="HDV car-following model: " + ", ".join(api.hdv_models())
                   + " (default: the validated default, docs/hdv_models.md).")
@click.option("--hdv-params", default="calibrated", show_default=True,
              help="Named parameter set of --hdv-model (calibrated or a literature set).")
@out_option()
@click.option("--noise-seed", "--seed", "seed", default=0, show_default=True, type=SEED,
              help="Seed of the sensor noise and of synthetic leaders' jitter.")
@click.option("--duration", "duration_s", default=None, type=finite(0.2, MAX_DURATION_S, unit="s"),
              help="Seconds to simulate (synthetic: profile length, default 60; data: the first "
                   "DURATION seconds, default the whole trajectory).")
@click.option("--lag", "lag_s", default=0.0, show_default=True, type=finite(0.0, 10.0, unit="s"),
              help="CAV actuator first-order lag time constant T_a (s).")
@click.option("--delay", "delay_s", default=0.0, show_default=True,
              type=finite(0.0, MAX_DURATION_S, unit="s"),
              help="CAV V2X/observation delay (s), a whole number of 0.1 s steps.")
@click.option("--noise", "noise_mps", default=0.0, show_default=True,
              type=finite(0.0, 10.0, unit="m/s"),
              help="Std of Gaussian noise on observed speeds (m/s).")
@click.option("--position-noise", "position_noise_m", default=0.0, show_default=True,
              type=finite(0.0, 100.0, unit="m"),
              help="Std of Gaussian noise on observed positions (m).")
@engine_option()
@click.option("--units", type=click.Choice(["m", "ft"]), default="m", show_default=True,
              help="Units of a plain pair CSV given as --leader (ft: ft, ft/s, ft/s^2).")
@click.option("--no-figures", is_flag=True, help="Skip the PNG figures.")
def command(topology: tuple[int, ...], leader_spec: str, controllers: str,
            legacy_controller: str | None, idm_name: str | None,
            hdv_model: str | None, hdv_params: str, out_dir: Path, seed: int,
            duration_s: float | None, lag_s: float, delay_s: float, noise_mps: float,
            position_noise_m: float, engine: str, units: str, no_figures: bool) -> None:
    """Simulate a mixed platoon behind a leader and score it (docs/spec.md §8 indexes).

    Several --controllers run one after the other behind the same leader and HDVs, each
    written to DIR/<controller>/, with a one-line-per-controller table at the end."""
    from mixedplatoon.progress import progress

    topo = tuple(topology)
    names = parse_controllers(controllers, legacy_controller)
    if idm_name is not None and (not hdv_model or hdv_model.strip().lower() == "idm"):
        hdv_model, hdv_params = "idm", idm_name  # --idm P: IDM HDVs with the preset P
    notes: list[str] = []

    def note_once(text: str) -> None:  # the leader's and HDVs' notes, once for every run
        if text not in notes:
            notes.append(text)
            click.echo(text, err=True)

    several = len(names) > 1
    bar = progress(total=len(names), desc="simulate", unit="run")
    done = []
    for name in names:
        bar.set_postfix(name)
        target = out_dir / name if several else out_dir
        run = api.simulate(topo, leader_spec, name, hdv_model, hdv_params, seed=seed,
                           duration_s=duration_s, engine=cast(api.Engine, engine),
                           actuator_lag_s=lag_s, v2x_delay_s=delay_s,
                           speed_noise_std_mps=noise_mps, position_noise_std_m=position_noise_m,
                           units=cast(api.Units, units), on_note=note_once)
        written = _write(run, target, no_figures)
        bar.update()
        done.append((name, run, written, target))
    bar.close()
    for name, run, written, target in done:
        payload: dict[str, Any] = run.to_dict()
        n_cav = topo.count(0)
        click.echo(f"leader {run.leader}: {run.leader_duration_s:.1f} s, topology "
                   f"{payload['topology']} ({n_cav} CAV, {len(topo) - n_cav} HDV), CAV "
                   f"controller {name}{'' if n_cav else ' (unused)'}, HDV "
                   f"{payload['hdv_model']} {run.hdv_params}")
        click.echo(format_table(payload["vehicles"]))
        plat = payload["platoon"]
        status = (f"COLLISION at t = {payload['collision_time_s']:.1f} s (indexes cover the "
                  f"{payload['valid_steps']} steps before it)" if payload["collided"]
                  else "no collision")
        click.echo(f"followers: DR {_fmt(plat['dampening_ratio'], '.3f')}, running cost "
                   f"{_fmt(_m2(plat['running_cost']), '.3f')} m2, fuel "
                   f"{_fmt(plat['fuel_ml_per_s'], '.3f')} ml/s, mean speed "
                   f"{_fmt(plat['mean_speed_mps'], '.2f')} m/s; {status}")
        click.echo(f"wrote {', '.join(written)} to {target}")
    if several:
        click.echo("")
        click.echo(format_runs([(name, cast(dict, run.platoon)) for name, run, *_ in done]))


def _write(run: api.SimulationResult, out_dir: Path, no_figures: bool) -> list[str]:
    """One run's files in ``out_dir``: metrics.json, trajectories.csv and the figures, all of
    them or none (staged, then published together)."""
    from mixedplatoon.fileio import atomic_write_text
    from mixedplatoon.staging import staged_outputs

    with staged_outputs(out_dir) as stage:
        atomic_write_text(stage / "metrics.json",
                          json.dumps(run.to_dict(), indent=2, allow_nan=False))
        atomic_write_text(stage / "trajectories.csv",
                          run.trajectories.to_csv(index=False, float_format="%.10g"))
        written = ["metrics.json", "trajectories.csv"]
        if not no_figures:
            written += run.write_figures(stage)
    return written
