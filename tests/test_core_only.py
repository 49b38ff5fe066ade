"""The core install (`pip install -e .`, no extras) runs the main job, and every command that
needs a missing extra says which one in one line with exit code 2.

In CI this module also runs in a second venv with only the core install
(MIXEDPLATOON_CORE_ONLY=1, set by .ci/run), where the extras are really absent. In the full
environment the extras are hidden from a subprocess (a None entry in sys.modules makes their
import fail as if they were not installed).
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

CORE_ONLY = os.environ.get("MIXEDPLATOON_CORE_ONLY") == "1"
EXTRA_MODULES = ("torch", "stable_baselines3", "libsumo", "sumolib", "sumo", "traci", "ray",
                 "onnx", "onnxruntime")
RUNNER = (
    "import sys\n"
    "for m in sys.argv[1].split(','):\n"
    "    if m: sys.modules[m] = None\n"
    "from mixedplatoon.cli import main\n"
    "sys.argv = ['mixedplatoon', *sys.argv[2:]]\n"
    "main()\n"
)


def mixedplatoon(*args, cwd=None) -> subprocess.CompletedProcess:
    """`mixedplatoon ARGS` in a fresh interpreter without any extra."""
    hidden = "" if CORE_ONLY else ",".join(EXTRA_MODULES)
    env = dict(os.environ, MPLBACKEND="Agg", MIXEDPLATOON_QUIET="1")
    return subprocess.run([sys.executable, "-c", RUNNER, hidden, *map(str, args)],
                          capture_output=True, text=True, env=env, cwd=cwd, timeout=600)


def test_the_extras_are_really_absent_in_the_core_venv():
    if not CORE_ONLY:
        pytest.skip("only in the core-only venv of .ci/run")
    import importlib.util

    present = [m for m in ("torch", "stable_baselines3", "libsumo", "ray", "onnxruntime")
               if importlib.util.find_spec(m) is not None]
    assert present == []


def test_reproduce_quick_two_vehicle_on_the_core_install(tmp_path):
    out = tmp_path / "report"
    r = mixedplatoon("reproduce", "--quick", "--only", "two-vehicle", "--out", out)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (out / "report.html").is_file() and (out / "two_vehicle" / "metrics.json").is_file()
    assert "Traceback" not in r.stderr


def test_simulate_on_the_core_install(tmp_path):
    r = mixedplatoon("simulate", "--topology", "0101", "--leader", "synthetic:brake",
                     "--controllers", "rl", "--out", tmp_path / "s", "--no-figures")
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "s" / "metrics.json").is_file()


def _one_line_error(r, *needles):
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("Error:")]
    assert len(errors) == 1, r.stderr
    for n in needles:
        assert n in errors[0], r.stderr


def test_train_names_the_rl_extra(tmp_path):
    r = mixedplatoon("train", "--module", "1", "--out", tmp_path / "t")
    _one_line_error(r, "`rl` extra", "pip install 'mixedplatoon[rl]'")
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize("argv", [
    ["simulate", "--topology", "01", "--leader", "synthetic:brake"],
    ["evaluate", "--module", "1"],
    ["robustness", "--quick"],
    ["experiment", "two-vehicle"],
    ["reproduce", "--quick"],
], ids=["simulate", "evaluate", "robustness", "experiment", "reproduce"])
def test_engine_sumo_names_the_sumo_extra_and_leaves_no_folder(tmp_path, argv):
    r = mixedplatoon(*argv, "--engine", "sumo", "--out", tmp_path / "o")
    _one_line_error(r, "mixedplatoon[sumo]")
    assert not (tmp_path / "o").exists()


def test_export_and_ray_name_their_extras(tmp_path):
    r = mixedplatoon("export", "--module", "1", "--out", tmp_path / "m.onnx")
    _one_line_error(r, "extra", "pip install 'mixedplatoon[")
    r = mixedplatoon("experiment", "penetration", "--quick", "--max-leaders", "1",
                     "--controllers", "ctg", "--ray-address", "local", "--out", tmp_path / "p")
    _one_line_error(r, "`ray` extra")
