"""Progress for long work: a tqdm bar on a terminal, sparse one-line steps in logs, nothing when
quiet.

    from mixedplatoon.progress import progress

    for leader in progress(leaders, desc="leaders"):
        ...

    with progress(total=len(cells), desc="cells", skipped=n_done) as bar:
        for cell in todo:
            ...
            bar.update()

- On a terminal (stderr is a tty) a tqdm bar is drawn on stderr.
- Otherwise (CI logs, pipes, files) whole lines are printed, never a redraw: one per step for
  short runs, else one at every 10 % and at most every 30 s (unknown length: the first step,
  then at most one every 5 s), plus a closing line with the time.
- ``skipped=N`` (or ``bar.skip(N)``) says that N steps were already done (a resumed run or cached
  cells); they count towards the total and are named in the lines.
- ``quiet=True``, :func:`set_quiet` (the CLI's ``mixedplatoon --quiet``) or the environment
  variable ``MIXEDPLATOON_QUIET=1`` (inherited by worker processes) turn every bar and line off.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator
from typing import IO, Any, TypeVar, cast

T = TypeVar("T")

QUIET_ENV = "MIXEDPLATOON_QUIET"
# Log mode: every step is a line up to this many steps; beyond it, a line per 10 % or 30 s.
_EVERY_STEP_UP_TO = 20
_LINE_EVERY_S = 30.0
_UNKNOWN_LINE_EVERY_S = 5.0


def set_quiet(quiet: bool = True) -> None:
    """Turn all progress output off (or back on) for this process and the workers it starts."""
    if quiet:
        os.environ[QUIET_ENV] = "1"
    else:
        os.environ.pop(QUIET_ENV, None)


def is_quiet() -> bool:
    return os.environ.get(QUIET_ENV, "").strip().lower() not in ("", "0", "false", "no")


def _fmt_s(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, sec = divmod(int(round(seconds)), 60)
    return f"{minutes} min {sec:02d} s"


class Progress:
    """One unit of long work with ``total`` steps (None if unknown). Use :func:`progress`."""

    def __init__(self, total: int | None = None, desc: str = "", *, skipped: int = 0,
                 quiet: bool | None = None, file: IO[str] | None = None, unit: str = "step",
                 skipped_why: str = "already done"):
        self.total = None if total is None else int(total)
        self.desc = desc
        self.unit = unit
        self.file = file if file is not None else sys.stderr
        self.quiet = is_quiet() if quiet is None else bool(quiet)
        self.done = 0
        self.skipped = 0
        self.postfix = ""
        self.closed = False
        self._t0 = time.perf_counter()
        self._last_line_t = self._t0
        self._last_decile = -1
        self._bar: Any = None
        if not self.quiet and _isatty(self.file):
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=desc, file=self.file, unit=unit,
                             dynamic_ncols=True, leave=True)
        if skipped:
            self.skip(skipped, skipped_why)

    # -- reporting -----------------------------------------------------------------------
    def skip(self, n: int, why: str = "already done") -> None:
        """Count ``n`` steps as done without work (resumed checkpoint, cached cells)."""
        n = int(n)
        if n <= 0:
            return
        self.skipped += n
        self.done += n
        if self._bar is not None:
            self._bar.update(n)
            self._bar.write(f"{self._prefix()}skipped {n} {self._units(n)} ({why})",
                            file=self.file)
        elif not self.quiet:
            self._line(f"skipped {n} {self._units(n)} ({why})")
        self._last_decile = self._decile()

    def update(self, n: int = 1) -> None:
        self.done += int(n)
        if self._bar is not None:
            self._bar.update(n)
        elif not self.quiet and self._due():
            self._line(self._status())

    @property
    def n(self) -> int:
        """Steps done so far (skipped ones included), as tqdm's ``n``."""
        return self.done

    def set_postfix(self, text: str = "", refresh: bool = False, **fields: object) -> None:
        """A short status shown beside the count (e.g. the mean episode reward); ``refresh``
        is accepted for tqdm's signature (the next update shows it)."""
        self.postfix = ", ".join([str(text)] * bool(text) + [f"{k}={v}" for k, v in fields.items()])
        if self._bar is not None:
            self._bar.set_postfix_str(self.postfix, refresh=False)

    def note(self, message: str) -> None:
        """A line of text that does not break the bar."""
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.write(f"{self._prefix()}{message}", file=self.file)
        else:
            self._line(message)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self._bar is not None:
            self._bar.close()
        elif not self.quiet:
            total = f"/{self.total}" if self.total is not None else ""
            extra = f", {self.skipped} skipped" if self.skipped else ""
            post = f", {self.postfix}" if self.postfix else ""
            self._line(f"done {self.done}{total} {self._units(self.done)} in "
                       f"{_fmt_s(time.perf_counter() - self._t0)}{extra}{post}")

    # -- protocol ------------------------------------------------------------------------
    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals -----------------------------------------------------------------------
    def _units(self, n: int) -> str:
        return self.unit if n == 1 or self.unit.endswith("s") else self.unit + "s"

    def _prefix(self) -> str:
        return f"{self.desc}: " if self.desc else ""

    def _line(self, text: str) -> None:
        self._last_line_t = time.perf_counter()
        print(f"{self._prefix()}{text}", file=self.file, flush=True)

    def _decile(self) -> int:
        if not self.total:
            return -1
        return min(10, 10 * self.done // self.total)

    def _due(self) -> bool:
        now = time.perf_counter()
        if self.total is not None and self.done >= self.total:
            return False  # the closing line reports the end
        if self.total is None:  # unknown length: the first step, then at most every 5 s
            return self.done == 1 or now - self._last_line_t >= _UNKNOWN_LINE_EVERY_S
        if self.total <= _EVERY_STEP_UP_TO:
            return True
        decile = self._decile()
        if decile > self._last_decile:
            self._last_decile = decile
            return True
        return now - self._last_line_t >= _LINE_EVERY_S

    def _status(self) -> str:
        elapsed = time.perf_counter() - self._t0
        post = f", {self.postfix}" if self.postfix else ""
        if self.total:
            pct = 100.0 * self.done / self.total
            worked = self.done - self.skipped
            eta = ""
            if worked > 0 and self.done < self.total:
                eta = f", ~{_fmt_s(elapsed / worked * (self.total - self.done))} left"
            return f"{self.done}/{self.total} ({pct:.0f} %), {_fmt_s(elapsed)}{eta}{post}"
        return f"{self.done} {self._units(self.done)}, {_fmt_s(elapsed)}{post}"


def _isatty(stream: IO[str]) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class _Iterating(Progress):
    def __init__(self, iterable: Iterable[T], **kwargs: Any):
        if kwargs.get("total") is None:
            try:
                kwargs["total"] = len(iterable)  # type: ignore[arg-type]
            except TypeError:
                pass
        super().__init__(**kwargs)
        self._iterable = iterable

    def __iter__(self) -> Iterator[Any]:
        try:
            for item in self._iterable:
                yield item
                self.update(1)
        finally:
            self.close()


def progress(iterable: Iterable[T] | int | None = None, desc: str = "", *,
             total: int | None = None, skipped: int = 0, quiet: bool | None = None,
             file: IO[str] | None = None, unit: str = "step",
             skipped_why: str = "already done") -> Any:
    """Progress over an iterable (iterate it) or over ``total`` steps (call ``.update()``).

    ``progress(10, "cells")`` is ``progress(total=10, desc="cells")``. Returns a
    :class:`Progress`, usable as a context manager; iterating it yields the items.
    """
    if isinstance(iterable, int) and not isinstance(iterable, bool):
        total, iterable = iterable, None
    kwargs: dict[str, Any] = dict(total=total, desc=desc, skipped=skipped, quiet=quiet,
                                  file=file, unit=unit, skipped_why=skipped_why)
    if iterable is None:
        return Progress(**kwargs)
    return _Iterating(cast(Iterable[T], iterable), **kwargs)
