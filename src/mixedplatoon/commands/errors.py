"""One-line errors for everything a user can cause: bad input, a missing optional extra, an
output path that cannot be written. Bugs keep their traceback.

Every command is a :class:`Command` (groups: :class:`Group`), whose ``invoke`` turns the
package's named errors into ``Error: <one line>`` with exit code 2, so no command needs its
own try/except: an ``ApiError`` (mixedplatoon.api) that names a command-line option becomes a
bad parameter of that option. ``MIXEDPLATOON_DEBUG=1`` shows tracebacks for everything.
"""

from __future__ import annotations

import errno
import os
from typing import Any

import click

from mixedplatoon.api import ApiError


class InputError(click.ClickException):
    """Bad input or environment: one line, exit code 2."""

    exit_code = 2


INTERRUPTED_EXIT_CODE = 130  # 128 + SIGINT, as shells report a Ctrl-C


class Interrupted(click.ClickException):
    """Ctrl-C or SIGTERM: finished work is kept; one line saying how to resume, exit 130."""

    exit_code = INTERRUPTED_EXIT_CODE


def resume_hint(ctx: click.Context) -> str:
    """How to continue the interrupted command ``ctx``."""
    params = ctx.params
    out = params.get("out_dir") or params.get("out_file") or params.get("out")
    name = ctx.command_path
    if ctx.command.name == "train" and params.get("modules") is None \
            and params.get("seeds") is None:
        return (f"rerun `{name}` with --resume to continue {out} from its last checkpoint"
                if out else "rerun it with --resume")
    parent = ctx.parent.command.name if ctx.parent is not None else None
    resumable = (ctx.command.name in ("train", "reproduce", "robustness", "string-stability")
                 or parent == "experiment")
    if out and resumable:
        return f"rerun the same command to resume: the finished work in {out} is kept"
    if out:
        return f"no partial result was written to {out}; rerun the command"
    return "rerun the command"


def one_line(text: object) -> str:
    """A message on one line (an error must not spill over several)."""
    return "; ".join(part.strip() for part in str(text).strip().splitlines() if part.strip())


def input_error_message(exc: BaseException) -> str | None:
    """The one-line message for an error caused by the user's input or environment, or None for
    a bug.

    Bad input: the package's own ValueError subclasses (DataError, TopologyError, ModuleError,
    ...), a missing optional extra, and file-system errors that name a file."""
    from mixedplatoon.extras import MissingExtraError, extra_for

    extra = extra_for(exc)
    if extra is not None:
        if isinstance(exc, MissingExtraError) or "mixedplatoon[" in str(exc):
            return one_line(exc)
        return one_line(MissingExtraError(extra, detail=f"{type(exc).__name__}: {exc}"))
    if isinstance(exc, ValueError) and type(exc).__module__.startswith("mixedplatoon."):
        return one_line(exc.args[0] if isinstance(exc, KeyError) and exc.args else exc)
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        where = exc.filename if exc.filename is not None else "writing the results"
        quota = "disk quota exceeded" if exc.errno == errno.EDQUOT else "no space left on device"
        return one_line(f"{where}: {quota} (free some space, then rerun the command: finished "
                        "work is kept)")
    if isinstance(exc, OSError) and exc.filename is not None:
        return one_line(f"{exc.filename}: {exc.strerror or exc}")
    return None


def debug() -> bool:
    return bool(os.environ.get("MIXEDPLATOON_DEBUG"))


def click_error(exc: ApiError, ctx: click.Context | None = None) -> click.ClickException:
    """The click error of an API error: one naming its option is a bad parameter of the
    command (``Invalid value for --leader: ...``, with the --help hint), any other bad input
    (exit code 2)."""
    if exc.option is not None:
        return click.BadParameter(one_line(exc.message), ctx=ctx, param_hint=exc.option)
    return InputError(one_line(exc.message))


class Command(click.Command):
    def invoke(self, ctx: click.Context) -> Any:
        from mixedplatoon.worker_lifetime import interrupt_on_sigterm, restore_sigterm, stop_signal

        previous = interrupt_on_sigterm()  # SIGTERM stops like Ctrl-C: finished work is kept
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            if debug():
                raise
            raise Interrupted(f"interrupted ({stop_signal()}): {resume_hint(ctx)}") from None
        except (click.ClickException, click.exceptions.Exit, click.Abort):
            raise
        except ApiError as exc:
            if debug():
                raise
            raise click_error(exc, ctx) from exc
        except Exception as exc:
            msg = None if debug() else input_error_message(exc)
            if msg is None:
                raise
            raise InputError(msg) from exc
        finally:
            restore_sigterm(previous)


class Group(click.Group):
    command_class = Command
