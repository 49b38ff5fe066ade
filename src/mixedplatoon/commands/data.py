"""`mixedplatoon data ...`: the shipped field data (summary, list, export), user files (check)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import cast

import click

from mixedplatoon import api
from mixedplatoon.commands.errors import Group
from mixedplatoon.commands.options import OUT_DIR, finite


@click.group("data", cls=Group)
def command() -> None:
    """Field data: summary, list, export, check, build-slice."""


@command.command("summary")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def summary(as_json: bool) -> None:
    """Counts per split and source beside the paper's (Sec. 4.2.2)."""
    data = api.data_summary()
    if as_json:
        click.echo(json.dumps(data, indent=1))
        return
    head = (f"{'source':<7}{'split':<9}{'pairs':>6}{'>=30s':>7}{'>=50s':>7}"
            f"{'ch3':>6}{'ch4':>6}{'ch5':>6}{'ch6':>6}  lanes")
    click.echo(head)
    for r in data["rows"]:
        c = r["chains_ge_30s"]
        click.echo(f"{r['source']:<7}{r['split']:<9}{r['pairs']:>6}{r['leaders_ge_30s']:>7}"
                   f"{r['leaders_ge_50s']:>7}{c['3']:>6}{c['4']:>6}{c['5']:>6}{c['6']:>6}  "
                   f"{','.join(map(str, r['lanes']))}")
    p = data["paper"]
    ch = p["chains_ge_30s"]
    click.echo(f"{'paper':<7}{'':<9}{'':>6}{p['leaders_ge_30s']:>7}{p['leaders_ge_50s']:>7}"
               f"{'-':>6}{ch['4']:>6}{ch['5']:>6}{ch['6']:>6}  2 ({p['where']})")
    click.echo("chK = field platoons of K vehicles (leader included) with >= 30 s of common "
               "frames, sub-chains counted.")
    s = data["split"]
    click.echo(f"split: seed {s['seed']}, held-out fraction {s['heldout_fraction']}, "
               f"{s['n_groups']} vehicle groups; {s['rule']}")
    for n in data["notes"]:
        click.echo(f"note: {n}")


@command.command("list")
@click.option("--split", type=click.Choice(["train", "heldout", "all"]), default="all")
@click.option("--source", type=click.Choice(["A", "B", "all"]), default="all")
@click.option("--chains", "show_chains", is_flag=True, help="List chains instead of pairs.")
@click.option("--min-duration", type=finite(0.0, 3600.0, unit="s"), default=0.0,
              help="Minimum duration (s).")
def list_ids(split: str, source: str, show_chains: bool, min_duration: float) -> None:
    """Ids of the shipped pairs (or chains), with split, lane, start frame and duration."""
    click.echo(f"{'id':<40}{'split':<9}{'lane':>5}{'frame':>7}{'dur_s':>7}{'veh':>5}")
    for r in api.list_leaders(cast(api.Split, split), cast(api.Source, source),
                              chains=show_chains, min_duration_s=min_duration):
        click.echo(f"{r.id:<40}{r.split:<9}{r.lane!s:>5}{r.start_frame:>7}"
                   f"{r.duration_s:>7.1f}{r.n_vehicles:>5}")


@command.command("export")
@click.argument("spec")
@click.argument("out_dir", type=OUT_DIR)
def export(spec: str, out_dir: Path) -> None:
    """Write the leaders of SPEC (a shipped id, train/heldout, a synthetic spec, a path) as plain
    pair CSVs in OUT_DIR."""
    files = api.export_leaders(spec, out_dir)
    click.echo(f"wrote {len(files)} file(s) to {out_dir}")


@command.command("build-slice")
@click.argument("shared_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--out", "out_dir", type=OUT_DIR, default=None,
              help="Output folder [default: the package's resources/].")
def build_slice(shared_dir: str, out_dir: Path | None) -> None:
    """Rebuild the shipped data slice and split from an NGSIM folder (SHARED_DIR, its data/ or
    its data/ngsim/ folder): writes ngsim_slice.npz and split.json."""
    click.echo(json.dumps(api.build_data_slice(shared_dir, out_dir), indent=1))


@command.command("check")
@click.argument("path", type=click.Path(exists=True))
@click.option("--units", type=click.Choice(["m", "ft"]), default="m", show_default=True,
              help="Units of a plain pair CSV (ft: ft, ft/s, ft/s^2).")
def check(path: str, units: str) -> None:
    """Load PATH in any supported format, validate it and report what it gives."""
    click.echo(api.check_data_file(path, cast(api.Units, units)).summary())
