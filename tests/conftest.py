"""Shared fixtures."""

from __future__ import annotations

import json
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

# A shell starts a background job ('cmd &') with SIGINT ignored, and every child inherits that:
# the commands the Ctrl-C tests start would then never see it. A handler (unlike SIG_IGN) is
# reset to the default at exec, so each child gets Python's own KeyboardInterrupt.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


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


def _adversarial_leaders(seed: int, n: int, steps: int) -> Any:
    """n leaders that switch between full braking, full acceleration and a random value in
    segments of 1-39 steps (speeds kept in [0, 40] m/s): the safety-filter property tests."""
    from mixedplatoon.physics.rollout import LeaderProfiles
    from mixedplatoon.units import ACCEL_MAX_MPS2, ACCEL_MIN_MPS2, DT_S

    rng = np.random.default_rng(seed)
    a = np.empty((n, steps - 1))
    for b in range(n):
        t = 0
        while t < steps - 1:
            seg = int(rng.integers(1, 40))
            a[b, t:t + seg] = rng.choice([ACCEL_MIN_MPS2, ACCEL_MAX_MPS2, rng.uniform(-2, 2)])
            t += seg
    speed = np.empty((n, steps))
    speed[:, 0] = rng.uniform(0.0, 30.0, n)
    for t in range(steps - 1):
        speed[:, t + 1] = np.clip(speed[:, t] + a[:, t] * DT_S, 0.0, 40.0)
    return LeaderProfiles.from_speeds(list(speed))


@pytest.fixture(scope="session")
def adversarial_leaders() -> Callable[[int, int, int], Any]:
    """The adversarial leader maker (session scope: usable inside hypothesis tests)."""
    return _adversarial_leaders


@pytest.fixture
def registry_state():
    """The controller registry's dictionaries restored after the test (registrations are
    process-global)."""
    from mixedplatoon.controllers import registry as R

    saved = (dict(R.CONTROLLERS), dict(R.RECORDS), set(R.SUBSYSTEM_CONTROLLERS),
             dict(R.PLUGIN_ERRORS), R._discovered)
    yield
    for live, old in zip((R.CONTROLLERS, R.RECORDS, R.SUBSYSTEM_CONTROLLERS, R.PLUGIN_ERRORS),
                         saved[:4], strict=True):
        live.clear()
        live.update(old)
    R._discovered = saved[4]
