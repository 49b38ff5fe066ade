"""The command line is a layer over the typed API (docs/development.md, "The command line over
the API"): every command module reads options, calls mixedplatoon.api, prints and writes files;
the API imports nothing of the command line; and a command's metrics.json is the API's
result for the same inputs."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from mixedplatoon.devtools import layers as L

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "mixedplatoon"
COMMANDS = PACKAGE / "commands"
# the commands' own helpers: shared options and the one-line errors (no command of their own)
HELPERS = ("__init__.py", "errors.py", "options.py")
# tiers a command may import besides the API and its helpers
ALLOWED_TIERS = ("foundation",)
# (command module, unit of a lower tier) -> why it is imported there and not through the API
ALLOWED_IMPORTS = {
    ("options.py", "engines"): "--engine is checked when the command line is read, so a "
                               "missing SUMO install is named before any work",
    ("options.py", "topology"): "--topology is parsed when the command line is read (with the "
                                "note on separators read away)",
}


def package_imports(source: str, module: str) -> list[tuple[int, str]]:
    """(line, dotted name) of every import of ``source`` (lazy ones included); relative
    imports are resolved against ``module`` (a dotted name below the package)."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = ["mixedplatoon", *module.split(".")][:-node.level]
                base = ".".join([*parts, base] if base else parts)
            out += [(node.lineno, f"{base}.{a.name}" if base == "mixedplatoon" else base)
                    for a in node.names]
    return out


def command_problems(name: str, source: str) -> list[str]:
    """Why command module ``name`` (a file in commands/) is not a layer over the API."""
    problems = []
    imports = package_imports(source, f"commands.{name.removesuffix('.py')}")
    if name not in HELPERS and not any(t == "mixedplatoon.api" or t.startswith(
            "mixedplatoon.api.") for _, t in imports):
        problems.append(f"{name}: does not import mixedplatoon.api")
    for line, target in imports:
        if not target.startswith("mixedplatoon."):
            continue
        below = target.removeprefix("mixedplatoon.")
        try:
            unit = L.unit_of(below)
        except KeyError:  # `from mixedplatoon import x` of a name, not a module
            unit = ""
        if unit in ("api", "commands", "") or L.tier_name(unit) in ALLOWED_TIERS:
            continue
        if (name, unit) in ALLOWED_IMPORTS:
            continue
        problems.append(f"{name}:{line}: imports {target} ({L.tier_name(unit)} tier): call "
                        "the API instead")
    return problems


def api_problems(name: str, source: str) -> list[str]:
    """Why API module ``name`` depends on the command line."""
    return [f"api/{name}:{line}: imports {target}"
            for line, target in package_imports(source, f"api.{name.removesuffix('.py')}")
            if target == "click" or target.startswith("click.")
            or target.split(".")[:2] in (["mixedplatoon", "commands"], ["mixedplatoon", "cli"])]


def test_the_scans_can_fail():
    bad = ("import click\nfrom mixedplatoon.physics.rollout import SimulationOptions\n"
           "def f():\n    from mixedplatoon.evaluation import evaluate_module\n")
    found = command_problems("probe.py", bad)
    assert found[0] == "probe.py: does not import mixedplatoon.api"
    assert [p.split(": ")[1] for p in found[1:]] == [
        "imports mixedplatoon.physics.rollout (simulation tier)",
        "imports mixedplatoon.evaluation (studies tier)"]
    assert command_problems("probe.py", "from mixedplatoon import api, units\n") == []
    lazy = "def g():\n    from mixedplatoon.commands.simulate import command\n    import click\n"
    assert len(api_problems("probe.py", lazy)) == 2


def test_every_command_is_a_layer_over_the_api():
    files = sorted(COMMANDS.glob("*.py"))
    assert len(files) > len(HELPERS) + 5  # the scan sees the commands
    problems = [p for f in files for p in command_problems(f.name, f.read_text("utf-8"))]
    assert problems == []


def test_the_allow_list_is_used():
    used = set()
    for f in COMMANDS.glob("*.py"):
        for _, target in package_imports(f.read_text("utf-8"), f"commands.{f.stem}"):
            try:
                used.add((f.name, L.unit_of(target.removeprefix("mixedplatoon."))))
            except KeyError:  # outside the package, or a name
                pass
    assert set(ALLOWED_IMPORTS) <= used


def test_the_api_imports_nothing_of_the_command_line():
    files = sorted((PACKAGE / "api").glob("*.py"))
    assert {f.name for f in files} >= {"__init__.py", "platoons.py", "studies.py"}
    assert [p for f in files for p in api_problems(f.name, f.read_text("utf-8"))] == []


# ------------------------------------------------------------------ same numbers, same run
def _cli_json(command, args: list[str], out: Path) -> dict:
    res = CliRunner().invoke(command, [*args, "--out", str(out)], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return json.loads((out / "metrics.json").read_text())


def _json(obj: dict) -> dict:
    return json.loads(json.dumps(obj, allow_nan=False))


@pytest.mark.parametrize("args,kwargs", [
    (["--topology", "0110", "--leader", "synthetic:brake"], {}),
    (["--topology", "01101", "--leader", "A:1003-996", "--controllers", "ctg", "--idm",
      "treiber2000", "--duration", "30", "--lag", "0.3", "--delay", "0.2", "--noise", "0.1",
      "--seed", "3"],
     dict(hdv_model="idm", hdv_params="treiber2000", duration_s=30.0, actuator_lag_s=0.3,
          v2x_delay_s=0.2, speed_noise_std_mps=0.1, seed=3)),
])
def test_simulate_metrics_json_is_the_api_result(tmp_path, args, kwargs):
    from mixedplatoon import api
    from mixedplatoon.commands.simulate import command

    cli = _cli_json(command, [*args, "--no-figures"], tmp_path)
    opts = dict(zip(args[::2], args[1::2], strict=True))
    run = api.simulate(opts["--topology"], opts["--leader"], opts.get("--controllers"),
                       **kwargs)
    assert _json(run.to_dict()) == cli
    table = (tmp_path / "trajectories.csv").read_text()
    assert table == run.trajectories.to_csv(index=False, float_format="%.10g")


def test_evaluate_metrics_json_is_the_api_result(tmp_path):
    from mixedplatoon import api
    from mixedplatoon.commands.evaluate import command

    leaders = "A:1003-996,A:1014-1003"
    cli = _cli_json(command, ["--module", "2", "--leaders", leaders, "--strategy",
                              "non-cooperative", "--controllers", "ctg-ff", "--no-limits"],
                    tmp_path)
    ev = api.evaluate(2, leaders, ["ctg-ff"], strategy="non-cooperative")
    assert _json(ev.to_dict()) == cli
    written = sorted(p.name for p in tmp_path.glob("baseline_*.json"))
    assert written == sorted(cli["files"].values())


def test_the_help_names_the_simulations_fallback_preset():
    # simulate's --help names the fallback preset without importing the simulation
    from mixedplatoon.commands import simulate
    from mixedplatoon.evaluation import simulation

    assert simulate.FALLBACK_IDM == simulation.FALLBACK_IDM
