"""Reading a module file pair (``.safetensors`` + ``.json``) without running any code.

safetensors holds only tensors (no pickle) and the card is JSON, so a module from a stranger
is safe to load; it is then validated (module.card) and refused, with the file and field
named, if it cannot control.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mixedplatoon.module.card import check_tensors
from mixedplatoon.module.spec import ModuleError, ModuleSpec


@dataclass(frozen=True)
class ModuleFiles:
    """A validated module: its card, spec and actor tensors (float32; obs_var float64)."""

    base: Path
    card: dict
    spec: ModuleSpec
    layers: list[tuple[np.ndarray, np.ndarray]]  # (W (in, out), b), hidden layers then head
    obs_mean: np.ndarray
    obs_var: np.ndarray
    log_std: np.ndarray | None


def module_file_paths(path: str | Path) -> tuple[Path, Path, Path]:
    """(base, .safetensors, .json) of a module given with or without a suffix."""
    base = Path(path)
    if base.suffix in (".safetensors", ".json"):
        base = base.with_suffix("")
    return base, base.with_suffix(".safetensors"), base.with_suffix(".json")


def read_card(path: str | Path) -> dict:
    """The validated model card of the module at ``path``."""
    _, _, js = module_file_paths(path)
    if not js.exists():
        raise ModuleError(f"module file {js} not found")
    try:
        card = json.loads(js.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModuleError(f"{js}: model card is not valid JSON ({exc})") from exc
    ModuleSpec.from_card(card, str(js))  # validates every field
    return card


def read_module(path: str | Path, expect_k: int | None = None) -> ModuleFiles:
    """Load and validate ``<path>.safetensors`` + ``<path>.json`` (no pickle)."""
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    base, st, js = module_file_paths(path)
    for p in (st, js):
        if not p.exists():
            raise ModuleError(f"module file {p} not found")
    card = read_card(base)
    k = card["action_dim"]
    if expect_k is not None and k != expect_k:
        raise ModuleError(f"{base}: this module controls {k} CAVs, not {expect_k} (M_{k} file)")
    try:
        tensors = load_file(str(st))
    except (SafetensorError, OSError, ValueError) as exc:
        raise ModuleError(f"{st}: corrupt or unreadable weights ({exc})") from exc
    layers, mean, var = check_tensors(tensors, card, str(st))
    log_std = tensors.get("log_std")
    return ModuleFiles(base, card, ModuleSpec.from_card(card, str(js)), layers, mean,
                       var, None if log_std is None else np.asarray(log_std))
