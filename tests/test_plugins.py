"""Controller records and plugins: register(), the entry-point group, controllers given on the
command line as file.py:factory / package.module:factory, a throwaway controller and a
throwaway HDV model run through `evaluate`, an experiment and the report, and the rule that no
code outside a plugin's own file tests a plugin's name."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib.metadata import EntryPoint
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mixedplatoon.controllers import registry as R
from mixedplatoon.controllers.linear import ConstantTimeGap
from mixedplatoon.controllers.record import ControllerRecord, UnknownControllerError
from mixedplatoon.physics.rollout import Observation

REPO = Path(__file__).resolve().parents[1]
EXAMPLE_SRC = REPO / "examples" / "my_controller" / "src"
EXAMPLE_FILE = EXAMPLE_SRC / "my_controller" / "controller.py"
LEADERS = "A:1003-996,A:1014-1003,A:1026-1014,A:1092-1080"


def _ctg_tuned(**kw):
    return ConstantTimeGap(spacing_gain=R.CTG_TUNED_GAINS[0], speed_gain=R.CTG_TUNED_GAINS[1],
                           name="throwaway", **kw)


def _cli(*args, extra_path=()):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "src"), *map(str, extra_path)])
    return subprocess.run([sys.executable, "-m", "mixedplatoon", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=300)


# ------------------------------------------------------------------------------ records
def test_builtin_records_keep_the_former_lists():
    # the experiments' former DEFAULT_CONTROLLERS (with lcc) and SUBSYSTEM_CONTROLLERS
    assert R.default_controllers() == ("rl", "rl0", "ctg", "ctg-ff", "acc", "cacc", "mpc",
                                       "lcc")
    builtin = [r for r in R.records() if r.origin == "built-in"]
    assert {r.name for r in builtin if r.scope == "per-subsystem"} == {"mpc", "rl", "rl0"}
    assert [r.name for r in builtin if r.cost == "slow"] == ["mpc", "deep-lcc"]
    assert R.is_slow("mpc+safety") and not R.is_slow("ctg") and not R.is_slow("idm")
    assert {r.name for r in R.records()} == set(R.CONTROLLERS)
    assert "mpc: receding-horizon QP" in R.describe()


def test_old_register_signature_and_direct_entries(registry_state):
    factory = _ctg_tuned
    rec = R.register("Old-Style", factory, "the old way", uses_strategy=True)
    assert rec.name == "old-style" and rec.scope == "per-subsystem"
    assert R.CONTROLLERS["old-style"] == (factory, "the old way")
    assert R.uses_strategy("old-style") and "old-style" in R.controller_names()
    with pytest.raises(ValueError, match="already registered"):
        R.register("old-style", factory)
    # a controller written straight into CONTROLLERS gets default properties
    R.CONTROLLERS["direct"] = (factory, "in the dict literal")
    assert R.record("direct") == ControllerRecord("direct", factory, "in the dict literal")
    assert "direct" not in R.default_controllers()
    with pytest.raises(ValueError, match="scope"):
        ControllerRecord("bad", factory, scope="per-platoon")  # type: ignore[arg-type]


def test_in_defaults_record_joins_the_experiment_defaults(registry_state):
    from mixedplatoon.experiments.common import check_controllers

    R.register(ControllerRecord("throwaway-default", _ctg_tuned, in_defaults=True))
    assert check_controllers(None) == ("rl", "rl0", "ctg", "ctg-ff", "acc", "cacc", "mpc",
                                       "lcc", "throwaway-default")


# ------------------------------------------------------------------- through evaluate / run
def test_throwaway_controller_through_evaluate(registry_state):
    from mixedplatoon.evaluation import evaluate_module

    # the same law as ctg under another name: its section must equal ctg's
    R.register(ControllerRecord("throwaway-ctg", _ctg_tuned, "ctg again"))
    res = evaluate_module(1, leaders=LEADERS, baselines=["throwaway-ctg"], limits=False,
                          progress=False)
    mine, ctg = res["baselines"]["throwaway-ctg"], res["baselines"]["ctg"]
    assert mine["label"] == "throwaway-ctg" and mine["requested"] and mine["n_leaders"] == 4
    assert mine["platoon"] == ctg["platoon"]
    assert mine["platoon"] != res["platoon"]  # and not the module's numbers


def test_throwaway_controllers_through_an_experiment(registry_state, tmp_path):
    from mixedplatoon.experiments import two_vehicle

    R.register(ControllerRecord("throwaway-fast", _ctg_tuned))
    R.register(ControllerRecord("throwaway-slow", _ctg_tuned, cost="slow"))
    res = two_vehicle.run(tmp_path, quick=True, controllers="throwaway-fast,throwaway-slow",
                          max_leaders=4)
    rows = {r["controller"]: r for r in res["table"]}
    assert rows["throwaway-fast"]["n_platoons"] == 4
    # cost class slow: the MPC's budget of quick runs (1 leader) without naming the MPC
    from mixedplatoon.experiments.common import MPC_LEADERS

    assert MPC_LEADERS[(True, False)] == 1
    assert rows["throwaway-slow"]["n_platoons"] == 1
    assert any(n.startswith("throwaway-slow runs on the first 1 of 4 leaders")
               for n in res["notes"])
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert {"throwaway-fast", "throwaway-slow"} <= {r["controller"] for r in written["table"]}
    import pandas as pd

    vehicles = pd.read_csv(tmp_path / "two_vehicle_vehicles.csv")
    assert {"throwaway-fast", "throwaway-slow"} <= set(vehicles["controller"])


# ------------------------------------------------------------------------- entry points
def test_entry_point_of_the_example_package(registry_state, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE_SRC))
    R.controller_names()  # discovery done: an installed copy of the example (CI installs it)
    R.CONTROLLERS.pop("my-gap", None)  # is set aside here and restored by registry_state
    R.RECORDS.pop("my-gap", None)
    ep = EntryPoint(name="my-gap", value="my_controller:RECORD", group=R.ENTRY_POINT_GROUP)
    rec = R.load_entry_point(ep)
    assert rec is not None and rec.name == "my-gap" and rec.origin.startswith("plugin ")
    assert rec.spacing.startswith("constant time gap 1.2 s")
    ctrl = R.make_controller("my-gap", strategy="cooperative")  # per-vehicle: strategy dropped
    assert type(ctrl).__name__ == "ClippedTimeGap"


def test_discovery_reads_the_group_and_reports_broken_plugins(registry_state, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE_SRC))
    eps = [EntryPoint("my-factory", "my_controller:make", R.ENTRY_POINT_GROUP),
           EntryPoint("broken", "no_such_module_here:make", R.ENTRY_POINT_GROUP),
           EntryPoint("ctg", "my_controller:make", R.ENTRY_POINT_GROUP)]
    seen = []

    def fake_entry_points(group):
        seen.append(group)
        return eps

    import importlib.metadata

    monkeypatch.setattr(importlib.metadata, "entry_points", fake_entry_points)
    R._discovered = False
    assert "my-factory" in R.controller_names()
    assert seen == ["mixedplatoon.controllers"]
    assert R.record("my-factory").description.startswith("The factory mixedplatoon calls")
    assert R.record("ctg").origin == "built-in"  # a plugin cannot take a built-in name
    with pytest.raises(UnknownControllerError, match="could not be loaded.*no_such_module"):
        R.make_controller("broken")


# ----------------------------------------------------------------- the example controller
def test_example_controller_law_by_hand():
    sys.path.insert(0, str(EXAMPLE_SRC))
    try:
        from my_controller import make
    finally:
        sys.path.remove(str(EXAMPLE_SRC))
    nan = np.nan
    speed = np.array([[20.0, 18.0, 10.0]])
    gap = np.array([[nan, 30.0, 5.0]])
    dv = np.array([[nan, 2.0, -4.0]])
    obs = Observation(0, np.zeros((1, 3)), speed, np.zeros((1, 3)), gap + 5, gap, dv, dv)
    a = make()(obs)
    # 0.1 (30 - 2 - 1.2 * 18) + 0.5 * 2 = 1.64 -> 1.5 (bound); 0.1 (5 - 2 - 12) - 2 = -2.9
    np.testing.assert_allclose(a, [[0.0, 1.5, -2.9]])


def test_file_factory_from_the_simulate_cli_equals_a_registered_one(registry_state, tmp_path):
    from mixedplatoon.commands.simulate import command

    args = ["--topology", "010", "--leader", "synthetic:brake", "--duration", "20",
            "--no-figures"]
    res = _cli("simulate", *args, "--controllers", f"{EXAMPLE_FILE.relative_to(REPO)}:make",
               "--out", str(tmp_path / "file"))
    assert res.returncode == 0, res.stderr
    sys.path.insert(0, str(EXAMPLE_SRC))
    try:
        from my_controller import make
    finally:
        sys.path.remove(str(EXAMPLE_SRC))
    R.register("example-gap", make)
    out = CliRunner().invoke(command, [*args, "--controllers", "example-gap", "--out",
                                       str(tmp_path / "reg")], catch_exceptions=False)
    assert out.exit_code == 0, out.output
    a, b = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("file", "reg"))
    assert a["controller"].endswith("controller.py:make")
    assert a["vehicles"] == b["vehicles"] and a["platoon"] == b["platoon"]
    ctg = CliRunner().invoke(command, [*args, "--controllers", "ctg", "--out",
                                       str(tmp_path / "ctg")], catch_exceptions=False)
    assert ctg.exit_code == 0
    c = json.loads((tmp_path / "ctg" / "metrics.json").read_text())
    assert c["vehicles"] != a["vehicles"]  # the file's law, not a default


@pytest.mark.parametrize(("spec", "message"), [
    ("nowhere/ctl.py:make", "no file nowhere/ctl.py"),
    (f"{EXAMPLE_FILE.relative_to(REPO)}:nothing", "has no 'nothing'"),
    (f"{EXAMPLE_FILE.relative_to(REPO)}:np", "not a controller factory"),
    ("no_such_module_xyz:make", "cannot import module 'no_such_module_xyz'"),
    ("my_policy.onnx", "my_policy.onnx: no such file"),
])
def test_bad_user_controllers_are_one_line_errors(registry_state, spec, message):
    from mixedplatoon.commands.simulate import command

    res = CliRunner().invoke(command, ["--topology", "0", "--leader", "synthetic:brake",
                                       "--controllers", spec, "--out", "unused"])
    assert res.exit_code == 2
    assert message in res.output and "Traceback" not in res.output


def test_factory_returning_no_controller(registry_state, tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def make(**options):\n    return 42\n")
    with pytest.raises(UnknownControllerError, match="returned int, not a controller"):
        R.make_controller(f"{bad}:make")


def test_evaluate_cli_with_package_module_factory(tmp_path):
    res = _cli("evaluate", "--module", "1", "--controllers", "my_controller:make", "--leaders",
               LEADERS, "--no-limits", "--out", str(tmp_path), extra_path=[EXAMPLE_SRC])
    assert res.returncode == 0, res.stderr
    assert "my_controller:make" in res.stdout
    sec = json.loads((tmp_path / "baseline_my_controller_make.json").read_text())
    assert sec["label"] == "my_controller:make" and sec["n_leaders"] == 4
    bad = _cli("evaluate", "--module", "1", "--controllers", "nope", "--leaders", LEADERS,
               "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "unknown baseline 'nope'" in bad.stderr


# --------------------------------------------------------------------------- HDV models
@pytest.fixture
def hdv_state():
    from mixedplatoon.physics.hdv import registry as H

    saved = (dict(H.MODELS), dict(H.HDV_PLUGIN_ERRORS), H._hdv_discovered)
    yield H
    H.MODELS.clear()
    H.MODELS.update(saved[0])
    H.HDV_PLUGIN_ERRORS.clear()
    H.HDV_PLUGIN_ERRORS.update(saved[1])
    H._hdv_discovered = saved[2]


def _idm_clone(H):
    """A throwaway HDV model: IDM's equations under another parameter type and name."""
    from dataclasses import asdict, dataclass, replace

    from mixedplatoon.physics.hdv import idm as idm_model
    from mixedplatoon.physics.idm import IDMParams, idm_preset

    @dataclass(frozen=True)
    class CloneParams(IDMParams):
        pass

    base = idm_preset("treiber2000")
    clone = CloneParams(**asdict(base))
    # IDM's record under another name and parameter type: the same equations, equilibrium
    # fallback and engine kernel (the record carries them), its own named sets
    model = replace(idm_model.RECORD, name="idm-clone", params_type=CloneParams,
                    literature={"treiber2000": clone}, title="IDM again", label="IDM clone",
                    named_set=None, preset_names=(), bare_presets=())
    return model, base, clone


def test_throwaway_hdv_model_through_simulate_and_evaluate(hdv_state):
    import mixedplatoon as mp
    from mixedplatoon.evaluation import evaluate_module

    H = hdv_state
    model, base, clone = _idm_clone(H)
    H.register_hdv_model(model)
    assert mp.hdv_models()[-1] == "idm-clone"
    with pytest.raises(ValueError, match="already registered"):
        H.register_hdv_model(model)
    a = mp.simulate("0110", "synthetic:brake", "ctg", hdv_model="idm-clone",
                    hdv_params="treiber2000", duration_s=20)
    b = mp.simulate("0110", "synthetic:brake", "ctg", hdv_model="idm",
                    hdv_params="treiber2000", duration_s=20)
    assert a.hdv_model == "idm-clone" and b.hdv_model == "idm"
    assert a.vehicles == b.vehicles  # the same equations, so the same numbers
    mine = evaluate_module(1, leaders=LEADERS, baselines=["hdv"], hdv=clone, limits=False,
                           progress=False)["baselines"]["hdv"]
    ref = evaluate_module(1, leaders=LEADERS, baselines=["hdv"], hdv=base, limits=False,
                          progress=False)["baselines"]["hdv"]
    assert mine["platoon"] == ref["platoon"] and mine["n_leaders"] == 4


def test_hdv_model_entry_points(hdv_state, monkeypatch):
    import importlib.metadata

    H = hdv_state
    model, _, clone = _idm_clone(H)

    class FakeEntryPoint:
        def __init__(self, name, obj):
            self.name, self.value, self._obj = name, f"fake:{name}", obj

        def load(self):
            if isinstance(self._obj, Exception):
                raise self._obj
            return self._obj

    eps = [FakeEntryPoint("clone-plugin", model), FakeEntryPoint("broken", ImportError("x"))]
    monkeypatch.setattr(importlib.metadata, "entry_points",
                        lambda group: eps if group == "mixedplatoon.hdv_models" else [])
    H._hdv_discovered = False
    assert H.model_of(clone).name == "clone-plugin"
    assert H.resolve_hdv("clone-plugin:treiber2000") is clone
    with pytest.raises(ValueError, match="could not be loaded: ImportError"):
        H.get_model("broken")


def test_throwaway_controller_and_hdv_model_through_evaluate_an_experiment_and_the_report(
        registry_state, hdv_state, tmp_path):
    """Both plugins at once, each registered in one call: `evaluate` runs them, the two-vehicle
    experiment tables them (the throwaway model drives its all-HDV platoon) and the report
    renders that experiment's result with both named."""
    from mixedplatoon.evaluation import evaluate_module
    from mixedplatoon.experiments import two_vehicle
    from mixedplatoon.report.page import render
    from mixedplatoon.report.reproduce import run_experiment

    H = hdv_state
    model, base, clone = _idm_clone(H)
    H.register_hdv_model(model)
    R.register(ControllerRecord("throwaway-ctg", _ctg_tuned, "ctg again"))
    res = evaluate_module(1, leaders=LEADERS, baselines=["throwaway-ctg", "hdv"], hdv=clone,
                          limits=False, progress=False)
    mine, ctg = res["baselines"]["throwaway-ctg"], res["baselines"]["ctg"]
    assert mine["platoon"] == ctg["platoon"] and mine["n_leaders"] == 4
    ref = evaluate_module(1, leaders=LEADERS, baselines=["hdv"], hdv=base, limits=False,
                          progress=False)["baselines"]["hdv"]
    assert res["baselines"]["hdv"]["platoon"] == ref["platoon"]  # IDM's numbers, new name

    # the experiment as `reproduce` runs it (report.reproduce.run_experiment records the HDV)
    exp, state, _ = run_experiment("two_vehicle", str(tmp_path / "two"), {
        "quick": True, "controllers": "throwaway-ctg", "max_leaders": 4,
        "hdv": "idm-clone:treiber2000"})
    assert state == "ok", exp
    rows = {r["controller"]: r for r in exp["table"]}
    assert rows["throwaway-ctg"]["n_platoons"] == 4 and "hdv" in rows
    legacy = two_vehicle.run(tmp_path / "idm", quick=True, controllers="throwaway-ctg",
                             max_leaders=4, hdv="idm:treiber2000")
    assert {k: v for k, v in rows["hdv"].items() if k != "label"} == \
        {k: v for k, v in {r["controller"]: r for r in legacy["table"]}["hdv"].items()
         if k != "label"}

    page = render({"two_vehicle": exp}, tmp_path, {"quick": True, "engine": "internal"})
    assert "<td>throwaway-ctg</td>" in page
    assert "IDM clone, reaction time" not in page  # IDM has no reaction time
    assert "IDM clone (idm-clone:treiber2000)" in page  # the HDV model named by its record


# ------------------------------------------------------------ no plugin names outside plugins
SRC = REPO / "src" / "mixedplatoon"
# Where a registered name may stand as a string literal outside its plugin's own file and the
# registrations (controllers/registry.py, physics/hdv/registry.py): a name that is data (a
# chosen reference, a label of stored results), not a test that gives a plugin its behaviour.
ALLOWED_NAME_LITERALS = {
    ("baselines.py", "ctg"): "the tuner of the two linear laws: their gain grids",
    ("baselines.py", "ctg-ff"): "the tuner of the two linear laws: their gain grids",
        ("commands/calibrate.py", "idm"): "the `calibrate idm` subcommand: IDM's pooled fit",
    ("controllers/linear.py", "acc"): "acc-simple's class labels its runs 'acc' (the law of acc)",
    ("commands/simulate.py", "idm"): "simulate's historic --idm option (IDM presets)",
    ("evaluation/inputs.py", "idm"): "evaluate's calibrated-IDM reference platoon row",
    ("evaluation/simulation.py", "idm"): "simulate's IDM HDVs fall back to a named preset "
                                         "when the calibrated file is missing",
    ("evaluation/inputs.py", "ctg"): "the baseline evaluate's targets are stated against",
    ("experiments/common.py", "idm"): "the all-HDV row's label in stored results of old runs",
    ("experiments/limits.py", "ctg-ff"): "the limits' linear laws are ctg-ff's family",
    ("experiments/limits.py", "ctg"): "any CAV law: it only sets the initial state",
    ("experiments/robustness/conditions.py", "idm"): "robustness's HDV reference is IDM",
    ("experiments/string_stability/sweep.py", "idm"): "the sweeps' HDV platoon is IDM "
                                                       "(its linear theory is IDM's)",
    ("extras.py", "rl"): "the pip extra [rl], not the controller",
    ("report/layout.py", "rl"): "a word of column names (classical_beats_rl)",
    ("train/warmstart.py", "ctg-ff"): "the warm start's teacher is ctg-ff's law",
}
REGISTRATIONS = ("controllers/registry.py", "physics/hdv/registry.py")


def _docstrings(tree) -> set[int]:
    import ast

    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def name_literals(source: str, names) -> list[tuple[int, str]]:
    """(line, name) of every string literal equal to one of ``names`` (docstrings left out:
    prose may name a plugin)."""
    import ast

    tree = ast.parse(source)
    docs = _docstrings(tree)
    return sorted((node.lineno, node.value) for node in ast.walk(tree)
                  if isinstance(node, ast.Constant) and isinstance(node.value, str)
                  and id(node) not in docs and node.value in names)


def _own_files() -> dict[str, set[str]]:
    """Plugin name -> the source files that are its own (its controller's or model's classes
    and factory functions), relative to src/mixedplatoon."""
    import inspect

    from mixedplatoon.physics.hdv import registry as H

    def rel(obj) -> str | None:
        try:
            path = Path(inspect.getfile(obj)).resolve()
        except TypeError:
            return None
        return path.relative_to(SRC).as_posix() if SRC in path.parents else None

    own: dict[str, set[str]] = {}
    for rec in R.records():
        if rec.origin != "built-in":
            continue
        files = {rel(rec.factory)}
        try:  # the class the factory builds (the registry's factories are small lambdas)
            files.add(rel(type(R.make_controller(rec.name))))
        except Exception:  # noqa: BLE001 - a controller that needs files still has its factory
            pass
        own[rec.name] = {f for f in files if f}
    for name in H.hdv_model_names():
        m = H.get_model(name)
        own[name] = {f for f in (rel(m.params_type), rel(m.stepper)) if f}
    return own


def test_name_literal_scan_finds_a_name_test():
    # the scan can fail: a name compared in code is found, a docstring naming it is not
    source = '''"""Runs mpc."""\n\ndef f(name):\n    """mpc here."""\n    return name == "mpc"\n'''
    assert name_literals(source, {"mpc"}) == [(5, "mpc")]
    assert name_literals("x = 'mpc+safety'\n", {"mpc"}) == []


def test_no_plugin_name_outside_the_plugins_own_file_and_its_registration():
    """Lists and per-plugin behaviour come from the records (controllers.record,
    physics.hdv.base.HDVModel): no string literal equal to a registered controller or HDV model
    name outside that plugin's own file, the two registrations and ALLOWED_NAME_LITERALS."""
    own = _own_files()
    names = set(own)
    found = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).as_posix()
        if rel in REGISTRATIONS:
            continue
        for line, name in name_literals(path.read_text(), names):
            if rel in own[name] or (rel, name) in ALLOWED_NAME_LITERALS:
                continue
            found.append(f"{rel}:{line}: {name!r}")
    assert not found, ("plugin names tested outside their plugin (read a record property "
                       "instead):\n" + "\n".join(found))
    used = {(p, n) for p, n in ALLOWED_NAME_LITERALS
            if any(n == v for _, v in name_literals((SRC / p).read_text(), names))}
    assert used == set(ALLOWED_NAME_LITERALS)  # no stale exception


# IDM by design: its pooled fit, and the string-stability sweeps whose linear theory is IDM's
ALLOWED_PARAMS_CHECKS = ("calibration/pooled_idm.py", "experiments/string_stability/sweep.py",
                         "experiments/string_stability/theory.py")


def params_type_checks(source: str, class_names) -> list[int]:
    """Lines of isinstance(x, C) / type(x) is C with C one of ``class_names``."""
    import ast

    lines = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "isinstance":
            kinds = node.args[1:2]
            if kinds and isinstance(kinds[0], ast.Tuple):
                kinds = kinds[0].elts
            if any(getattr(k, "id", getattr(k, "attr", None)) in class_names for k in kinds):
                lines.append(node.lineno)
        elif isinstance(node, ast.Compare) and any(isinstance(o, ast.Is) for o in node.ops):
            if any(getattr(c, "id", getattr(c, "attr", None)) in class_names
                   for c in node.comparators):
                lines.append(node.lineno)
    return sorted(lines)


def test_no_hdv_parameter_type_checks_outside_the_models_own_files():
    """Model behaviour (equilibrium, fallbacks, fit bounds, engine kernel) is read from the HDV
    model's record, never from isinstance on its parameter class."""
    from mixedplatoon.physics.hdv import registry as H

    assert params_type_checks("if isinstance(p, (int, FVDParams)):\n    pass\n",
                              {"FVDParams"}) == [1]  # the scan can fail
    models = [H.get_model(n) for n in H.hdv_model_names()]
    classes = {m.params_type.__name__ for m in models}
    homes = {Path(__import__(m.params_type.__module__, fromlist=["_"]).__file__).resolve()
             for m in models}
    found = [f"{path.relative_to(SRC).as_posix()}:{line}"
             for path in sorted(SRC.rglob("*.py"))
             if path.resolve() not in homes
             and path.relative_to(SRC).as_posix() not in ALLOWED_PARAMS_CHECKS
             for line in params_type_checks(path.read_text(), classes)]
    assert not found, "parameter-class checks outside the HDV models' files:\n" + "\n".join(found)
