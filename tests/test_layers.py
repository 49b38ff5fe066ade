"""The package's imports hold the declared tiers (mixedplatoon.devtools.layers)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from mixedplatoon.devtools import layers as L

LAYOUT_DOC = Path(__file__).resolve().parents[1] / "docs" / "development.md"

@pytest.fixture(scope="module")
def problems() -> list[str]:
    return L.violations()


def test_every_module_is_in_a_unit(problems):
    assert [p for p in problems if "not in any unit" in p] == []


def test_no_upward_import(problems):
    assert [p for p in problems if p.startswith("upward")] == []


def test_no_import_past_a_facade(problems):
    assert [p for p in problems if p.startswith("import past the facade")] == []


def test_no_cycle_of_modules_or_of_units_in_a_tier(problems):
    assert [p for p in problems if "cycle" in p] == []


def test_the_package_holds(problems):
    assert problems == []


def test_function_level_imports_are_arrows(tmp_path):
    """A lazy import inside a function counts, and an upward one is reported."""
    modules = L.module_names()
    src = tmp_path / "rollout.py"
    src.write_text(
        "import numpy as np\n"
        "from mixedplatoon.units import DT_S\n"
        "def f():\n"
        "    from mixedplatoon.experiments import common\n"
        "    import mixedplatoon.report.page\n"
        "    return common\n"
    )
    arrows = L.imports_of("physics.rollout", src, modules)
    assert [(a.target, a.line, a.lazy) for a in arrows] == [
        ("units", 2, False), ("experiments.common", 4, True), ("report.page", 5, True)]
    found = L.violations(arrows)
    assert any(p.startswith("upward import: physics.rollout (simulation 'physics') -> "
                            "experiments.common (studies 'experiments')")
               and "inside a function" in p for p in found)
    assert not any("-> units" in p for p in found)


# A synthetic graph: the rules hold it, whatever the package's own imports are today.
SYNTHETIC_MODULES = {"units", "paper", "physics.rollout", "physics.kinematics", "engines.internal",
                     "controllers.registry", "data.__init__", "data.model", "env.core",
                     "experiments.common", "report.page"}


def _arrows(*pairs: tuple[str, str]) -> list[L.Arrow]:
    return [L.Arrow(s, t, i + 1, False) for i, (s, t) in enumerate(pairs)]


def test_a_clean_synthetic_graph_holds():
    """Downward across tiers, both directions inside a tier (no circle), the facade: no
    complaint, so the failures below come from the one arrow each adds."""
    clean = _arrows(("units", "paper"), ("physics.rollout", "units"),
                    ("physics.kinematics", "physics.rollout"),
                    ("engines.internal", "controllers.registry"),  # simulation -> simulation
                    ("controllers.registry", "physics.rollout"),
                    ("data.__init__", "data.model"), ("data.model", "physics.rollout"),
                    ("env.core", "data.__init__"), ("experiments.common", "env.core"),
                    ("report.page", "experiments.common"))
    assert L.violations(clean, SYNTHETIC_MODULES) == []


def test_an_upward_import_is_reported():
    found = L.violations(_arrows(("physics.rollout", "units"), ("data.model", "env.core")),
                         SYNTHETIC_MODULES)
    assert found == ["upward import: data.model (data 'data') -> env.core (learning 'env'), "
                     "line 2"]


def test_a_module_cycle_is_reported():
    found = L.violations(_arrows(("physics.rollout", "physics.kinematics"),
                                 ("physics.kinematics", "physics.rollout")), SYNTHETIC_MODULES)
    assert found == ["import cycle: physics.kinematics <-> physics.rollout"]


def test_a_unit_cycle_inside_a_tier_is_reported():
    """engines -> controllers and controllers -> engines through different modules: no module
    cycle, but the two units of one tier import each other."""
    modules = SYNTHETIC_MODULES | {"engines.sumo", "controllers.mpc"}
    found = L.violations(_arrows(("engines.internal", "controllers.registry"),
                                 ("controllers.mpc", "engines.sumo")), modules)
    assert found == ["unit cycle in tier simulation: controllers <-> engines"]


def test_an_import_past_the_facade_is_reported():
    found = L.violations(_arrows(("env.core", "data.model")), SYNTHETIC_MODULES)
    assert found == ["import past the facade: env.core -> data.model (import it from "
                     "mixedplatoon.data), line 1"]
    # inside the data package its modules import each other freely
    assert L.violations(_arrows(("data.__init__", "data.model")), SYNTHETIC_MODULES) == []


def test_a_module_in_no_unit_is_reported():
    found = L.violations([], SYNTHETIC_MODULES | {"nowhere"})
    assert found == ["nowhere: not in any unit of devtools.layers.TIERS"]


def test_the_checker_exits_1_on_a_violation(monkeypatch, capsys):
    monkeypatch.setattr(L, "import_graph",
                        lambda package_dir=L.PACKAGE_DIR: _arrows(("units", "report.page")))
    assert L.main(["--check"]) == 1
    assert "upward import: units" in capsys.readouterr().err


def test_tiers_are_the_declared_six():
    assert [name for name, _ in L.TIERS] == ["foundation", "simulation", "data", "learning",
                                             "studies", "interface"]
    units = [u for _, us in L.TIERS for u in us]
    assert len(units) == len(set(units))
    assert set(L.ROLES) == set(units)


def test_longest_prefix_wins():
    assert L.unit_of("data.shipped") == "data"
    assert L.unit_of("data.plain") == "data"
    assert L.unit_of("data.__init__") == "data"
    assert L.unit_of("physics.hdv.idm") == "physics"
    assert L.unit_of("") == ""
    assert L.unit_of("__main__") == "__main__"
    with pytest.raises(KeyError):
        L.unit_of("nowhere")


def test_the_data_facade_exports_what_it_loads():
    """Every lazy name of mixedplatoon.data is in its literal __all__ and resolves."""
    import mixedplatoon.data as D

    eager = {"DataError", "FieldPlatoon", "VehicleTrack", "leader_profiles"}
    assert set(D.__all__) == eager | set(D._LAZY)
    assert len(D.__all__) == len(set(D.__all__))
    for name in D.__all__:
        assert getattr(D, name) is not None, name
    with pytest.raises(AttributeError):
        _ = D.no_such_name


def test_layout_doc_matches_the_layers():
    text = LAYOUT_DOC.read_text(encoding="utf-8")
    section = text[text.index("## Layout"):]
    block = re.search(r"```\n(.*?)```", section, re.S).group(1).rstrip("\n")
    assert block == L.layout_text()
