"""Options shared by the commands, checked when the command line is read (before any work):
output paths, engines, integer ranges, topologies, controller lists.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

# a click command callback (or command) that an option decorator returns unchanged
_Decorated = TypeVar("_Decorated", bound=Callable[..., Any])
OptionDecorator = Callable[[_Decorated], _Decorated]


def output_problem(path: Path, kind: str = "dir") -> str | None:
    """Why ``path`` cannot be an output ``kind`` ('dir' or 'file'), or None if it can.

    Nothing is created: the nearest existing ancestor must be a writable directory (tried by
    creating and removing a temporary file, which also catches read-only file systems and
    root on them)."""
    path = Path(path)
    if path.exists():
        if kind == "dir" and not path.is_dir():
            return f"{path} exists and is not a directory"
        if kind == "file" and path.is_dir():
            return f"{path} is a directory, not a file"
        target = path if kind == "dir" else path.parent
    else:
        target = path.parent
    ancestor = target.absolute()
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        return f"{path} is below {ancestor}, which is a file, not a directory"
    try:
        fd, probe = tempfile.mkstemp(prefix=".mixedplatoon-write-test-", dir=ancestor)
    except OSError as exc:
        return f"{path} is not writable ({ancestor}: {exc.strerror or exc})"
    os.close(fd)
    os.unlink(probe)
    return None


class OutputPath(click.Path):
    """An output directory (or file) that is checked for writability before the command runs;
    it is created only when the command writes to it."""

    def __init__(self, kind: str = "dir"):
        super().__init__(file_okay=kind == "file", dir_okay=kind == "dir", path_type=Path)
        self.kind = kind

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> Path:
        path = Path(value)
        problem = output_problem(path, self.kind)
        if problem:
            self.fail(problem, param, ctx)
        return path


OUT_DIR = OutputPath("dir")
OUT_FILE = OutputPath("file")


def out_option(help_text: str = "Output directory (created).", required: bool = True,
               kind: str = "dir", name: str = "out_dir") -> OptionDecorator:
    return click.option("--out", name, required=required,
                        type=OUT_DIR if kind == "dir" else OUT_FILE, help=help_text)


def _check_engine(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    if value is None:
        return value
    from mixedplatoon.engines import check_engine

    check_engine(value)  # a missing SUMO install is reported before any work
    return value.lower()


def engine_option(help_text: str = "Simulator: the internal batched engine or Eclipse SUMO "
                                   "(extra `sumo`).") -> OptionDecorator:
    return click.option("--engine", default="internal", show_default=True,
                        type=click.Choice(["internal", "sumo"], case_sensitive=False),
                        callback=_check_engine, help=help_text)


class IntegerRange(click.ParamType):
    """'0-9', '1,3,5' or '1-3,7' -> a list of integers."""

    name = "range"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> list[int]:
        if isinstance(value, list):
            return value
        from mixedplatoon.runner import parse_range

        try:
            return parse_range(value)
        except ValueError as exc:
            self.fail(f"{exc} (a range must go up, e.g. '1-5')", param, ctx)


INT_RANGE = IntegerRange()


class Topology(click.ParamType):
    """Followers head first, 0 = CAV, 1 = HDV. Separators are read away with a printed note."""

    name = "topology"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> tuple[int, ...]:
        if isinstance(value, tuple):
            return value
        from mixedplatoon.topology import TopologyError, parse_topology

        try:
            topo = parse_topology(value)
        except TopologyError as exc:
            self.fail(str(exc), param, ctx)
        compact = "".join(map(str, topo))
        if value.strip() != compact:
            click.echo(f"note: --topology {value!r} read as {compact} "
                       f"({len(topo)} followers)", err=True)
        return topo


TOPOLOGY = Topology()


def _check_ray(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    if value:
        from mixedplatoon.extras import require

        require("ray", what="--ray-address")  # before any work or folder
    return value


def ray_address_option(help_text: str = "Run the cells as Ray tasks on this cluster ('auto', "
                                        "'ray://host:port', or 'local' to start one here); "
                                        "needs the `ray` extra.") -> OptionDecorator:
    return click.option("--ray-address", default=None, callback=_check_ray, help=help_text)


def controllers_list(text: str | None) -> list[str] | None:
    if text is None:
        return None
    return [c.strip() for c in text.split(",") if c.strip()]


def skip_missing_option() -> OptionDecorator:
    return click.option("--skip-missing", is_flag=True,
                        help="Skip a controller that cannot be built (missing or corrupt module "
                             "file) with a note, instead of stopping with an error.")
