"""The deterministic actor of an exported module in numpy: obs (B, obs_dim) -> (B, k).

The forward pass runs on the safetensors weights (float32, the same ops as the torch export
train.export.ExportedPolicy, which is the reference in the tests). ``act_into`` runs it into
preallocated buffers; ``act`` allocates (same numbers).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mixedplatoon.module.files import ModuleFiles
from mixedplatoon.module.spec import ActionSpec, CardError, ModuleError, ModuleSpec

# the clip ufunc itself (np.clip wraps it in Python: several calls per clip)
try:
    _umath: Any = importlib.import_module("numpy._core.umath")
except ImportError:  # numpy 1.x
    _umath = importlib.import_module("numpy.core.umath")
_clip = _umath.clip


class PolicyBuffers(list):
    """NumpyPolicy.act_into's work arrays (a list, as DecisionPolicy.buffers returns) and,
    for one row, each as a 1-d view (``flat``; None for several rows)."""

    def __init__(self, arrays: list[np.ndarray]):
        super().__init__(arrays)
        self.flat = [a.reshape(-1) for a in arrays] if arrays and arrays[0].shape[0] == 1 \
            else None


class CardPolicy:
    """What a module's card and contract say of its policy: k, the observation, the action
    law (shared by NumpyPolicy and train.export.ExportedPolicy)."""

    card: dict

    @property
    def spec(self) -> ModuleSpec:
        """The module contract of this policy (module.spec.ModuleSpec)."""
        raise NotImplementedError

    @property
    def k(self) -> int:
        return int(self.card["action_dim"])

    @property
    def obs_dim(self) -> int:
        return int(self.card["obs_dim"])

    @property
    def obs_variant(self) -> str:
        return self.spec.observation.variant

    @property
    def action(self) -> ActionSpec:
        return self.spec.action


@dataclass
class NumpyPolicy(CardPolicy):
    """Actor MLP + observation normalisation of a module (module.files.read_module)."""

    card: dict
    weights: list[tuple[np.ndarray, np.ndarray]]
    activation: str
    obs_mean: np.ndarray
    obs_std: np.ndarray
    clip_obs: float | None
    low: np.ndarray
    high: np.ndarray
    path: str = ""
    module_spec: ModuleSpec | None = None  # None: read from the card
    _relu: bool = field(init=False, default=False)
    _clip_ufunc: bool = field(init=False, default=False)

    def __post_init__(self) -> None:
        if self.activation not in ("tanh", "relu"):
            raise ModuleError(f"{self.path}: unknown activation {self.activation!r}")
        self._relu = self.activation == "relu"
        # numpy's clip ufunc and the maximum/minimum pair differ only on which zero they
        # return for a bound of 0 (+0 or -0): the one call only for bounds away from 0
        self._clip_ufunc = bool(np.all(self.low != 0) and np.all(self.high != 0))
        if self.module_spec is None:
            self.module_spec = ModuleSpec.from_card(self.card, self.path or "model card")

    @property
    def spec(self) -> ModuleSpec:
        """The module contract of this policy (module.spec.ModuleSpec)."""
        assert self.module_spec is not None  # set in __post_init__
        return self.module_spec

    def buffers(self, n_rows: int) -> list[np.ndarray]:
        """Work buffers of ``act_into`` for n_rows observations."""
        bufs = [np.empty((n_rows, self.obs_dim), np.float32)] if self.clip_obs is not None \
            else []
        return PolicyBuffers(bufs + [np.empty((n_rows, w.shape[1]), np.float32)
                                     for w, _ in self.weights])

    def act_into(self, x: np.ndarray, bufs: list[np.ndarray]) -> np.ndarray:
        """Actions of observations x (B, obs_dim) float32 into ``bufs`` (returns the last)."""
        i = 0
        if self.clip_obs is not None:
            z = bufs[0]
            np.subtract(x, self.obs_mean, out=z)
            np.divide(z, self.obs_std, out=z)
            np.clip(z, -self.clip_obs, self.clip_obs, out=z)
            x, i = z, 1
        # np.dot makes the BLAS call np.matmul makes (gemv for one row, gemm for more: the
        # same bits, tests/test_decision_kernels.py) at less cost per call, for a C-contiguous
        # float32 input (else numpy's matmul, whose loop for strided inputs is its own); the
        # work buffers are. One row: the bias and the bounds on 1-d views (fewer numpy
        # steps per call).
        dot = np.dot if x.dtype == np.float32 and x.flags.c_contiguous else np.matmul
        flat = bufs.flat if isinstance(bufs, PolicyBuffers) else None
        last = len(self.weights) - 1
        for j, (w, b) in enumerate(self.weights):
            h = bufs[i + j]
            dot(x, w, h)
            hf = h if flat is None else flat[i + j]
            np.add(hf, b, hf)
            if j < last:
                if self._relu:
                    np.maximum(h, 0.0, out=h)
                else:
                    np.tanh(h, h)
            x, dot = h, np.dot
        xf = x if flat is None else flat[-1]
        if self._clip_ufunc:  # min(max(x, low), high), NaN kept: the pair below in one call
            _clip(xf, self.low, self.high, xf)
        else:
            np.maximum(xf, self.low, out=xf)
            np.minimum(xf, self.high, out=xf)
        return x

    def act(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ModuleError(
                f"{self.path}: observation of shape {x.shape}, expected (B, {self.obs_dim})"
            )
        return self.act_into(x, self.buffers(x.shape[0])).copy()


def numpy_policy(files: ModuleFiles) -> NumpyPolicy:
    """A NumpyPolicy from validated module files (module.files.ModuleFiles)."""
    card = files.card
    normalized = card["obs_normalized"]
    std = np.sqrt(files.obs_var + (card.get("obs_epsilon") or 0.0)).astype(np.float32)
    if normalized and not np.all(std > 0):
        raise CardError(f"{files.base}: obs_var + obs_epsilon has zeros: the normalisation "
                        "divides by 0")
    return NumpyPolicy(
        card=card, weights=files.layers, activation=card["activation"],
        obs_mean=files.obs_mean.astype(np.float32),
        obs_std=std, clip_obs=float(card["clip_obs"]) if normalized else None,
        low=np.asarray(card["action_low"], np.float32),
        high=np.asarray(card["action_high"], np.float32), path=str(files.base),
        module_spec=files.spec)
