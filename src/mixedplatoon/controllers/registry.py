"""Registry of CAV controllers by name: name -> factory returning a fresh Controller.

Every command and experiment picks controllers here. A controller is described by a
``ControllerRecord`` (factory, description, per-vehicle or per-subsystem scope, cost class,
spacing policy, whether it is in the default lists, the information it uses). Extend with
``register(ControllerRecord(...))`` (or the short ``register("m5", factory)``), or from an
installed package through the entry-point group ``mixedplatoon.controllers`` (each entry point
gives a ControllerRecord or a factory). A factory takes keyword options and returns an object
with ``reset(n_platoons, topology)`` and ``__call__(obs) -> (B, V) accelerations``
(physics.rollout.Controller).

Where controllers are named, a name may also be a controller given by the user
(``resolve``): ``path/to/file.py:factory`` or ``package.module:factory`` (imports and runs
that code: the user's explicit choice), or ``path/to/policy.onnx`` (controllers.onnx: an ONNX
policy with a module's observation and action contract).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from mixedplatoon.controllers.linear import ConstantTimeGap, MilanesACC
from mixedplatoon.controllers.milanes import make_acc, make_cacc
from mixedplatoon.controllers.mpc import make_mpc
from mixedplatoon.controllers.record import EXPERIMENT_LISTS, Scope
from mixedplatoon.controllers.record import ControllerRecord as ControllerRecord
from mixedplatoon.controllers.record import CostClass as CostClass
from mixedplatoon.controllers.record import UnknownControllerError as UnknownControllerError
from mixedplatoon.controllers.record import UserControllerError as UserControllerError
from mixedplatoon.physics.rollout import Controller

# feed-forward gain of `ctg-ff` on the predecessor's acceleration (docs/spec.md §6)
CTG_FF_GAIN = 0.4
# (k_s, k_v) of `ctg`, tuned on the training split (mixedplatoon.baselines, docs/evaluate.md):
# the docs/spec.md §6 probe's 0.2 / 0.6 collides behind 3 of the 129 training leaders. For
# `ctg-ff` the tuning kept 0.2 / 0.6 / 0.4 (the best grid point was 0.07 % better on the objective).
CTG_TUNED_GAINS = (0.15, 1.0)

CONTROLLERS: dict[str, tuple[Callable[..., Controller], str]] = {
    "acc": (make_acc, "ACC of Milanes & Shladover 2014 as in SUMO's MSCFModel_ACC (t_hw 1.0 s)"),
    "acc-paper": (lambda **kw: make_acc(spacing="paper", **kw),
                  "the same ACC modes and gains on the paper's spacing policy (tau* 1 s)"),
    "acc-simple": (MilanesACC, "ACC gap-control law alone, a = 0.23 (g - 2 - v) + 0.07 dv"),
    "cacc": (make_cacc, "CACC of Milanes & Shladover 2014 as in SUMO's MSCFModel_CACC (0.6 s)"),
    "cacc-paper": (lambda **kw: make_cacc(spacing="paper", **kw),
                   "the same CACC on the paper's spacing policy (tau* 1 s)"),
    "ctg": (
        lambda **kw: ConstantTimeGap(**{"spacing_gain": CTG_TUNED_GAINS[0],
                                        "speed_gain": CTG_TUNED_GAINS[1], **kw}),
        "constant time gap, a = 0.15 dd + 1.0 dv (tau* = 1 s), gains tuned on the training "
        "split (mixedplatoon tune-baselines)",
    ),
    "ctg-probe": (lambda **kw: ConstantTimeGap(**{"name": "ctg-probe", **kw}),
                  "constant time gap with the docs/spec.md §6 probe gains, a = 0.2 dd + 0.6 dv"),
    "ctg-ff": (
        lambda **kw: ConstantTimeGap(**{"feedforward_gain": CTG_FF_GAIN, "name": "ctg-ff", **kw}),
        "ctg + 0.4 x predecessor acceleration (CACC on the same spacing policy)",
    ),
    "mpc": (make_mpc, "receding-horizon QP over each subsystem (OSQP, H = 50 x 0.1 s)"),
    "lcc": (lambda **kw: _lcc(**kw),
            "leading cruise control: ctg on the vehicle ahead + feedback on the HDVs behind up to "
            "the next CAV (their gaps and speeds by V2X); the training-split tuning kept the "
            "looking-back gains at 0, 0 (docs/deep_lcc.md)"),
    "deep-lcc": (lambda **kw: _deep_lcc(**kw),
                 "DeeP-LCC: data-driven predictive QP over the whole mixed platoon (all vehicles' "
                 "speeds, CAV spacings, by V2X; T_ini 10, N 25, weights 1/0.5/0.1, lambda_g 100, "
                 "lambda_y 1e4; closed form where no bound binds, else a certified active set, "
                 "else OSQP)"),
    "rl": (lambda **kw: _rl_module(energy_weight=2.5, **kw),
           "shipped RL modules M_k (energy weight F = 2.5), one per subsystem"),
    "rl0": (lambda **kw: _rl_module(energy_weight=0.0, **kw),
            "shipped RL modules M_k^0 (no energy term, F = 0), one per subsystem"),
}
# Controllers that act on whole subsystems and so take a `strategy` (cooperative,
# non-cooperative, 2-2-1, ...): the records of scope per-subsystem. The others act per vehicle:
# a strategy changes nothing for them.
SAFETY_SUFFIX = "+safety"  # '<name>+safety': the controller behind the safety filter
SIMULATE_DEFAULT = "acc"  # `mixedplatoon simulate` and api.simulate without a controller
ENTRY_POINT_GROUP = "mixedplatoon.controllers"

_PAPER_SPACING = "paper: s* = v tau* + l, tau* = 1 s (docs/spec.md eq. 3)"
_SUBSYSTEM_INFO = ("predecessor", "subsystem leader", "every CAV of the subsystem")
_RL_SUMMARY = "own subsystem: vehicle ahead, the CAVs' states, the subsystem leader (module.spec)"
_ALL_LISTS = ("robustness", "predictive", "string-stability")
# Properties of the built-in controllers, in the experiments' table order (the defaults first;
# each experiment list, ControllerRecord.default_in, keeps this order).
_BUILTIN: dict[str, dict[str, Any]] = {
    "rl": dict(scope="per-subsystem", spacing=_PAPER_SPACING, in_defaults=True,
               information=_SUBSYSTEM_INFO, default_in=_ALL_LISTS, report_group="proposed",
               paper_label="M_k", information_summary=_RL_SUMMARY),
    "rl0": dict(scope="per-subsystem", spacing=_PAPER_SPACING, in_defaults=True,
                information=_SUBSYSTEM_INFO, default_in=("robustness",),
                report_group="ablation", paper_label="M_k^0", information_summary="as rl"),
    "ctg": dict(spacing=_PAPER_SPACING, in_defaults=True,
                default_in=("robustness", "string-stability", "frequency-sweep", "evaluate"),
                information_summary="vehicle ahead (spacing, speed)"),
    "ctg-ff": dict(spacing=_PAPER_SPACING, in_defaults=True,
                   information=("predecessor", "predecessor acceleration (V2X)"),
                   default_in=(*_ALL_LISTS, "frequency-sweep", "evaluate"),
                   information_summary="vehicle ahead (spacing, speed, acceleration by V2X)"),
    "acc": dict(spacing="constant time gap 1.0 s, 2 m standstill (SUMO MSCFModel_ACC)",
                in_defaults=True, default_in=("robustness", "string-stability", "frequency-sweep")),
    "acc-paper": dict(spacing=_PAPER_SPACING, default_in=("robustness",)),
    "cacc": dict(spacing="constant time gap 0.6 s (SUMO MSCFModel_CACC)", in_defaults=True,
                 information=("predecessor", "predecessor acceleration (V2X)"),
                 default_in=("robustness", "string-stability")),
    "cacc-paper": dict(spacing=_PAPER_SPACING,
                       information=("predecessor", "predecessor acceleration (V2X)"),
                       default_in=("robustness",)),
    "mpc": dict(scope="per-subsystem", cost="slow", spacing=_PAPER_SPACING, in_defaults=True,
                information=(*_SUBSYSTEM_INFO, "predecessor acceleration (V2X)"),
                default_in=("robustness", "string-stability")),
    "lcc": dict(spacing=_PAPER_SPACING, in_defaults=True,
                information=("predecessor", "HDVs behind up to the next CAV (V2X)"),
                default_in=("robustness", "predictive", "evaluate"),
                information_summary="vehicle ahead + the HDVs behind up to the next CAV (gaps, "
                                    "speeds by V2X)"),
    # cost slow: most steps are one batched product (the closed form), but a quick robustness
    # run (lag, delays, losses) with it behind every leader spent its time in OSQP's solve.
    # Not in the sweeps' defaults: their figures hold 8 series at most, and the predictive
    # experiment is its comparison
    "deep-lcc": dict(cost="slow", spacing=_PAPER_SPACING,
                     information=("every vehicle's speed and the CAVs' spacings (V2X)",
                                  "the head vehicle's past speed"),
                     default_in=("robustness", "predictive", "evaluate"),
                     information_summary="the whole platoon: every vehicle's speed, the head's "
                                         "past speeds, CAV spacings (V2X), and pre-collected data "
                                         "of the HDV model"),
    "acc-simple": dict(spacing="constant time gap 1.0 s, 2 m standstill"),
    "ctg-probe": dict(spacing=_PAPER_SPACING),
}
RECORDS: dict[str, ControllerRecord] = {
    n: ControllerRecord(n, CONTROLLERS[n][0], CONTROLLERS[n][1], **props)
    for n, props in _BUILTIN.items() if n in CONTROLLERS
}
SUBSYSTEM_CONTROLLERS = {n for n, r in RECORDS.items() if r.uses_strategy}
# installed plugins that could not be loaded: name -> why (named when one is asked for)
PLUGIN_ERRORS: dict[str, str] = {}
_discovered = False


def _rl_module(**options: Any) -> Controller:
    # imported on use: it loads the shipped module files
    from mixedplatoon.controllers.rl import ModuleController

    return ModuleController(**options)


def _lcc(**options: Any) -> Controller:
    from mixedplatoon.controllers.lcc import make_lcc

    return make_lcc(**options)


def _deep_lcc(**options: Any) -> Controller:
    from mixedplatoon.controllers.deep_lcc import make_deep_lcc

    return make_deep_lcc(**options)


def register(
    record: ControllerRecord | str,
    factory: Callable[..., Controller] | None = None,
    description: str = "",
    replace: bool = False,
    uses_strategy: bool = False,
) -> ControllerRecord:
    """Add a controller: a ``ControllerRecord``, or (short form) ``name, factory,
    description`` with ``uses_strategy`` for a per-subsystem one. Refuses to overwrite a
    registered name unless ``replace``. Returns the record as registered."""
    if isinstance(record, str):
        if factory is None:
            raise ValueError(f"controller {record!r}: register(name, factory) needs a factory")
        record = ControllerRecord(record, factory, description,
                                  scope="per-subsystem" if uses_strategy else "per-vehicle")
    elif not isinstance(record, ControllerRecord):
        raise ValueError(f"register() takes a ControllerRecord or a name, got {record!r}")
    key = _key(record.name)
    if not key or "," in key or key.endswith(SAFETY_SUFFIX):
        raise ValueError(f"controller name {record.name!r} is empty, holds a comma or ends "
                         f"with {SAFETY_SUFFIX!r}")
    if key in CONTROLLERS and not replace:
        raise ValueError(f"controller {key!r} is already registered")
    record = _replace(record, name=key)
    CONTROLLERS[key] = (record.factory, record.description)
    RECORDS[key] = record
    if record.uses_strategy:
        SUBSYSTEM_CONTROLLERS.add(key)
    else:
        SUBSYSTEM_CONTROLLERS.discard(key)
    return record


_replace = replace  # `replace` is also register()'s keyword


def _key(name: str) -> str:
    """Registry key: names are case-insensitive (lower case); a controller given as a path or
    module keeps its case (file systems and imports are case-sensitive)."""
    text = name.strip()
    return text if is_user_spec(text) else text.lower()


def record(name: str) -> ControllerRecord:
    """The record of a registered controller (``'<name>+safety'``: that of ``<name>``).
    A controller added to CONTROLLERS directly gets default properties (fast, per-vehicle
    unless listed in SUBSYSTEM_CONTROLLERS, not in the defaults)."""
    _discover()
    key = _key(name)
    if key not in CONTROLLERS:
        key = key.removesuffix(SAFETY_SUFFIX)
    if key not in CONTROLLERS:
        raise _unknown(name)
    factory, description = CONTROLLERS[key]
    rec = RECORDS.get(key)
    scope: Scope = "per-subsystem" if key in SUBSYSTEM_CONTROLLERS else "per-vehicle"
    if rec is None:
        return ControllerRecord(key, factory, description, scope=scope)
    if rec.factory is not factory or rec.description != description or rec.scope != scope:
        return _replace(rec, factory=factory, description=description, scope=scope)
    return rec


def records() -> tuple[ControllerRecord, ...]:
    """Every registered controller's record: the built-ins in table order, then the rest."""
    _discover()
    order = [*(n for n in RECORDS if n in CONTROLLERS),
             *(n for n in CONTROLLERS if n not in RECORDS)]
    return tuple(record(n) for n in order)


def default_controllers(experiment: str | None = None) -> tuple[str, ...]:
    """Names the experiments run when no list is given (records with ``in_defaults``); for an
    experiment with a list of its own (record.EXPERIMENT_LISTS), the records naming it in
    ``default_in``. Table order (records())."""
    if experiment is None:
        return tuple(r.name for r in records() if r.in_defaults)
    if experiment not in EXPERIMENT_LISTS:
        raise ValueError(f"no controller list {experiment!r}: use one of "
                         f"{', '.join(EXPERIMENT_LISTS)}")
    return tuple(r.name for r in records() if experiment in r.default_in)


def report_controllers(*groups: str) -> tuple[str, ...]:
    """Names of the records in these report groups (record.REPORT_GROUPS), table order; no
    group: 'proposed' and 'ablation' (the modules the experiments compare against)."""
    wanted = groups or ("proposed", "ablation")
    return tuple(r.name for r in records() if r.report_group in wanted)


def main_controller() -> str | None:
    """The controller every other one is compared against: the first 'proposed' record."""
    return next(iter(report_controllers("proposed")), None)


def paper_labels() -> dict[str, str]:
    """Registry name -> its label in the paper's tables (records with a paper_label)."""
    return {r.name: r.paper_label for r in records() if r.paper_label}


def is_slow(name: str) -> bool:
    """Whether controller ``name`` is of cost class 'slow' (False for unknown names)."""
    try:
        return record(name).cost == "slow"
    except UnknownControllerError:
        return False


def controller_names() -> tuple[str, ...]:
    _discover()
    return tuple(sorted(CONTROLLERS))


def describe() -> str:
    """'name: description' lines of every controller, for --help and `controllers` lists."""
    return "\n".join(f"{r.name}: {r.description}" for r in records())


def _unknown(name: str) -> UnknownControllerError:
    key = name.strip().lower()
    if key in PLUGIN_ERRORS:
        return UnknownControllerError(f"controller {name!r}: {PLUGIN_ERRORS[key]}")
    return UnknownControllerError(
        f"unknown CAV controller {name!r}; available: "
        f"{', '.join(n for n in controller_names() if not is_user_spec(n))} "
        f"(each also as '<name>{SAFETY_SUFFIX}'), or path/to/file.py:factory, "
        "package.module:factory, path/to/policy.onnx"
    )


def make_controller(name: str, **options: Any) -> Controller:
    """A fresh controller instance for ``name`` (case-insensitive), or for a controller given
    by the user (``resolve``: file.py:factory, package.module:factory, policy.onnx).

    A ``strategy`` option goes to subsystem controllers (rl, rl0, mpc) and is dropped for
    per-vehicle ones, whose behaviour does not depend on how CAVs are grouped. ``'<name>+safety'``
    is ``<name>`` wrapped in the safety filter (controllers.safety.SafetyFilter).
    """
    key = resolve(name)
    if key.endswith(SAFETY_SUFFIX) and key not in CONTROLLERS:
        from mixedplatoon.controllers.safety import SafetyFilter

        return SafetyFilter(make_controller(key.removesuffix(SAFETY_SUFFIX), **options),
                            name=key)
    if key not in SUBSYSTEM_CONTROLLERS:
        options.pop("strategy", None)
    ctrl = CONTROLLERS[key][0](**options)
    if not (callable(ctrl) and callable(getattr(ctrl, "reset", None))):
        raise UserControllerError(
            f"controller {name!r}: its factory returned {type(ctrl).__name__}, not a "
            "controller (an object with reset(n_platoons, topology) and __call__(obs) -> "
            "(B, V) accelerations)")
    return ctrl


def uses_strategy(name: str) -> bool:
    """Whether controller ``name`` groups CAVs into subsystems (so a strategy matters)."""
    _discover()
    return _key(name).removesuffix(SAFETY_SUFFIX) in SUBSYSTEM_CONTROLLERS


# ------------------------------------------------------------------ controllers of the user
# package.module:factory (dotted identifiers)
_MODULE_SPEC = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*$")


def is_user_spec(text: str) -> bool:
    """Whether ``text`` names a controller by code or file rather than by registered name."""
    t = text.strip().removesuffix(SAFETY_SUFFIX)
    if t.lower().endswith(".onnx"):
        return True
    head, sep, attr = t.rpartition(":")
    return bool(sep) and (head.lower().endswith(".py") or bool(_MODULE_SPEC.match(t)))


def resolve(name: str) -> str:
    """The registry key of ``name``: a registered name (or ``<name>+safety``) as it is; a
    controller given by the user (path/to/file.py:factory, package.module:factory,
    path/to/policy.onnx, each also with +safety) is loaded once per process and registered
    under its text (case kept), so a worker process given the key loads it again. Raises
    UnknownControllerError (UserControllerError for a user's controller that cannot be
    loaded) naming the problem."""
    _discover()
    key = _key(name)
    base = key.removesuffix(SAFETY_SUFFIX)
    if key in CONTROLLERS or base in CONTROLLERS:
        return key
    if not is_user_spec(name):
        raise _unknown(name)
    if base.lower().endswith(".onnx"):
        from mixedplatoon.controllers.onnx import onnx_record

        rec = onnx_record(base, base)
    else:
        rec = _code_record(base, base)
    register(rec, replace=True)
    return key


def _code_record(text: str, key: str) -> ControllerRecord:
    import importlib
    import importlib.util
    import sys

    head, _, attr = text.rpartition(":")
    if head.lower().endswith(".py"):
        path = Path(head).expanduser()
        if not path.is_file():
            raise UserControllerError(f"controller {text!r}: no file {path}")
        mod_name = "mixedplatoon_user_" + re.sub(r"\W", "_", str(path.resolve()))
        spec = importlib.util.spec_from_file_location(mod_name, path)
        if spec is None or spec.loader is None:  # pragma: no cover - a .py file always loads
            raise UserControllerError(f"controller {text!r}: cannot load {path}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = module  # dataclasses and pickling look the module up
        try:
            spec.loader.exec_module(module)
        except Exception as exc:
            sys.modules.pop(mod_name, None)
            raise UserControllerError(f"controller {text!r}: running {path} failed: "
                                      f"{type(exc).__name__}: {exc}") from exc
        where = str(path)
    else:
        try:
            module = importlib.import_module(head)
        except Exception as exc:
            raise UserControllerError(f"controller {text!r}: cannot import module {head!r}: "
                                      f"{type(exc).__name__}: {exc}") from exc
        where = f"module {head}"
    if not hasattr(module, attr):
        raise UserControllerError(f"controller {text!r}: {where} has no {attr!r}")
    return _as_record(getattr(module, attr), key, f"{where}:{attr}", f"controller {text!r}")


def _as_record(obj: Any, key: str, origin: str, what: str) -> ControllerRecord:
    """A record of a loaded ControllerRecord or factory, under ``key``."""
    if isinstance(obj, ControllerRecord):
        return _replace(obj, name=key, origin=origin)
    if not callable(obj):
        raise UserControllerError(f"{what}: {origin} is {type(obj).__name__}, not a "
                                  "controller factory or a ControllerRecord")
    doc = (getattr(obj, "__doc__", None) or "").strip().splitlines()
    return ControllerRecord(key, obj, doc[0] if doc else origin, origin=origin)


def _discover() -> None:
    """Register the installed plugins (entry-point group ``mixedplatoon.controllers``) once."""
    global _discovered
    if _discovered:
        return
    _discovered = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        load_entry_point(ep)


def load_entry_point(ep: Any) -> ControllerRecord | None:
    """Register the controller of one entry point (an importlib.metadata.EntryPoint) under
    its name; a plugin that fails to load, or takes a registered name, is recorded in
    PLUGIN_ERRORS (reported when that name is asked for) instead of breaking the registry."""
    key = ep.name.strip().lower()
    dist = getattr(getattr(ep, "dist", None), "name", None)
    origin = f"plugin {ep.value}" + (f" ({dist})" if dist else "")
    if key in CONTROLLERS:
        PLUGIN_ERRORS[key] = f"installed plugin {origin} takes a registered name: ignored"
        return None
    try:
        rec = _as_record(ep.load(), key, origin, f"installed plugin {key!r}")
    except Exception as exc:  # noqa: BLE001 - a broken plugin must not break every command
        PLUGIN_ERRORS[key] = (f"installed plugin {origin} could not be loaded: "
                              f"{type(exc).__name__}: {exc}")
        return None
    PLUGIN_ERRORS.pop(key, None)
    return register(rec)
