"""The `mixedplatoon` command line. Subcommands live in mixedplatoon.commands.* and load lazily,
so `mixedplatoon --help` stays fast and a command's heavy imports (torch, SUMO) load only when
it runs."""

from __future__ import annotations

import importlib
import sys
import warnings
from collections.abc import Sequence
from typing import Any

import click

# name -> (module, attribute, one-line help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "data": ("mixedplatoon.commands.data", "command",
             "Field data: summary, list, export, check."),
    "simulate": ("mixedplatoon.commands.simulate", "command",
                 "Simulate a mixed platoon behind a leader and score it."),
    "calibrate": ("mixedplatoon.commands.calibrate", "group",
                  "HDV models: fit on the training pairs (fit), validate on held-out data."),
    "calibrate-idm": ("mixedplatoon.commands.calibrate", "command",
                      "Fit IDM to the recorded followers of the training split."),
    "train": ("mixedplatoon.commands.train", "command",
              "Train control modules M_k with PPO (extra `rl`; presets paper/default)."),
    "experiment": ("mixedplatoon.commands.experiment", "command",
                   "Run one study: a paper experiment (Figs. 9-22), robustness, string "
                   "stability."),
    "reproduce": ("mixedplatoon.commands.reproduce", "command",
                  "Run every experiment and write one self-contained HTML report."),
    "evaluate": ("mixedplatoon.commands.evaluate", "command",
                 "Evaluate a module M_k (any strategy) behind many leaders, with baselines."),
    "export": ("mixedplatoon.commands.export", "command",
               "Export a shipped module for deployment (ONNX, extra `onnx`)."),
    "tune-baselines": ("mixedplatoon.commands.tune", "command",
                       "Tune the classical baselines' gains on the training split."),
}
# Short names of studies: the same command as `experiment NAME`.
SYNONYMS: dict[str, str] = {
    "robustness": "robustness",
    "string-stability": "string-stability",
}


class LazyGroup(click.Group):
    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True,
             **extra: Any) -> Any:
        """Every error a user can cause ends in one line `Error: ...` and exit code 2 (usage
        errors included, without the usage banner); bugs keep their traceback.
        MIXEDPLATOON_DEBUG=1 shows tracebacks for everything."""
        from mixedplatoon.commands.errors import debug, one_line

        if not standalone_mode or debug():
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.UsageError as exc:
            hint = ""
            if exc.ctx is not None:
                hint = f" (see '{exc.ctx.command_path} --help')"
            click.echo(f"Error: {one_line(exc.format_message())}{hint}", err=True)
            sys.exit(exc.exit_code)
        except click.ClickException as exc:
            click.echo(f"Error: {one_line(exc.format_message())}", err=True)
            sys.exit(exc.exit_code)
        except click.Abort:
            click.echo("Aborted!", err=True)
            sys.exit(1)
        except Exception as exc:
            from mixedplatoon.commands.errors import input_error_message

            msg = input_error_message(exc)
            if msg is None:
                raise
            click.echo(f"Error: {msg}", err=True)
            sys.exit(2)
        sys.exit(rv if isinstance(rv, int) else 0)

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(COMMANDS) | set(SYNONYMS))

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name in COMMANDS:
            module, attr, _ = COMMANDS[name]
            return getattr(importlib.import_module(module), attr)
        if name in SYNONYMS:
            from mixedplatoon.commands.experiment import command as experiment

            return experiment.commands[SYNONYMS[name]]
        return super().get_command(ctx, name)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, COMMANDS[name][2]) for name in sorted(COMMANDS)]
        rows += [(name, f"Same as `experiment {target}`.") for name, target in SYNONYMS.items()]
        rows.sort()
        with formatter.section("Commands"):
            formatter.write_dl(rows)


def _format_note(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                 line: str | None = None) -> str:
    """Documented fallbacks (physics.equilibrium.InitialStateNote) print as one 'note:' line."""
    if category.__name__ == "InitialStateNote":
        return f"note: {message}\n"
    return _FORMAT_WARNING(message, category, filename, lineno, line)


_FORMAT_WARNING = warnings.formatwarning


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="mixedplatoon")
@click.option("-q", "--quiet", is_flag=True,
              help="No progress bars or progress lines (results and errors still print).")
def main(quiet: bool = False) -> None:
    """mixedplatoon: cooperative CAV control in mixed platoons (Shi et al.), on NGSIM data."""
    warnings.formatwarning = _format_note
    from mixedplatoon.progress import set_quiet

    if quiet:
        set_quiet(True)


if __name__ == "__main__":
    main()
