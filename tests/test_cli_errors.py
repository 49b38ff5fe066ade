"""Every error a user can cause is one line `Error: ...` with exit code 2, found before any
work; options that do not apply are refused or named; silently adjusted inputs are noted."""

from __future__ import annotations

import json
import os
import sys

import pytest
from click.testing import CliRunner

from mixedplatoon.cli import main
from mixedplatoon.commands.options import output_problem

FAST = ["--max-leaders", "1", "--controllers", "ctg"]


def invoke(args):
    return CliRunner().invoke(main, [str(a) for a in args])


def assert_one_line_error(res, *needles):
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output and res.exception is None or isinstance(
        res.exception, SystemExit)
    errors = [ln for ln in res.output.splitlines() if ln.startswith("Error:")]
    assert len(errors) == 1, res.output
    assert "Usage:" not in res.output  # no usage banner, just the line
    for n in needles:
        assert n in errors[0], res.output


def _commands_with_out(out):
    """(name, argv) of every command that writes to --out, with otherwise valid arguments."""
    return [
        ("simulate", ["simulate", "--topology", "01", "--leader", "synthetic:brake",
                      "--out", out]),
        ("evaluate", ["evaluate", "--module", "1", "--out", out]),
        ("reproduce", ["reproduce", "--quick", "--out", out]),
        ("train", ["train", "--module", "1", "--out", out]),
        ("tune-baselines", ["tune-baselines", "--out", f"{out}/tune.json"]),
        ("calibrate-idm", ["calibrate-idm", "--out", f"{out}/idm.json"]),
        ("calibrate fit", ["calibrate", "fit", "--out", out]),
        ("calibrate validate", ["calibrate", "validate", "--out", out]),
        ("export", ["export", "--module", "1", "--out", f"{out}/m1.onnx"]),
        ("data export", ["data", "export", "heldout", out]),
        ("robustness", ["robustness", "--out", out]),
        ("string-stability", ["string-stability", "--out", out]),
        *[(f"experiment {n}", ["experiment", n, "--out", out])
          for n in ("training-curves", "two-vehicle", "six-vehicle", "strategies",
                    "generalisation", "long-platoon", "penetration", "orders", "robustness",
                    "string-stability")],
    ]


@pytest.mark.parametrize("name, argv", _commands_with_out("{out}"),
                         ids=[n for n, _ in _commands_with_out("x")])
def test_out_below_a_regular_file_is_refused_before_any_work(tmp_path, name, argv):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    out = str(blocker / "results")
    res = invoke([a.replace("{out}", out) for a in argv])
    assert_one_line_error(res, "which is a file, not a directory")
    assert blocker.read_text() == "not a folder"


@pytest.mark.parametrize("name, argv", _commands_with_out("{out}"),
                         ids=[n for n, _ in _commands_with_out("x")])
def test_out_not_writable_is_refused_before_any_work(name, argv):
    # /proc refuses new files even for root, so this holds whoever runs the tests
    res = invoke([a.replace("{out}", "/proc/mixedplatoon-results") for a in argv])
    assert_one_line_error(res, "not writable")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only-mode folder")
def test_out_in_a_read_only_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert "not writable" in output_problem(ro / "x")
    finally:
        ro.chmod(0o700)


def test_output_problem_by_hand(tmp_path):
    f = tmp_path / "f"
    f.write_text("")
    assert output_problem(tmp_path / "new" / "deeper") is None
    assert not (tmp_path / "new").exists()  # checking creates nothing
    assert "exists and is not a directory" in output_problem(f)
    assert "which is a file" in output_problem(f / "x" / "y")
    assert output_problem(f, kind="file") is None
    assert "is a directory" in output_problem(tmp_path, kind="file")
    assert list(tmp_path.iterdir()) == [f]  # the write probe left nothing behind


@pytest.mark.parametrize("seeds", ["x", "5-1", ""])
@pytest.mark.parametrize("study", ["penetration", "orders"])
def test_bad_topology_seeds(tmp_path, study, seeds):
    res = invoke(["experiment", study, "--out", tmp_path / "o", "--seeds", seeds])
    assert_one_line_error(res, "--seeds")
    assert not (tmp_path / "o").exists()


def test_usage_errors_are_one_line_without_the_banner(tmp_path):
    res = invoke(["simulate", "--topology", "01x", "--leader", "synthetic:brake", "--out",
                  tmp_path / "o"])
    assert_one_line_error(res, "only 0 (CAV) and 1 (HDV)", "--help")


HEADER_ONLY = "time_s,leader_position_m,leader_speed_mps,leader_length_m\n"


@pytest.mark.parametrize("cmd", ["simulate", "evaluate", "data check", "data export"])
def test_header_only_csv(tmp_path, cmd):
    f = tmp_path / "empty.csv"
    f.write_text(HEADER_ONLY)
    out = tmp_path / "o"
    argv = {"simulate": ["simulate", "--topology", "01", "--leader", f, "--out", out],
            "evaluate": ["evaluate", "--module", "1", "--leaders", f, "--out", out],
            "data check": ["data", "check", f],
            "data export": ["data", "export", f, out]}[cmd]
    res = invoke(argv)
    assert_one_line_error(res, "empty.csv")
    assert not out.exists()


def test_data_export_unknown_spec_and_portable_file_names(tmp_path):
    res = invoke(["data", "export", "no-such-leader", tmp_path / "o"])
    assert_one_line_error(res, "no-such-leader")
    assert not (tmp_path / "o").exists()
    res = invoke(["data", "export", "synthetic:brake?speed=12&decel=3", tmp_path / "o"])
    assert res.exit_code == 0, res.output
    names = [p.name for p in (tmp_path / "o").iterdir()]
    assert len(names) == 1 and all(c.isalnum() or c in "._-" for c in names[0]), names


# ----------------------------------------------------------------- options that do not apply
def test_experiment_run_refuses_unknown_options(tmp_path):
    from mixedplatoon.experiments import catalog

    with pytest.raises(catalog.UnknownOptionError, match="robustness does not take seeds"):
        catalog.run("robustness", tmp_path / "r", seeds=[0, 1])
    with pytest.raises(catalog.UnknownOptionError, match="string_stability does not take engine"):
        catalog.run("string_stability", tmp_path / "s", engine="sumo")
    assert not (tmp_path / "r").exists() and not (tmp_path / "s").exists()
    res = invoke(["experiment", "robustness", "--seeds", "0-4", "--out", tmp_path / "r"])
    assert_one_line_error(res, "No such option '--seeds'")


def test_reproduce_names_options_an_experiment_does_not_take():
    from mixedplatoon.experiments import catalog
    from mixedplatoon.report.reproduce import REPRODUCE_DEFAULTS, not_applied_note

    opts = dict(REPRODUCE_DEFAULTS, engine="sumo", workers=2)
    kept, dropped = catalog.split_options("string_stability", opts)
    assert "engine" not in kept and "workers" not in kept and "controllers" in kept
    note = not_applied_note("string_stability", dropped)
    assert "engine sumo" in note and "workers 2" in note and "string_stability" in note
    # defaults that do not apply are not worth a note
    _, dropped = catalog.split_options("string_stability", REPRODUCE_DEFAULTS)
    assert not_applied_note("string_stability", dropped) is None


def test_vector_env_refuses_misspelt_keywords():
    import gymnasium as gym

    from mixedplatoon.env.leaders import synthetic_profiles
    from mixedplatoon.env.vector import ModuleVectorEnv

    leaders = synthetic_profiles(2, 300)
    with pytest.raises(TypeError, match="energy_wieght"):
        ModuleVectorEnv(num_envs=1, k=1, leaders=leaders, energy_wieght=0.0)
    with pytest.raises(TypeError):
        gym.make_vec("mixedplatoon/Module-v0", num_envs=1,
                     vectorization_mode="vector_entry_point", leaders=leaders, k=1,
                     rewrad_variant="v2")


def test_a_controller_that_fails_to_build_stops_the_study_unless_skip_missing(tmp_path):
    from mixedplatoon.controllers import registry

    def corrupt(**_):
        from mixedplatoon.controllers.rl import ModuleError

        raise ModuleError("M1.safetensors: corrupt header")

    registry.register("test-corrupt", corrupt, replace=True)
    try:
        res = invoke(["experiment", "two-vehicle", "--out", tmp_path / "a", "--max-leaders", "1",
                      "--controllers", "ctg,test-corrupt"])
        assert_one_line_error(res, "test-corrupt", "corrupt header", "--skip-missing")
        assert not (tmp_path / "a").exists()
        res = invoke(["experiment", "two-vehicle", "--out", tmp_path / "b", "--max-leaders", "1",
                      "--controllers", "ctg,test-corrupt", "--skip-missing"])
        assert res.exit_code == 0, res.output
        assert "note: skipped test-corrupt" in res.output
        res = json.loads((tmp_path / "b" / "metrics.json").read_text())
        assert "test-corrupt" in res["skipped"]
    finally:
        registry.CONTROLLERS.pop("test-corrupt", None)


# ------------------------------------------------------------- silently adjusted inputs: noted
def test_topology_with_separators_is_noted(tmp_path):
    res = invoke(["simulate", "--topology", "0 1", "--leader", "synthetic:brake", "--duration",
                  "5", "--out", tmp_path, "--no-figures"])
    assert res.exit_code == 0, res.output
    assert "note: --topology '0 1' read as 01 (2 followers)" in res.output
    assert json.loads((tmp_path / "metrics.json").read_text())["topology"] == "01"


def test_delay_is_in_seconds_and_checked(tmp_path):
    base = ["simulate", "--topology", "01", "--leader", "synthetic:brake", "--duration", "20",
            "--no-figures"]
    res = invoke([*base, "--out", tmp_path / "a", "--delay", "0.3"])
    assert res.exit_code == 0, res.output
    opts = json.loads((tmp_path / "a" / "metrics.json").read_text())["options"]
    assert opts["v2x_delay_s"] == 0.3 and opts["v2x_delay_steps"] == 3
    assert_one_line_error(invoke([*base, "--out", tmp_path / "b", "--delay", "0.25"]),
                          "not a whole number of 0.1 s steps")
    assert_one_line_error(invoke([*base, "--out", tmp_path / "c", "--delay", "500"]),
                          "not shorter than the 20.0 s simulated")
    res = invoke([*base, "--out", tmp_path / "d", "--delay", "3"])
    assert res.exit_code == 0 and "note: --delay 3 s is a very long V2X delay" in res.output


def test_duration_longer_than_a_data_leader_is_noted(tmp_path):
    from mixedplatoon.data import heldout_leaders

    leader = heldout_leaders(30.0)[0]
    res = invoke(["simulate", "--topology", "0", "--leader", leader.id, "--duration", "10000",
                  "--controllers", "ctg", "--out", tmp_path, "--no-figures"])
    assert res.exit_code == 0, res.output
    assert f"lasts {leader.duration_s:.1f} s < --duration 10000 s; using all of it" in res.output


def test_missing_netconvert_is_named(tmp_path, monkeypatch):
    pytest.importorskip("libsumo")
    from mixedplatoon.engines import sumo

    monkeypatch.delenv("SUMO_HOME", raising=False)
    monkeypatch.setitem(sys.modules, "sumo", None)  # no eclipse-sumo wheel binaries
    monkeypatch.setattr(sys, "executable", str(tmp_path / "bin" / "python"))
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(sumo.SumoNotAvailableError, match="netconvert"):
        sumo.require_sumo()
    res = invoke(["simulate", "--topology", "01", "--leader", "synthetic:brake", "--engine",
                  "sumo", "--out", tmp_path / "o"])
    assert_one_line_error(res, "netconvert", "mixedplatoon[sumo]")
    assert not (tmp_path / "o").exists()


def test_no_argparse_entry_points_in_the_package():
    from pathlib import Path

    import mixedplatoon

    root = Path(mixedplatoon.__file__).parent
    offenders = [str(p.relative_to(root)) for p in root.rglob("*.py")
                 if "import argparse" in p.read_text(encoding="utf-8")
                 or (p.name != "__main__.py" and 'if __name__ == "__main__"' in
                     p.read_text(encoding="utf-8") and p.parent.name not in ("devtools",))]
    assert offenders == [] or offenders == ["cli.py"], offenders


def test_no_machine_paths_in_the_repository():
    """Docs and docstrings show commands as a user types them, never one machine's paths."""
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    try:
        files = subprocess.run(["git", "ls-files"], cwd=root, capture_output=True, text=True,
                               check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    here = Path(__file__).name
    machine = ("/work/", "/home/", "/tmp/", "/root/")
    found = [f"{f}: {m}" for f in files if not f.endswith(here)
             and (root / f).suffix in (".py", ".md", ".toml", ".txt", "")
             and (root / f).is_file()
             for m in machine if m in (root / f).read_text(encoding="utf-8", errors="ignore")]
    assert found == []


def test_one_vocabulary_in_the_help():
    names = ["simulate", "evaluate", "train", "reproduce", "experiment penetration",
             "experiment orders", "experiment robustness", "experiment string-stability",
             "experiment two-vehicle", "robustness", "string-stability"]
    helps = {}
    for name in names:
        res = invoke([*name.split(), "--help"])
        assert res.exit_code == 0, res.output
        helps[name] = " ".join(res.output.split())
    for name, text in helps.items():
        if name != "train":  # controllers are chosen one way wherever they are chosen
            assert "--controllers" in text, name
        assert "--with-safety" not in text and "--baseline " not in text and "safe-" not in text
    assert "--cav-controller" in helps["simulate"]  # kept as an alias
    assert "--train-seed" in helps["train"] and "--train-seeds" in helps["train"]
    assert "--noise-seed" in helps["simulate"] and "--noise-seed" in helps["robustness"]
    assert "--topology-seed" in helps["experiment penetration"]
    assert "--topology-seeds" in helps["experiment orders"]
    assert "--delay FLOAT RANGE CAV V2X/observation delay (s)" in helps["simulate"]
    assert "--safety" in helps["string-stability"] and "--safety" in helps["robustness"]
    assert helps["robustness"] == helps["experiment robustness"].replace(
        "experiment robustness", "robustness")
    assert "data formats" not in helps["evaluate"] and "data check" in helps["evaluate"]
    top = " ".join(invoke(["--help"]).output.split())
    assert "summary, list, export, check" in top


def test_seed_aliases_give_the_same_run(tmp_path):
    base = ["simulate", "--topology", "0", "--leader", "synthetic:brake", "--duration", "10",
            "--noise", "0.3", "--no-figures"]
    a = invoke([*base, "--noise-seed", "3", "--out", tmp_path / "a"])
    b = invoke([*base, "--seed", "3", "--out", tmp_path / "b"])
    c = invoke([*base, "--noise-seed", "4", "--out", tmp_path / "c"])
    assert a.exit_code == b.exit_code == c.exit_code == 0, a.output
    ra, rb, rc = (json.loads((tmp_path / x / "metrics.json").read_text())["platoon"]
                  for x in "abc")
    assert ra == rb and ra != rc


def test_safety_suffix_is_one_vocabulary(tmp_path):
    from mixedplatoon.controllers.registry import make_controller
    from mixedplatoon.controllers.safety import SafetyFilter

    c = make_controller("ctg+safety")
    assert isinstance(c, SafetyFilter) and c.name == "ctg+safety"
    res = invoke(["simulate", "--topology", "00", "--leader", "synthetic:brake", "--duration",
                  "10", "--controllers", "ctg+safety", "--out", tmp_path / "s", "--no-figures"])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "s" / "metrics.json").read_text())["controller"] == "ctg+safety"
    res = invoke(["experiment", "two-vehicle", "--controllers", "ctg,ctg+safety",
                  "--max-leaders", "1", "--out", tmp_path / "t"])
    assert res.exit_code == 0, res.output
    rows = json.loads((tmp_path / "t" / "metrics.json").read_text())["table"]
    assert {"ctg", "ctg+safety"} <= {r.get("controller") for r in rows}


def test_tune_baselines_is_a_cli_command(tmp_path):
    out = tmp_path / "tune.json"
    res = invoke(["tune-baselines", "--controllers", "ctg", "--max-leaders", "1",
                  "--no-robust", "--no-heldout-check", "--out", out])
    assert res.exit_code == 0, res.output
    assert "ctg: tuned k_s=" in res.output and "tune-baselines: done" in res.output
    data = json.loads(out.read_text())
    assert data["split"] == "train" and list(data["baselines"]) == ["ctg"]
    assert_one_line_error(invoke(["tune-baselines", "--controllers", "mpc"]), "ctg and ctg-ff")


def test_data_build_slice_is_a_cli_command(tmp_path):
    res = invoke(["data", "build-slice", tmp_path, "--out", tmp_path / "o"])
    assert_one_line_error(res, "no i80_0400_0415")  # an empty folder: named, nothing built
    assert not (tmp_path / "o").exists()
    res = invoke(["data", "--help"])
    assert "build-slice" in res.output and "check" in res.output
