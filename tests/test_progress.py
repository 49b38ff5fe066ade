"""progress.py: a bar on a terminal, whole lines without redraws in logs, nothing when quiet."""

from __future__ import annotations

import io

import pytest
from click.testing import CliRunner

from mixedplatoon import progress as prog
from mixedplatoon.progress import progress


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture(autouse=True)
def _loud(monkeypatch):
    monkeypatch.delenv(prog.QUIET_ENV, raising=False)


def test_log_mode_prints_one_line_per_step_for_short_runs_and_never_redraws():
    out = io.StringIO()
    items = list(progress(range(5), "leaders", file=out))
    assert items == [0, 1, 2, 3, 4]
    text = out.getvalue()
    assert "\r" not in text and "\x1b" not in text
    lines = text.splitlines()
    # steps 1..4 are lines, step 5 is reported by the closing line
    assert [ln.split(" ")[1] for ln in lines[:4]] == ["1/5", "2/5", "3/5", "4/5"]
    assert lines[-1].startswith("leaders: done 5/5 steps in ")
    assert len(lines) == 5


def test_log_mode_is_sparse_for_long_runs():
    out = io.StringIO()
    with progress(total=1000, desc="cells", file=out) as bar:
        for _ in range(1000):
            bar.update()
    lines = out.getvalue().splitlines()
    # the first step (an early time estimate), each 10 % from 10 % to 90 %, the closing line
    assert len(lines) == 1 + 9 + 1
    assert lines[0].startswith("cells: 1/1000 (0 %)")
    assert lines[1].startswith("cells: 100/1000 (10 %)")
    assert lines[-1].startswith("cells: done 1000/1000")


def test_skipped_steps_are_counted_and_named():
    out = io.StringIO()
    with progress(total=4, desc="cells", skipped=3, file=out, unit="cell") as bar:
        bar.update()
    lines = out.getvalue().splitlines()
    assert lines[0] == "cells: skipped 3 cells (already done)"
    assert lines[-1].startswith("cells: done 4/4 cells in ") and lines[-1].endswith(", 3 skipped")


def test_quiet_prints_nothing_by_argument_and_by_switch(monkeypatch):
    out = io.StringIO()
    list(progress(range(3), "a", file=out, quiet=True))
    assert out.getvalue() == ""
    prog.set_quiet(True)
    try:
        assert prog.is_quiet()
        tty = _Tty()
        with progress(total=3, desc="b", file=tty, skipped=1) as bar:
            bar.update(2)
            bar.note("hello")
        assert tty.getvalue() == ""
    finally:
        prog.set_quiet(False)
    assert not prog.is_quiet()


def test_terminal_gets_a_tqdm_bar():
    tty = _Tty()
    with progress(total=3, desc="bar", file=tty) as bar:
        bar.update(3)
    text = tty.getvalue()
    assert "\r" in text  # tqdm redraws in place
    assert "bar: 100%" in text and "3/3" in text


def test_unknown_total_and_integer_shorthand():
    out = io.StringIO()
    list(progress(iter(range(3)), "gen", file=out))
    assert out.getvalue().splitlines()[-1].startswith("gen: done 3 steps in ")
    bar = progress(7, "n", file=out)
    assert bar.total == 7 and bar.desc == "n"
    bar.close()


def test_cli_quiet_switch_sets_the_process_wide_flag(monkeypatch):
    import click

    from mixedplatoon import cli

    seen = {}

    @cli.main.command("probe-quiet")
    def probe():  # pragma: no cover - run by CliRunner
        seen["quiet"] = prog.is_quiet()

    try:
        res = CliRunner().invoke(cli.main, ["--quiet", "probe-quiet"])
        assert res.exit_code == 0, res.output
        assert seen["quiet"] is True
        prog.set_quiet(False)
        res = CliRunner().invoke(cli.main, ["probe-quiet"])
        assert res.exit_code == 0 and seen["quiet"] is False
    finally:
        cli.main.commands.pop("probe-quiet", None)
        prog.set_quiet(False)
    assert isinstance(cli.main, click.Group)


def test_reproduce_and_evaluate_show_progress_lines_unless_quiet(tmp_path):
    from mixedplatoon.cli import main

    latency = tmp_path / "latency.json"
    latency.write_text("[]")
    argv = ["reproduce", "--only", "training-curves", "--latency-json", str(latency)]
    try:
        r = CliRunner().invoke(main, [*argv, "--out", str(tmp_path / "a")])
        assert r.exit_code == 0, r.output
        assert "reproduce: running training_curves ..." in r.output
        assert "reproduce: done 1/1 experiment in " in r.output
        assert "\r" not in r.output  # not a terminal: lines, no redraws
        r = CliRunner().invoke(main, ["--quiet", *argv, "--out", str(tmp_path / "b")])
        assert r.exit_code == 0, r.output
        assert "reproduce:" not in r.output and "report:" in r.output
    finally:
        prog.set_quiet(False)
    r = CliRunner().invoke(main, ["evaluate", "--module", "1", "--controllers", "idm",
                                  "--out", str(tmp_path / "e")])
    assert r.exit_code == 0, r.output
    # module, idm, ctg (always), the recorded followers (M_1's targets) and the limits
    from mixedplatoon.data import heldout_leaders
    from mixedplatoon.units import MIN_LEADER_DURATION_S

    n = len(heldout_leaders(MIN_LEADER_DURATION_S))
    assert f"evaluate ({n} leaders): done 5/5 controllers in " in r.output


def test_postfix_and_resumed_steps_in_log_lines():
    out = io.StringIO()
    bar = progress(total=10, desc="train", file=out, skipped=4,
                   skipped_why="resumed from the checkpoint")
    bar.set_postfix(ep_rew="1.50", eps=3, refresh=False)
    bar.update(2)
    assert bar.n == 6
    bar.close()
    lines = out.getvalue().splitlines()
    assert lines[0] == "train: skipped 4 steps (resumed from the checkpoint)"
    assert lines[1].startswith("train: 6/10 (60 %)") and lines[1].endswith("ep_rew=1.50, eps=3")
    assert lines[-1].endswith("4 skipped, ep_rew=1.50, eps=3")


def test_experiment_runs_are_counted(tmp_path):
    from mixedplatoon.cli import main

    r = CliRunner().invoke(main, ["experiment", "two-vehicle", "--controllers", "ctg,ctg-ff",
                                  "--max-leaders", "1", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    # ctg and ctg-ff behind the pairs, plus the recorded-follower reference: batched runs
    line = next(ln for ln in r.output.splitlines() if ln.startswith("two_vehicle runs: done"))
    assert int(line.split()[3]) >= 2 and "last: " in line
