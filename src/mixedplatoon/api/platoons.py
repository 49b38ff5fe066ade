"""Platoons: simulate one behind a leader, evaluate a module or a controller behind many, and
list the controllers, HDV models and leaders there are (`mixedplatoon simulate` and
`mixedplatoon evaluate` call these functions)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, cast

from mixedplatoon.api.base import ApiError, Engine, Number, Role, Strategy, Units

if TYPE_CHECKING:
    import pandas as pd

    from mixedplatoon.controllers.record import ControllerRecord
    from mixedplatoon.data import FieldPlatoon
    from mixedplatoon.physics.rollout import Controller, Rollout

__all__ = ["Evaluation", "Section", "SimulationResult", "VehicleIndexes", "controllers",
           "evaluate", "hdv_models", "idm_presets", "load_leaders", "module_size", "simulate",
           "controller_spec", "controller_names", "default_controllers", "hdv_spec",
           "simulate_default_controller"]


@dataclass(frozen=True)
class VehicleIndexes:
    """The docs/spec.md §8 indexes of one vehicle (index 0: the platoon leader); None where an
    index is undefined (e.g. the leader's gap)."""

    index: int
    role: Role
    dampening_ratio: Number
    control_efficiency_cost: Number
    comfort_cost: Number
    running_cost: Number
    fuel_ml_per_s: Number
    mean_speed_mps: Number
    min_speed_mps: Number
    min_gap_m: Number
    min_time_gap_s: Number
    collisions: int
    share_time_gap_below_0_6: Number = None

    @classmethod
    def from_record(cls, rec: Mapping[str, object]) -> VehicleIndexes:
        def num(key: str) -> Number:
            v = rec.get(key)
            return None if v is None else float(cast(float, v))

        role = str(rec["role"])
        if role not in ("leader", "cav", "hdv"):
            raise ApiError(f"vehicle {rec.get('index')}: unknown role {role!r}")
        return cls(int(cast(int, rec["index"])), cast(Role, role), num("dampening_ratio"),
                   num("control_efficiency_cost"), num("comfort_cost"), num("running_cost"),
                   num("fuel_ml_per_s"), num("mean_speed_mps"), num("min_speed_mps"),
                   num("min_gap_m"), num("min_time_gap_s"),
                   int(cast(int, rec.get("collisions") or 0)),
                   num("share_time_gap_below_0_6"))

    def to_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


def _vehicles(records: object) -> tuple[VehicleIndexes, ...]:
    return tuple(VehicleIndexes.from_record(cast(Mapping[str, object], r))
                 for r in cast(Sequence[object], records))


def _numbers(mapping: object) -> Mapping[str, object]:
    return MappingProxyType(dict(cast(Mapping[str, object], mapping)))


def _frame(rows: list[dict[str, object]]) -> pd.DataFrame:
    import pandas as pd

    return pd.DataFrame(rows)


@dataclass(frozen=True)
class SimulationResult:
    """One platoon behind one leader (`mixedplatoon simulate`)."""

    topology: str
    leader: str
    controller: str
    hdv_model: str
    engine: str
    seed: int
    dt_s: float
    collided: bool
    collision_time_s: Number
    vehicles: tuple[VehicleIndexes, ...]
    platoon: Mapping[str, object]
    payload: Mapping[str, object] = field(repr=False, compare=False)
    trajectories: pd.DataFrame = field(repr=False, compare=False)
    # the leader's recorded (or synthetic) length (s), the HDV parameter set used, the notes
    # of the run (fallbacks, long delays) and the rollout itself (figures are drawn from it)
    leader_duration_s: float = 0.0
    hdv_params: str = ""
    notes: tuple[str, ...] = ()
    rollout: Rollout | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict[str, object]:
        """The metrics.json of `mixedplatoon simulate` (JSON-ready)."""
        return dict(self.payload)

    def to_frame(self) -> pd.DataFrame:
        """One row per vehicle, the indexes as columns."""
        return _frame([v.to_dict() for v in self.vehicles])

    def write_figures(self, out_dir: str | Path) -> list[str]:
        """The heatmaps and traces figures of the run in ``out_dir``; returns their names."""
        from mixedplatoon.plotting.rollouts import plot_heatmaps, plot_traces

        if self.rollout is None:
            raise ApiError("this result holds no rollout to draw")
        out = Path(out_dir)
        plot_heatmaps(self.rollout, out / "heatmaps.png")
        plot_traces(self.rollout, out / "traces.png")
        return ["heatmaps.png", "traces.png"]


@dataclass(frozen=True)
class Section:
    """One controller's part of an evaluation: indexes averaged over the non-collided
    leaders (``vehicles``), platoon means, and the collided leaders."""

    label: str
    n_leaders: int
    n_collided: int
    collided: tuple[str, ...]
    vehicles: tuple[VehicleIndexes, ...]
    platoon: Mapping[str, object]

    @classmethod
    def from_dict(cls, sec: Mapping[str, object]) -> Section:
        return cls(str(sec["label"]), int(cast(int, sec["n_leaders"])),
                   int(cast(int, sec["n_collided"])),
                   tuple(str(c) for c in cast(Sequence[object], sec.get("collided") or ())),
                   _vehicles(sec["vehicles"]), _numbers(sec["platoon"]))


@dataclass(frozen=True)
class Evaluation:
    """A module M_k (or a controller) on pure-CAV subsystems behind many leaders, with its
    baselines on the same leaders (`mixedplatoon evaluate`). ``main`` names the evaluated
    section: 'module', or the controller's registry name."""

    k: int
    strategy: str
    leaders: str
    engine: str
    main: str
    module: Section
    baselines: Mapping[str, Section]
    targets: tuple[Mapping[str, object], ...]
    notes: tuple[str, ...]
    result: Mapping[str, object] = field(repr=False, compare=False)

    @property
    def section(self) -> Section:
        """The evaluated section (the module's, or the controller's)."""
        return self.module if self.main == "module" else self.baselines[self.main]

    @property
    def vehicles(self) -> tuple[VehicleIndexes, ...]:
        return self.section.vehicles

    def to_dict(self) -> dict[str, object]:
        """The metrics.json of `mixedplatoon evaluate` (JSON-ready; ``files`` names the
        baseline_<name>.json files ``write`` adds)."""
        from mixedplatoon.evaluation.run import result_files
        from mixedplatoon.fileio import json_safe

        clean = cast(dict[str, object], json_safe(dict(self.result)))
        return {**clean, "files": result_files(clean)}

    def to_frame(self) -> pd.DataFrame:
        """One row per (section, vehicle): the module and every baseline."""
        rows = []
        for sec in (self.module, *self.baselines.values()):
            rows += [{"section": sec.label, **v.to_dict()} for v in sec.vehicles]
        return _frame(rows)

    def summary(self) -> str:
        """The text `mixedplatoon evaluate` prints: the comparison table (with the limits when
        they ran), the targets check, the notes and the collided leaders."""
        from mixedplatoon.evaluation import format_comparison, format_limits, format_targets

        result = dict(self.result)
        m = cast(Mapping[str, object], result["module"])
        sizes = cast(Sequence[int], m["sizes"])
        lines = [f"M_{self.k} ({m['strategy']}: {'-'.join(map(str, sizes))}), F = "
                 f"{cast(float, m['energy_weight']):g}, preset {m['preset']}, "
                 f"{result['n_leaders']} leaders ({result['leaders']}), engine "
                 f"{result['engine']}",
                 format_comparison(result)]
        if result.get("limits"):
            lines.append(format_limits(result))
        lines += ["", "targets (paper Sec. 4.2, docs/evaluate.md):",
                  format_targets(cast(list[dict[str, object]], result["targets"]))]
        lines += [f"note: {note}" for note in self.notes]
        collided = cast(Sequence[str], result["collided"])
        if result["n_collided"]:
            lines.append(f"collided ({result['n_collided']}, not averaged): "
                         + ", ".join(collided[:10]))
        return "\n".join(lines)

    def write(self, out_dir: str | Path) -> Path:
        """DIR/metrics.json (the module and every section) and DIR/baseline_<name>.json, as
        `mixedplatoon evaluate` writes them; returns the metrics.json path."""
        from mixedplatoon.evaluation import write_result

        return write_result(out_dir, dict(self.result))


# ---------------------------------------------------------------------------------- functions
def controllers() -> tuple[ControllerRecord, ...]:
    """Every registered CAV controller (built-ins, installed plugins, registered ones)."""
    from mixedplatoon.controllers.registry import records

    return records()


def controller_names() -> tuple[str, ...]:
    """Names of every registered CAV controller, sorted."""
    from mixedplatoon.controllers.registry import controller_names as names

    return names()


def default_controllers(study: str | None = None) -> tuple[str, ...]:
    """The controllers a study runs when given no list (``study``: an experiment with a list
    of its own, e.g. 'evaluate'), in table order."""
    from mixedplatoon.controllers.registry import default_controllers as defaults

    try:
        return defaults(study)
    except ValueError as exc:
        raise ApiError(str(exc)) from exc


def controller_spec(name: str) -> str:
    """``name`` as the registry keys it (names in lower case, paths and module specs as
    given), checked by building the controller once: an unknown one is an ApiError naming
    --controllers."""
    from mixedplatoon.controllers.registry import (
        UnknownControllerError,
        is_user_spec,
        make_controller,
    )

    text = name.strip()
    spec = text if is_user_spec(text) else text.lower()
    try:
        make_controller(spec)
    except UnknownControllerError as exc:
        raise ApiError(str(exc), "--controllers") from exc
    return spec


def simulate_default_controller() -> str:
    """The CAV controller of ``simulate`` when none is named."""
    from mixedplatoon.controllers.registry import SIMULATE_DEFAULT

    return SIMULATE_DEFAULT


def hdv_models() -> tuple[str, ...]:
    """Names of the HDV car-following models (``hdv_model=`` of simulate)."""
    from mixedplatoon.physics.hdv.registry import hdv_model_names

    return hdv_model_names()


def idm_presets() -> tuple[str, ...]:
    """Named parameter sets of the IDM ('calibrated' and the literature sets)."""
    from mixedplatoon.physics.idm import IDM_PRESETS

    return tuple(IDM_PRESETS)


def hdv_spec(hdv_model: str | None = None, hdv_params: str | None = None) -> str | None:
    """The 'model:preset' spec of an HDV model and parameter set (None: the studies' own
    default), checked."""
    from mixedplatoon.physics.hdv.registry import hdv_spec_from_options

    return hdv_spec_from_options(hdv_model, hdv_params)


def load_leaders(source: str | Path, min_duration_s: float | None = None,
                 units: Units = "m") -> tuple[FieldPlatoon, ...]:
    """Leaders from 'heldout', 'train', shipped ids (comma-joined), 'synthetic:...', or a
    trajectory file / directory in any supported format."""
    from mixedplatoon.evaluation.inputs import EvaluationError
    from mixedplatoon.evaluation.inputs import load_leaders as _load

    try:
        return tuple(_load(str(source), min_duration_s, units))
    except EvaluationError as exc:
        raise ApiError(str(exc)) from exc


# the records registered for records and objects passed to simulate / evaluate: the next one
# passed under the same key may replace them; a built-in or plugin record never is
_PASSED: dict[str, ControllerRecord] = {}


def _free(name: str) -> bool:
    """Whether controller ``name`` is unregistered or holds a record passed earlier."""
    from mixedplatoon.controllers.record import UnknownControllerError
    from mixedplatoon.controllers.registry import record

    try:
        rec = record(name)
    except UnknownControllerError:
        return True
    return rec is _PASSED.get(rec.name)


def _controller_key(controller: str | Controller | ControllerRecord,
                    option: str | None = None) -> str:
    """The registry key of a name / spec, a record (registered), or a controller object
    (registered under its ``name`` attribute or class name, as ``<name>-object`` where that
    name is a registered controller: an object never replaces one)."""
    from mixedplatoon.controllers.record import ControllerRecord, UnknownControllerError
    from mixedplatoon.controllers.registry import register, resolve

    if isinstance(controller, ControllerRecord):
        if not _free(controller.name):
            raise ApiError(f"controller record {controller.name!r}: the name is taken by a "
                           "registered controller; give the record another name", option)
        rec = register(controller, replace=True)
    elif not isinstance(controller, str):
        obj = controller
        name = str(getattr(obj, "name", type(obj).__name__)).strip().lower()
        # an object never replaces the registered controller of its name (a tuned DeepLCC
        # passed here must not become 'deep-lcc' for later calls): it runs as '<name>-object'
        key = name if _free(name) else f"{name}-object"
        rec = register(key, lambda **_: obj, f"object {type(obj).__name__}", replace=True)
    else:
        try:
            return resolve(controller)
        except UnknownControllerError as exc:
            raise ApiError(str(exc), option) from exc
    _PASSED[rec.name] = rec
    return rec.name


def simulate(topology: str | Sequence[int], leader: str,
             controller: str | Controller | ControllerRecord | None = None,
             hdv_model: str | None = None, hdv_params: str = "calibrated", *, seed: int = 0,
             duration_s: float | None = None, engine: Engine = "internal",
             actuator_lag_s: float = 0.0, v2x_delay_s: float = 0.0,
             speed_noise_std_mps: float = 0.0, position_noise_std_m: float = 0.0,
             units: Units = "m", on_note: Callable[[str], None] | None = None
             ) -> SimulationResult:
    """One platoon of ``topology`` (followers head first, 0 = CAV, 1 = HDV) behind ``leader``
    (a shipped id, a trajectory file or 'synthetic:brake' ...), CAVs driven by ``controller``
    (a registered name, file.py:factory, package.module:factory, policy.onnx, a
    ControllerRecord or a controller object; default: `simulate`'s,
    controllers.registry.SIMULATE_DEFAULT), HDVs by ``hdv_model`` (default: the validated
    default model). ``on_note``: called with each note as it arises (they are also in
    ``.notes``). Same numbers as `mixedplatoon simulate` with the same options (it calls
    this function)."""
    from mixedplatoon.budget import MemoryBudgetError
    from mixedplatoon.evaluation.simulation import (
        SimulationError,
        simulation,
        trajectories_frame,
    )
    from mixedplatoon.topology import TopologyError, parse_topology

    try:
        topo = parse_topology(topology)
    except TopologyError as exc:
        raise ApiError(str(exc), "--topology") from exc
    key = _controller_key(simulate_default_controller() if controller is None else controller,
                          "--controllers")
    notes: list[str] = []

    def note(text: str) -> None:
        notes.append(text)
        if on_note is not None:
            on_note(text)

    try:
        sim = simulation(topo, leader, key, hdv_model, hdv_params, seed, duration_s,
                         actuator_lag_s, v2x_delay_s, speed_noise_std_mps,
                         position_noise_std_m, engine, units, note_out=note)
    except SimulationError as exc:
        raise ApiError(str(exc), exc.option) from exc
    except MemoryBudgetError as exc:
        raise ApiError(str(exc)) from exc
    p = sim.payload
    return SimulationResult(
        topology=str(p["topology"]), leader=str(p["leader"]), controller=key,
        hdv_model=str(p["hdv_model"]), engine=str(p["engine"]), seed=int(p["seed"]),
        dt_s=float(p["dt_s"]), collided=bool(p["collided"]),
        collision_time_s=(None if p["collision_time_s"] is None
                          else float(p["collision_time_s"])),
        vehicles=_vehicles(p["vehicles"]), platoon=_numbers(p["platoon"]),
        payload=MappingProxyType(dict(p)), trajectories=trajectories_frame(sim.rollout, 0),
        leader_duration_s=float(sim.platoon.duration_s), hdv_params=sim.hdv_used,
        notes=tuple(notes), rollout=sim.rollout)


def _module_size(x: object) -> int | None:
    if isinstance(x, bool):
        return None
    if isinstance(x, int):
        return x
    if isinstance(x, str):
        text = x.strip().upper().removeprefix("M")
        if text.isdigit():
            return int(text)
    return None


def module_size(k: int | str) -> int:
    """The module size 1..5 of ``k`` (an int or its text); anything else is an ApiError
    naming the value."""
    from mixedplatoon.controllers.rl import ModuleError
    from mixedplatoon.evaluation import parse_module_size

    try:
        return parse_module_size(k)
    except ModuleError as exc:
        raise ApiError(str(exc), "--module") from exc


def evaluate(module_or_controller: int | str | Controller | ControllerRecord,
             leaders: str | Sequence[FieldPlatoon] = "heldout",
             baselines: Sequence[str | ControllerRecord] = (), *, k: int | None = None,
             strategy: Strategy = "cooperative", energy_weight: float = 2.5,
             preset: str = "default", engine: Engine = "internal", limits: bool = False,
             min_duration_s: float | None = None, module_file: str | Path | None = None,
             modules_dir: str | Path | None = None, units: Units = "m",
             progress: bool = False) -> Evaluation:
    """Evaluate behind every leader of a set, with ``baselines`` on the same leaders
    ('field', 'hdv', 'idm' or any controller; ctg always runs). ``module_or_controller``:
    a module size k (1..5, or 'M3'), evaluated as `mixedplatoon evaluate --module k`; or a
    controller (name, spec, record or object) on ``k`` CAVs (default 1), as a baseline of
    that evaluation, which ``main`` then names. ``limits``: also the best linear law, the
    preview-QP limit and the fuel floor (slower). ``min_duration_s`` (s): leaders shorter are
    left out (None: 30 s; 0: none). ``module_file`` / ``modules_dir``: modules instead of the
    shipped ones; ``units``: of a plain pair CSV given as ``leaders``; ``progress``: a bar
    over the controllers. `mixedplatoon evaluate` calls this function."""
    from mixedplatoon.controllers.rl import ModuleError
    from mixedplatoon.evaluation.inputs import DEFAULT_MIN_DURATION_S, EvaluationError
    from mixedplatoon.evaluation.run import check_baselines, evaluate_module

    size = _module_size(module_or_controller)
    names = [b if isinstance(b, str) else _controller_key(b) for b in baselines]
    main = "module"
    if size is None:
        main = _controller_key(cast("str | Controller | ControllerRecord",
                                    module_or_controller))
        size = 1 if k is None else k
        names = [main, *names]
    elif k is not None and k != size:
        raise ApiError(f"evaluate({module_or_controller!r}, k={k}): two module sizes")
    size = module_size(size)
    try:
        names = check_baselines(names)
    except EvaluationError as exc:
        raise ApiError(str(exc), "--controllers") from exc
    minimum = DEFAULT_MIN_DURATION_S if min_duration_s is None else min_duration_s
    try:
        res = evaluate_module(size, strategy, leaders, names, energy_weight, preset,
                              module_file, modules_dir, engine, minimum or None, limits=limits,
                              progress=progress, units=units)
    except EvaluationError as exc:
        raise ApiError(str(exc)) from exc
    except ModuleError as exc:
        raise ApiError(f"module: {exc}") from exc
    raw = cast(Mapping[str, object], res)
    module = Section.from_dict({**raw, "label": "module"})
    secs = cast(Mapping[str, Mapping[str, object]], raw["baselines"])
    mod = cast(Mapping[str, object], raw["module"])
    if main != "module" and main not in secs:  # pragma: no cover - evaluate_module adds it
        raise ApiError(f"controller {main!r} did not run")
    return Evaluation(
        k=int(cast(int, mod["k"])), strategy=str(mod["strategy"]), leaders=str(raw["leaders"]),
        engine=str(raw["engine"]), main=main, module=module,
        baselines=MappingProxyType({n: Section.from_dict(s) for n, s in secs.items()}),
        targets=tuple(_numbers(t) for t in cast(Sequence[object], raw["targets"])),
        notes=tuple(str(n) for n in cast(Sequence[object], raw["notes"])),
        result=MappingProxyType(dict(raw)))
