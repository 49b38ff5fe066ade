"""Options shared by the commands, checked when the command line is read (before any work):
output paths, engines, integer ranges, topologies, controller lists, finite floats, seeds, and
the upper bound of every size a user gives (:data:`LIMITS`), so that one flag value cannot
exhaust the machine's memory.
"""

from __future__ import annotations

import math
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
        if len(topo) > LIMITS["followers"]:
            self.fail(f"{len(topo)} followers: at most {LIMITS['followers']}", param, ctx)
        compact = "".join(map(str, topo))
        if value.strip() != compact:
            click.echo(f"note: --topology {value!r} read as {compact} "
                       f"({len(topo)} followers)", err=True)
        return topo


TOPOLOGY = Topology()


def ray_address_problem(value: str) -> str | None:
    """Why ``value`` is not a Ray address ('auto', 'local', 'ray://host:port' or 'host:port'),
    or None. Whether a cluster answers there is known only when it is reached."""
    import re

    if value in ("auto", "local"):
        return None
    m = re.fullmatch(r"(ray://)?([A-Za-z0-9.\-]+|\[[0-9A-Fa-f:]+\]):(\d{1,5})", value)
    if m is None or not 1 <= int(m.group(3)) <= 65535:
        return (f"{value!r} is not a Ray address: give 'auto', 'local', 'ray://host:port' or "
                "'host:port'")
    return None


def _check_ray(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    if value is not None:
        problem = ray_address_problem(value.strip())
        if problem:
            raise click.BadParameter(problem, ctx, param)
        from mixedplatoon.extras import require

        require("ray", what="--ray-address")  # before any work or folder
        return value.strip()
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


# ------------------------------------------------------------------ bounds of user-given sizes
# The upper bound of every size flag (documented in docs/reliability.md). A value above it is
# refused when the command line is read, before any work.
MAX_SEED = 2**32 - 1  # numpy, torch and SB3 all take a 32-bit seed
LIMITS: dict[str, int] = {
    "seeds": 1000,          # values in one --topology-seeds / --train-seeds range
    "modules": 5,           # module sizes M_1..M_5
    "n_envs": 4096,         # sub-environments of one training
    "followers": 100,       # followers of a platoon (topology length, --followers)
    "n_frequencies": 500,   # frequencies of the string-stability sweep
    "workers": 256,         # local worker processes
    "leaders_per_cell": 4096,
    "timesteps": 10**10,    # environment steps of one training
    "generations": 100_000,  # differential-evolution generations
    "members": 10_000,      # differential-evolution population
}
MAX_DURATION_S = 24 * 3600.0  # one simulated day (864 000 steps of 0.1 s)
# The memory budget of one run (a run that would need more is refused before it starts) is
# mixedplatoon.budget's: the API checks it, so the commands do through it.


class FiniteFloat(click.FloatRange):
    """A real number in [min, max] (open ends with min_open / max_open); nan and inf are
    refused, and a physically meaningful upper bound is part of every such option."""

    name = "float range"  # the metavar of the help (FLOAT RANGE), as click's FloatRange

    def __init__(self, min: float | None = None, max: float | None = None,
                 min_open: bool = False, max_open: bool = False, unit: str = ""):
        super().__init__(min=min, max=max, min_open=min_open, max_open=max_open, clamp=False)
        self.unit = unit

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> Any:
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return super().convert(number, param, ctx)

    def _describe_range(self) -> str:
        text = super()._describe_range()
        return f"{text} {self.unit}".rstrip()


def finite(min: float | None = 0.0, max: float | None = None, *, min_open: bool = False,
           max_open: bool = False, unit: str = "") -> FiniteFloat:
    return FiniteFloat(min, max, min_open=min_open, max_open=max_open, unit=unit)


SEED = click.IntRange(0, MAX_SEED)


def bounded_int(limit: str, min: int = 1) -> click.IntRange:
    """An integer from ``min`` to LIMITS[limit]."""
    return click.IntRange(min, LIMITS[limit])


def count_range(text: str, max_count: int, lo: int = 0, hi: int | None = None,
                what: str = "values") -> list[int]:
    """Like runner.parse_range, but the count and every value are checked before the list is
    built (so '0-1000000000' is refused at once, not after filling the memory)."""
    total = 0
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        ends = part.split("-", 1) if "-" in part[1:] else [part]
        try:
            values = [int(e) for e in ends]
        except ValueError:
            raise ValueError(f"cannot read {text!r} as integers like '0-9' or '1,3,5' (a range "
                             "must go up)") from None
        for v in values:
            if v < lo or (hi is not None and v > hi):
                raise ValueError(f"{what} must be {lo}..{hi if hi is not None else 'inf'}, "
                                 f"got {v}")
        if values[-1] < values[0]:
            raise ValueError(f"{part!r}: a range must go up, e.g. '1-5'")
        total += values[-1] - values[0] + 1
        if total > max_count:
            raise ValueError(f"{text!r} names more than {max_count} values (the limit)")
    from mixedplatoon.runner import parse_range

    return parse_range(text)


class BoundedRange(IntegerRange):
    """An integer range ('0-9', '1,3,5') of at most ``max_count`` values in lo..hi."""

    def __init__(self, max_count: int, lo: int = 0, hi: int | None = None,
                 what: str = "values"):
        self.max_count, self.lo, self.hi, self.what = max_count, lo, hi, what

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> list[int]:
        if isinstance(value, list):
            return value
        try:
            return count_range(value, self.max_count, self.lo, self.hi, self.what)
        except ValueError as exc:
            self.fail(str(exc), param, ctx)


SEED_RANGE = BoundedRange(LIMITS["seeds"], 0, MAX_SEED, "seeds")
MODULE_RANGE = BoundedRange(LIMITS["modules"], 1, LIMITS["modules"], "module sizes")


# ------------------------------------------------------------------ shipped module variants
# The shipped module sets hold two variants per size k: M_k (reward with the fuel term, F = 2.5)
# and M_k^0 (F = 0). A module is chosen by naming its variant; an energy weight, if given, must
# be one that a shipped module has.
VARIANTS: dict[str, float] = {"M": 2.5, "M0": 0.0}


def variant_options(f: _Decorated) -> _Decorated:
    """--variant M|M0 and --energy-weight F (checked against the shipped variants)."""
    f = click.option("--energy-weight", "energy_weight", default=None,
                     type=finite(0.0, 1000.0),
                     help="F of the module, instead of --variant: 2.5 (M_k) or 0 (M_k^0); "
                          "another value is an error (no shipped module has it).")(f)
    return click.option("--variant", default=None,
                        type=click.Choice(list(VARIANTS), case_sensitive=False),
                        help="Module variant: M (M_k, F = 2.5) or M0 (M_k^0, F = 0) "
                             "[default: M].")(f)


def variant_weight(variant: str | None, energy_weight: float | None) -> float:
    """The F of the chosen module: from --variant, or --energy-weight if it is a shipped one."""
    known = ", ".join(f"{name} (F = {w:g})" for name, w in VARIANTS.items())
    if variant is not None:
        variant = next(v for v in VARIANTS if v.lower() == variant.lower())
    if energy_weight is None:
        return VARIANTS[variant or "M"]
    matching = [v for v, w in VARIANTS.items() if w == energy_weight]
    if not matching:
        raise click.BadParameter(f"F = {energy_weight:g}: no shipped module has this energy "
                                 f"weight; the variants are {known}",
                                 param_hint="--energy-weight")
    if variant is not None and variant not in matching:
        raise click.BadParameter(f"--energy-weight {energy_weight:g} is variant "
                                 f"{matching[0]}, but --variant {variant} was given: give one "
                                 "of them", param_hint="--energy-weight")
    return energy_weight
