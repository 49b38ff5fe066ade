"""Typed public API: mypy passes on src/ at the strictness of pyproject's [tool.mypy] (README,
"Typing"), the package ships py.typed, and public functions carry annotations."""

from __future__ import annotations

import ast
import importlib.util
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "mixedplatoon"

# Units whose every public function and method is annotated (parameters and return). The
# README's "Typing" section names the same list; a unit joins it once it holds.
ANNOTATED = ("__init__", "__main__", "arraytypes", "baselines", "calibration", "cli", "commands",
             "controllers", "data", "devtools", "engines", "env", "evaluation", "extras",
             "fileio", "fuel", "metrics", "module", "physics", "plotting", "progress",
             "report", "runner", "seeding", "topology", "train", "units", "worker_lifetime")
NOT_YET: tuple[str, ...] = ()  # inside an ANNOTATED unit, not annotated yet


def _unannotated(path: Path) -> list[str]:
    """'file:line name' of every public function or method missing an annotation."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: list[str] = []

    def visit(body: list[ast.stmt], prefix: str, in_class: bool) -> None:
        for node in body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                visit(node.body, f"{prefix}{node.name}.", True)
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if node.name.startswith("_") and node.name not in ("__init__", "__call__"):
                    continue
                a = node.args
                params = [*a.posonlyargs, *a.args, *a.kwonlyargs, *filter(None, (a.vararg,
                                                                                   a.kwarg))]
                if in_class and params and params[0].arg in ("self", "cls"):
                    params = params[1:]
                missing = [p.arg for p in params if p.annotation is None]
                if missing or (node.returns is None and node.name != "__init__"):
                    rel = path.relative_to(PACKAGE)
                    out.append(f"{rel}:{node.lineno} {prefix}{node.name} "
                               f"(unannotated: {missing or 'return'})")

    visit(tree.body, "", False)
    return out


def test_package_ships_py_typed():
    assert (PACKAGE / "py.typed").is_file()
    assert '"py.typed"' in (ROOT / "pyproject.toml").read_text(encoding="utf-8")


@pytest.mark.parametrize("unit", ANNOTATED)
def test_public_functions_are_annotated(unit):
    target = PACKAGE / unit
    files = sorted(target.rglob("*.py")) if target.is_dir() else [target.with_suffix(".py")]
    files = [f for f in files if not any(f.is_relative_to(PACKAGE / n) for n in NOT_YET)]
    assert files and all(f.is_file() for f in files)
    assert [m for f in files for m in _unannotated(f)] == []


def test_the_check_sees_a_missing_annotation(tmp_path, monkeypatch):
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", tmp_path)
    src = tmp_path / "m.py"
    src.write_text("def f(x: int) -> int:\n    return x\n\n"
                   "def g(x, y: int = 1):\n    return x\n\n"
                   "def _private(x):\n    return x\n\n"
                   "class C:\n    def m(self, z) -> None:\n        pass\n")
    assert _unannotated(src) == ["m.py:4 g (unannotated: ['x'])", "m.py:11 C.m (unannotated: "
                                 "['z'])"]


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy is not installed")
def test_mypy_passes_on_src():
    cache = Path(tempfile.gettempdir()) / f"mixedplatoon-mypy-{os.getuid()}"
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
         "--cache-dir", str(cache), "--no-error-summary"],
        cwd=ROOT, capture_output=True, text=True, timeout=900,
        env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-2000:]
