"""The `mixedplatoon` command line. Subcommands live in mixedplatoon.commands.* and load lazily,
so `mixedplatoon --help` stays fast and a command's heavy imports (torch, SUMO) load only when
it runs."""

from __future__ import annotations

import importlib

import click

# name -> (module, attribute, one-line help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "data": ("mixedplatoon.commands.data", "command", "Field data: summary, list, export."),
    "simulate": ("mixedplatoon.commands.simulate", "command",
                 "Simulate a mixed platoon behind a leader and score it."),
    "calibrate": ("mixedplatoon.commands.calibrate", "group",
                  "HDV models: fit on the training pairs (fit), validate on held-out data."),
    "calibrate-idm": ("mixedplatoon.commands.calibrate", "command",
                      "Fit IDM to the recorded followers of the training split."),
    "string-stability": ("mixedplatoon.commands.string_stability", "command",
                         "Frequency-domain string stability (head-to-tail gains) of platoons."),
    "train": ("mixedplatoon.commands.train", "command",
              "Train control modules M_k with PPO (presets paper/default; Ray scale-out)."),
    "experiment": ("mixedplatoon.commands.experiment", "command",
                   "Run one experiment of the paper (Figs. 9-22) on the held-out split."),
    "reproduce": ("mixedplatoon.commands.reproduce", "command",
                  "Run every experiment and write one self-contained HTML report."),
    "evaluate": ("mixedplatoon.commands.evaluate", "command",
                 "Evaluate a module M_k (any strategy) behind many leaders, with baselines."),
    "export": ("mixedplatoon.commands.export", "command",
               "Export a shipped module for deployment (ONNX)."),
    "robustness": ("mixedplatoon.commands.robustness", "command",
                   "Controllers under lag, delay, noise, packet loss, HDV shift, hard braking."),
}


class LazyGroup(click.Group):
    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(COMMANDS))

    def get_command(self, ctx, name):
        if name in COMMANDS:
            module, attr, _ = COMMANDS[name]
            return getattr(importlib.import_module(module), attr)
        return super().get_command(ctx, name)

    def format_commands(self, ctx, formatter):
        rows = [(name, COMMANDS[name][2]) for name in sorted(COMMANDS)]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="mixedplatoon")
@click.option("-q", "--quiet", is_flag=True,
              help="No progress bars or progress lines (results and errors still print).")
def main(quiet: bool = False):
    """mixedplatoon: cooperative CAV control in mixed platoons (Shi et al.), on NGSIM data."""
    from mixedplatoon.progress import set_quiet

    if quiet:
        set_quiet(True)


if __name__ == "__main__":
    main()
