"""The package's import graph and its declared tiers.

Every ``import`` of the package is read from the source with ``ast`` (imports inside functions
and ``if TYPE_CHECKING:`` blocks included: a lazy import is still an arrow) and held against
``TIERS``, bottom first (foundation, simulation, data, learning, studies, interface). A module
belongs to the unit with the longest matching prefix. The rules:

- a module imports units of its own tier and of lower tiers, never of an upper tier;
- inside a tier the units may import each other in either direction, but not in a circle;
- a facade unit (``FACADES``: the data package) is imported from outside through its
  ``__init__`` only;
- no modules form an import cycle.

    python -m mixedplatoon.devtools.layers            # the tier map: unit -> units it imports
    python -m mixedplatoon.devtools.layers --modules  # every arrow between modules
    python -m mixedplatoon.devtools.layers --check    # violations only; exit 1 if any
    python -m mixedplatoon.devtools.layers --readme   # the layout section of docs/development.md
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

PACKAGE = "mixedplatoon"
PACKAGE_DIR = Path(__file__).resolve().parent.parent

# Bottom first: (tier, its units). Units are dotted prefixes below the package ("" is the
# package's __init__). A module imports its own tier and lower tiers only; inside a tier the
# units may import each other as long as the units form no cycle.
TIERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foundation", ("arraytypes", "units", "paper", "fileio", "safe_read", "staging", "runlock",
                    "seeding", "progress", "extras", "budget", "worker_lifetime", "runner",
                    "resources", "devtools")),
    # the closed-loop simulator and everything it runs: controllers (the M_k contract and the
    # classical laws) import nothing of the field data, and figures need only rollouts
    ("simulation", ("physics", "fuel", "topology", "metrics", "engines", "module", "controllers",
                    "plotting")),
    ("data", ("data",)),
    ("learning", ("env", "train", "calibration")),
    ("studies", ("baselines", "experiments", "evaluation", "report")),
    ("interface", ("commands", "api", "cli", "", "__main__")),
)

# Units seen from outside through their package's __init__ only (the facade re-exports the
# public names; the modules behind it are free to move).
FACADES: tuple[str, ...] = ("data",)

# What each unit holds (the layout section of docs/development.md is printed from this and
# TIERS).
ROLES: dict[str, str] = {
    "units": "the paper's Table 2 in SI, every unit conversion, shared thresholds",
    "paper": "every number the paper reports: hyperparameters, results tables, figure values",
    "api": "typed Python API: simulate, evaluate, studies, reproduce, train, calibrate, "
           "export, field data (the commands call it; it imports nothing of them)",
    "arraytypes": "array types of the annotations",
    "fileio": "atomic writes, the one JSON cleaner",
    "safe_read": "bounded reads of files from strangers: regular files only, size limits",
    "staging": "a run's outputs published together or not at all",
    "runlock": "one writer per run directory (an advisory lock naming its holder)",
    "seeding": "counter-based random streams (SplitMix64)",
    "progress": "progress bars / log lines for long work",
    "extras": "messages for missing optional extras",
    "budget": "the memory budget of one run (refused before it starts)",
    "devtools": "this import-graph check",
    "resources": "shipped data slice, split, calibrated IDM, trained modules",
    "worker_lifetime": "pool and Ray workers that end with their parent (kill -9 included)",
    "runner": "process pool / Ray tasks, resumable cell store",
    "fuel": "VT-Micro fuel (ml/s)",
    "topology": "topologies, decomposition into subsystems, orders",
    "physics": "bounded ballistic step, CAV channel, IDM, rollout types, scalar reference",
    "data": "field-data formats, validation, extraction, shipped slice and split (one facade)",
    "plotting": "matplotlib figures of rollouts, training curves and experiments",
    "metrics": "evaluation indexes (docs/spec.md §8)",
    "calibration": "HDV model fits on the recorded followers, their field validation",
    "module": "the M_k contract: observation, action law, safety cap",
    "controllers": "rl (shipped modules), ctg, ACC/CACC, MPC, preview-QP oracle, safety filter, "
                   "registry",
    "engines": "internal (numpy) and SUMO simulators, one signature",
    "env": "gymnasium environment of M_k, pure platoon kernel, batched core, reward",
    "train": "presets, PPO wiring, checkpoints, export",
    "baselines": "ctg gain tuning on the training split",
    "experiments": "one module per paper experiment, string stability, robustness, limits",
    "evaluation": "one scored simulation (simulate); evaluate on the experiments' harness: "
                  "inputs, sections, limits, targets, text",
    "report": "the HTML page (verdict table first) and reproduce",
    "commands": "click commands: options, a call of the API, printing, files",
    "cli": "the click group (lazy: --help imports nothing heavy)",
    "__main__": "python -m mixedplatoon",
    "": "package version",
}


@dataclass(frozen=True)
class Arrow:
    """``source`` imports ``target`` (dotted module names below the package) at ``line``."""

    source: str
    target: str
    line: int
    lazy: bool  # inside a function


def module_names(package_dir: Path = PACKAGE_DIR) -> dict[str, Path]:
    """Module name below the package ('physics.rollout', 'data.__init__', '' for the package
    __init__) -> its source file."""
    out = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(package_dir).with_suffix("").parts)
        if parts == ["__init__"]:
            out[""] = path
        else:
            out[".".join(parts)] = path
    return out


def _resolve(target: str, modules: dict[str, Path]) -> str | None:
    """A dotted name below the package -> the module it loads (a package means its
    __init__), or None when it is not a module of the package."""
    if target in modules:
        return target
    if f"{target}.__init__" in modules:
        return f"{target}.__init__"
    return None


def _package_of(name: str) -> list[str]:
    parts = name.split(".") if name else []
    return parts[:-1] if parts else []


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> list[Arrow]:
    """Every arrow out of one module, in source order."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    arrows: list[Arrow] = []
    functions = (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)

    def add(dotted: str, line: int, lazy: bool, names: list[str] | None = None) -> None:
        if dotted != PACKAGE and not dotted.startswith(PACKAGE + "."):
            return
        below = dotted[len(PACKAGE) + 1:]
        subs: list[str | None] = list(names) if names else [None]
        for sub in subs:
            # `from pkg import submodule` loads the submodule; `from mod import name` the module
            hit = _resolve(f"{below}.{sub}" if below else sub, modules) if sub else None
            hit = hit or _resolve(below, modules)
            if hit is not None and hit != name:
                arrows.append(Arrow(name, hit, line, lazy))

    def visit(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = lazy or isinstance(child, functions)
            if isinstance(child, ast.Import):
                for alias in child.names:
                    add(alias.name, child.lineno, inner)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = _package_of(name)
                    base = base[: len(base) - (child.level - 1)]
                    dotted = ".".join([PACKAGE, *base, *([child.module] if child.module else [])])
                else:
                    dotted = child.module or ""
                add(dotted, child.lineno, inner, [a.name for a in child.names])
            elif (isinstance(child, ast.Call) and isinstance(child.func, ast.Attribute)
                  and child.func.attr == "import_module" and child.args
                  and isinstance(child.args[0], ast.Constant)
                  and isinstance(child.args[0].value, str)):
                add(child.args[0].value, child.lineno, inner)
            visit(child, inner)

    visit(tree, False)
    seen: set[tuple[str, int]] = set()
    unique = []
    for a in arrows:
        if (a.target, a.line) not in seen:
            seen.add((a.target, a.line))
            unique.append(a)
    return unique


def import_graph(package_dir: Path = PACKAGE_DIR) -> list[Arrow]:
    """Every arrow between modules of the package."""
    modules = module_names(package_dir)
    return [a for name, path in modules.items() for a in imports_of(name, path, modules)]


def unit_of(module: str) -> str:
    """The declared unit of a module: its longest matching prefix in TIERS; KeyError if none."""
    best = None
    for _, units in TIERS:
        for unit in units:
            if module == unit or (unit and module.startswith(unit + ".")):
                if best is None or len(unit) > len(best):
                    best = unit
    if best is None:
        raise KeyError(module)
    return best


def tier_index() -> dict[str, int]:
    """Unit -> the index of its tier (0 = foundation, the bottom)."""
    return {unit: i for i, (_, units) in enumerate(TIERS) for unit in units}


def tier_name(unit: str) -> str:
    return TIERS[tier_index()[unit]][0]


def _cycles(nodes: set[str], edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for root in sorted(nodes):
        if root in index:
            continue
        work = [(root, iter(sorted(edges.get(root, ()))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, it = work[-1]
            nxt = next(it, None)
            if nxt is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
                continue
            if nxt not in index:
                index[nxt] = low[nxt] = counter
                counter += 1
                stack.append(nxt)
                on_stack.add(nxt)
                work.append((nxt, iter(sorted(edges.get(nxt, ())))))
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
    return out


def violations(arrows: list[Arrow] | None = None,
               modules: set[str] | None = None) -> list[str]:
    """One line per broken rule, empty when the graph holds: a module in no unit, an import of
    an upper tier, an import past a facade, units of one tier importing each other in a
    circle, or a cycle of modules. ``modules`` defaults to the package's (a synthetic graph
    passes its own)."""
    arrows = import_graph() if arrows is None else arrows
    modules = set(module_names()) if modules is None else modules
    level = tier_index()
    problems = []
    for m in sorted(modules):
        try:
            unit_of(m)
        except KeyError:
            problems.append(f"{m or PACKAGE}: not in any unit of devtools.layers.TIERS")
    edges: dict[str, set[str]] = defaultdict(set)
    unit_edges: dict[str, set[str]] = defaultdict(set)
    for a in arrows:
        edges[a.source].add(a.target)
        try:
            su, tu = unit_of(a.source), unit_of(a.target)
        except KeyError:
            continue
        if su == tu:
            continue
        where = f"line {a.line}" + (" (inside a function)" if a.lazy else "")
        if tu in FACADES and a.target != f"{tu}.__init__":
            problems.append(f"import past the facade: {a.source or PACKAGE} -> {a.target} "
                            f"(import it from {PACKAGE}.{tu}), {where}")
        if level[tu] > level[su]:
            problems.append(f"upward import: {a.source or PACKAGE} ({TIERS[level[su]][0]} "
                            f"{su or PACKAGE!r}) -> {a.target} ({TIERS[level[tu]][0]} "
                            f"{tu or PACKAGE!r}), {where}")
        elif level[tu] == level[su]:
            unit_edges[su].add(tu)
    for tier, units in TIERS:
        for comp in _cycles(set(units), {u: unit_edges[u] for u in units}):
            problems.append(f"unit cycle in tier {tier}: "
                            + " <-> ".join(u or PACKAGE for u in comp))
    for comp in _cycles(modules | set(edges), edges):
        problems.append("import cycle: " + " <-> ".join(comp))
    return problems


def layer_map(arrows: list[Arrow] | None = None) -> str:
    """The tiers top first, each unit with the units it imports."""
    arrows = import_graph() if arrows is None else arrows
    uses: dict[str, set[str]] = defaultdict(set)
    for a in arrows:
        try:
            su, tu = unit_of(a.source), unit_of(a.target)
        except KeyError:
            continue
        if su != tu:
            uses[su].add(tu)
    lines = []
    for tier, units in reversed(TIERS):
        lines.append(tier)
        for unit in units:
            label = unit or f"{PACKAGE} (__init__)"
            deps = ", ".join(sorted(u or PACKAGE for u in uses.get(unit, ()))) or "-"
            lines.append(f"  {label:<18} -> {deps}")
    return "\n".join(lines)


def layout_text() -> str:
    """The tiers top first, one unit a line with what it holds (the layout section of
    docs/development.md)."""
    lines = []
    for tier, units in reversed(TIERS):
        lines.append(tier)
        for unit in units:
            label = unit or PACKAGE
            lines.append(f"  {label:<17} {ROLES.get(unit, '')}".rstrip())
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Print the tier map (or ``--modules``: every arrow; ``--check``: violations only)."""
    args = sys.argv[1:] if argv is None else argv
    unknown = [a for a in args if a not in ("--modules", "--check", "--readme")]
    if unknown:
        print(f"unknown option {unknown[0]!r}: use --modules, --check or --readme",
              file=sys.stderr)
        return 2
    if "--readme" in args:
        print(layout_text())
        return 0
    arrows = import_graph()
    if "--modules" in args:
        for a in sorted(arrows, key=lambda a: (a.source, a.target, a.line)):
            print(f"{a.source or PACKAGE} -> {a.target}" + ("  (lazy)" if a.lazy else ""))
    elif "--check" not in args:
        print("tier / unit            -> units it imports (a unit imports its own tier and "
              "lower tiers)")
        print(layer_map(arrows))
    problems = violations(arrows)
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 1
    if "--check" in args:
        print(f"tiers hold: {len(arrows)} imports, {len(module_names())} modules, no cycle")
    return 0


if __name__ == "__main__":
    sys.exit(main())
