"""The typed Python API: same numbers as the commands, frozen results, mypy --strict, and the
documented example run verbatim."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

import mixedplatoon as mp

REPO = Path(__file__).resolve().parents[1]
LEADERS = "A:1003-996,A:1014-1003"


def test_import_is_light():
    code = ("import sys, mixedplatoon; "
            "print(sorted(m for m in ('numpy', 'pandas', 'mixedplatoon.api') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"PYTHONPATH": str(REPO / "src")}, check=True)
    assert out.stdout.strip() == "[]"
    assert mp.simulate is mp.api.simulate  # imported on first use


def test_simulate_equals_the_command(tmp_path):
    from mixedplatoon.commands.simulate import command

    args = ["--topology", "0110", "--leader", "synthetic:sine?period=15&amplitude=2",
            "--controllers", "ctg-ff", "--duration", "30", "--no-figures"]
    res = CliRunner().invoke(command, [*args, "--out", str(tmp_path)], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    cli = json.loads((tmp_path / "metrics.json").read_text())
    run = mp.simulate("0110", "synthetic:sine?period=15&amplitude=2", "ctg-ff", duration_s=30)
    assert run.to_dict() == cli
    assert [v.role for v in run.vehicles] == ["leader", "cav", "hdv", "hdv", "cav"]
    assert run.vehicles[4].running_cost == cli["vehicles"][4]["running_cost"]
    frame = run.to_frame()
    assert list(frame["index"]) == [0, 1, 2, 3, 4]
    assert frame.loc[4, "fuel_ml_per_s"] == cli["vehicles"][4]["fuel_ml_per_s"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        run.controller = "acc"  # type: ignore[misc]


def test_evaluate_module_and_controller(registry_state):
    from mixedplatoon.evaluation import evaluate_module

    ev = mp.evaluate(1, leaders=LEADERS, baselines=["ctg-ff"])
    raw = evaluate_module(1, "cooperative", LEADERS, ["ctg-ff"], limits=False, progress=False)
    assert ev.main == "module" and ev.k == 1
    assert dict(ev.module.platoon) == raw["platoon"]
    assert set(ev.baselines) == set(raw["baselines"]) == {"ctg-ff", "ctg", "field"}
    assert ev.vehicles[-1].dampening_ratio == raw["vehicles"][-1]["dampening_ratio"]
    # a controller as the evaluated one: its section is the baseline of the same run
    ev2 = mp.evaluate("ctg-ff", leaders=LEADERS, k=1)
    assert ev2.main == "ctg-ff" and ev2.section == ev.baselines["ctg-ff"]
    assert set(ev.to_frame()["section"]) == {"module", "ctg-ff", "ctg", "field"}


def test_errors_are_api_errors():
    with pytest.raises(mp.ApiError, match="only 0 .CAV. and 1 .HDV."):
        mp.simulate("0x1", "synthetic:brake")
    with pytest.raises(mp.ApiError, match="unknown CAV controller 'nope'"):
        mp.simulate("01", "synthetic:brake", "nope")
    with pytest.raises(mp.ApiError, match="no shipped pair"):
        mp.load_leaders("A:1-2")


def test_listings():
    assert {"rl", "ctg", "mpc"} <= {r.name for r in mp.controller_records()}
    assert "gipps" in mp.hdv_models() and "idm" in mp.hdv_models()
    assert len(mp.load_leaders(LEADERS)) == 2


def test_mypy_strict_on_the_api():
    out = subprocess.run([sys.executable, "-m", "mypy", "--strict", "src/mixedplatoon/api"],
                         cwd=REPO, capture_output=True, text=True,
                         env={"PYTHONPATH": str(REPO / "src"), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_documented_example_runs(registry_state, capsys):
    text = (REPO / "docs" / "own-controller.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 1 and len(blocks[0].strip().splitlines()) <= 12
    exec(compile(blocks[0], "docs/own-controller.md", "exec"), {})
    printed = capsys.readouterr().out.splitlines()
    assert printed[1].startswith("my-ctg ")
    defaults = ['rl', 'rl0', 'ctg', 'ctg-ff', 'acc', 'cacc', 'mpc', 'lcc']
    assert printed[2] == str(defaults) + " " + str(mp.hdv_models())


def test_a_passed_object_never_replaces_the_registered_controller(registry_state):
    """A tuned DeepLCC passed to simulate runs as 'deep-lcc-object'; 'deep-lcc' stays the
    registered default for later calls (it once became the passed object, silently)."""
    from mixedplatoon.controllers.deep_lcc import DeepLCC
    from mixedplatoon.controllers.record import ControllerRecord
    from mixedplatoon.controllers.registry import make_controller

    tuned = DeepLCC(a_max_mps2=0.5, closed_form=False)
    run = mp.simulate("01111", "A:1003-996", tuned, duration_s=1.0)
    assert run.controller == "deep-lcc-object"
    fresh = make_controller("deep-lcc")
    assert fresh is not tuned and fresh.closed_form and fresh.a_max_mps2 > 0.5
    again = mp.simulate("01111", "A:1003-996", DeepLCC(a_max_mps2=0.4), duration_s=1.0)
    assert again.controller == "deep-lcc-object"  # the earlier passed object is replaced
    with pytest.raises(mp.ApiError, match="'ctg'.*taken by a registered controller"):
        mp.simulate("0", "A:1003-996", ControllerRecord("ctg", lambda **_: tuned, "x"))
