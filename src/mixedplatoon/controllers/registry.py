"""Registry of CAV controllers by name: name -> factory returning a fresh Controller.

The simulate command (and later experiments) pick controllers here. Extend with
``register("m5", factory)``; a factory takes keyword options and returns an object with
``reset(n_platoons, topology)`` and ``__call__(obs) -> (B, V) accelerations``.
"""

from __future__ import annotations

from collections.abc import Callable

from mixedplatoon.controllers.linear import ConstantTimeGap, MilanesACC
from mixedplatoon.physics.rollout import Controller

CTG_FF_GAIN = 0.4  # feed-forward gain of `ctg-ff` on the predecessor's acceleration (SPEC 6)

CONTROLLERS: dict[str, tuple[Callable[..., Controller], str]] = {
    "acc": (MilanesACC, "Milanes & Shladover 2014 ACC gap control (SUMO gains 0.23 / 0.07)"),
    "ctg": (ConstantTimeGap, "constant time gap, a = 0.2 dd + 0.6 dv (tau* = 1 s)"),
    "ctg-ff": (
        lambda **kw: ConstantTimeGap(**{"feedforward_gain": CTG_FF_GAIN, "name": "ctg-ff", **kw}),
        "ctg + 0.4 x predecessor acceleration (CACC on the same spacing policy)",
    ),
}


class UnknownControllerError(KeyError, ValueError):
    """A controller name that is not registered."""

    def __str__(self) -> str:
        return str(self.args[0])


def register(
    name: str, factory: Callable[..., Controller], description: str = "", replace: bool = False
) -> None:
    """Add a controller factory under ``name``; refuses to overwrite unless ``replace``."""
    key = name.strip().lower()
    if key in CONTROLLERS and not replace:
        raise ValueError(f"controller {key!r} is already registered")
    CONTROLLERS[key] = (factory, description)


def controller_names() -> tuple[str, ...]:
    return tuple(sorted(CONTROLLERS))


def make_controller(name: str, **options) -> Controller:
    """A fresh controller instance for ``name`` (case-insensitive)."""
    key = name.strip().lower()
    if key not in CONTROLLERS:
        raise UnknownControllerError(
            f"unknown CAV controller {name!r}; available: {', '.join(controller_names())}"
        )
    return CONTROLLERS[key][0](**options)
