"""The shipped module sets (``resources/modules/<preset>/M<k>[_0]``) and their specs."""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from mixedplatoon.module.spec import ModuleError, ModuleSpec
from mixedplatoon.units import MAX_MODULE_SIZE


def modules_root() -> Path:
    return Path(str(resources.files("mixedplatoon.resources").joinpath("modules")))


def module_name(k: int, energy_weight: float) -> str:
    return f"M{k}" if energy_weight > 0 else f"M{k}_0"


def check_module_size(k: Any) -> int:
    try:
        k_int = int(k)
    except (TypeError, ValueError):
        raise ModuleError(f"module size {k!r} is not an integer 1..{MAX_MODULE_SIZE}") from None
    if k_int != k or not 1 <= k_int <= MAX_MODULE_SIZE:
        raise ModuleError(f"unknown module size {k!r}: modules are M_1..M_{MAX_MODULE_SIZE}")
    return k_int


def shipped_presets() -> tuple[str, ...]:
    return tuple(sorted(p.name for p in modules_root().iterdir() if p.is_dir()))


def module_path(k: int, energy_weight: float = 2.5, preset: str = "default",
                root: str | Path | None = None) -> Path:
    """Base path (without suffix) of a shipped or user module."""
    k = check_module_size(k)
    base = Path(root) if root is not None else modules_root() / preset
    return base / module_name(k, energy_weight)


def shipped_spec(k: int, preset: str = "default", energy_weight: float = 2.5) -> ModuleSpec:
    """The contract (observation layout, action law) of the shipped module M_k of ``preset``,
    read from its model card."""
    from mixedplatoon.module.files import read_card

    return ModuleSpec.from_card(read_card(module_path(k, energy_weight, preset)))
