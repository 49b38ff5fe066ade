"""Shared fixtures."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest


@pytest.fixture
def twin_training(tmp_path: Path) -> Callable[..., dict]:
    """Train the same module twice with one seed (256 steps), assert bit-identical exported
    weights, and return the card of the first run."""
    from safetensors.numpy import load_file

    from mixedplatoon.train.trainer import train_module

    def run(k: int, preset: Any, leaders: Any, seed: int = 7) -> dict:
        runs = [tmp_path / name for name in ("a", "b")]
        for out in runs:
            train_module(k, out, preset, leaders=leaders, timesteps=256, seed=seed,
                         progress=False, plot=False)
        wa, wb = (load_file(str(r / "module.safetensors")) for r in runs)
        assert wa.keys() == wb.keys()
        for key in wa:
            np.testing.assert_array_equal(wa[key], wb[key], err_msg=key)
        return json.loads((runs[0] / "module.json").read_text())

    return run
