"""Registry of CAV controllers by name: name -> factory returning a fresh Controller.

The simulate command (and later experiments) pick controllers here. Extend with
``register("m5", factory)``; a factory takes keyword options and returns an object with
``reset(n_platoons, topology)`` and ``__call__(obs) -> (B, V) accelerations``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mixedplatoon.controllers.linear import ConstantTimeGap, MilanesACC
from mixedplatoon.controllers.milanes import make_acc, make_cacc
from mixedplatoon.controllers.mpc import make_mpc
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
    "rl": (lambda **kw: _rl_module(energy_weight=2.5, **kw),
           "shipped RL modules M_k (energy weight F = 2.5), one per subsystem"),
    "rl0": (lambda **kw: _rl_module(energy_weight=0.0, **kw),
            "shipped RL modules M_k^0 (no energy term, F = 0), one per subsystem"),
}
# Controllers that act on whole subsystems and so take a `strategy` (cooperative,
# non-cooperative, 2-2-1, ...). The others act per vehicle: a strategy changes nothing for them.
SUBSYSTEM_CONTROLLERS = {"mpc", "rl", "rl0"}
SAFETY_SUFFIX = "+safety"  # '<name>+safety': the controller behind the safety filter


def _rl_module(**options: Any) -> Controller:
    # imported on use: it loads the shipped module files
    from mixedplatoon.controllers.rl import ModuleController

    return ModuleController(**options)


class UnknownControllerError(KeyError, ValueError):
    """A controller name that is not registered."""

    def __str__(self) -> str:
        return str(self.args[0])


def register(
    name: str,
    factory: Callable[..., Controller],
    description: str = "",
    replace: bool = False,
    uses_strategy: bool = False,
) -> None:
    """Add a controller factory under ``name``; refuses to overwrite unless ``replace``."""
    key = name.strip().lower()
    if key in CONTROLLERS and not replace:
        raise ValueError(f"controller {key!r} is already registered")
    CONTROLLERS[key] = (factory, description)
    if uses_strategy:
        SUBSYSTEM_CONTROLLERS.add(key)


def controller_names() -> tuple[str, ...]:
    return tuple(sorted(CONTROLLERS))


def make_controller(name: str, **options: Any) -> Controller:
    """A fresh controller instance for ``name`` (case-insensitive).

    A ``strategy`` option goes to subsystem controllers (rl, rl0, mpc) and is dropped for
    per-vehicle ones, whose behaviour does not depend on how CAVs are grouped. ``'<name>+safety'``
    is ``<name>`` wrapped in the safety filter (controllers.safety.SafetyFilter).
    """
    key = name.strip().lower()
    if key.endswith(SAFETY_SUFFIX) and key.removesuffix(SAFETY_SUFFIX) in CONTROLLERS:
        from mixedplatoon.controllers.safety import SafetyFilter

        return SafetyFilter(make_controller(key.removesuffix(SAFETY_SUFFIX), **options),
                            name=key)
    if key not in CONTROLLERS:
        raise UnknownControllerError(
            f"unknown CAV controller {name!r}; available: {', '.join(controller_names())} "
            f"(each also as '<name>{SAFETY_SUFFIX}')"
        )
    if key not in SUBSYSTEM_CONTROLLERS:
        options.pop("strategy", None)
    return CONTROLLERS[key][0](**options)


def uses_strategy(name: str) -> bool:
    """Whether controller ``name`` groups CAVs into subsystems (so a strategy matters)."""
    return name.strip().lower() in SUBSYSTEM_CONTROLLERS

