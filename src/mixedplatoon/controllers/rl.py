"""The trained control modules M_k as a CAV controller for any topology (paper Sec. 2).

``ModuleController`` decomposes the platoon (topology.decompose, with a strategy), and at every
step feeds each subsystem's state through the same observation function the training
environment uses (env.observation.observation_from_platoon) into the shipped policy of its size.
The policy forward pass runs in numpy (the exported MLP's weights), which is what makes a
control decision take microseconds; `train.export.ExportedPolicy.act` (torch) gives the same
actions and is the reference in the tests.

The card's action variant (env.action) is applied the same way as in training: for
'residual-ctgff' the policy output is a residual added to the ctg-ff prior computed by
env.action.command_from_platoon from the same subsystem state.

Shipped modules live in ``mixedplatoon/resources/modules/<preset>/M<k>`` (energy weight 2.5)
and ``M<k>_0`` (energy weight 0), each a ``.safetensors`` + ``.json`` model card.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from mixedplatoon.env.action import ActionError, ActionSpec, command_from_platoon
from mixedplatoon.env.history import HistorySpec, LeaderHistory
from mixedplatoon.env.observation import observation_from_platoon
from mixedplatoon.physics.rollout import Observation
from mixedplatoon.topology import decompose
from mixedplatoon.units import MAX_MODULE_SIZE

MODULE_FORMAT = "mixedplatoon-module-v1"


class ModuleError(ValueError):
    """A module size, file or card that cannot be used."""


def modules_root() -> Path:
    return Path(str(resources.files("mixedplatoon.resources").joinpath("modules")))


def module_name(k: int, energy_weight: float) -> str:
    return f"M{k}" if energy_weight > 0 else f"M{k}_0"


def check_module_size(k) -> int:
    try:
        k_int = int(k)
    except (TypeError, ValueError):
        raise ModuleError(f"module size {k!r} is not an integer 1..{MAX_MODULE_SIZE}") from None
    if k_int != k or not 1 <= k_int <= MAX_MODULE_SIZE:
        raise ModuleError(f"unknown module size {k!r}: modules are M_1..M_{MAX_MODULE_SIZE}")
    return k_int


def module_path(k: int, energy_weight: float = 2.5, preset: str = "default",
                root: str | Path | None = None) -> Path:
    """Base path (without suffix) of a shipped or user module."""
    k = check_module_size(k)
    base = Path(root) if root is not None else modules_root() / preset
    return base / module_name(k, energy_weight)


@dataclass
class NumpyPolicy:
    """Deterministic actor of an exported module: obs (B, obs_dim) -> actions (B, k), numpy."""

    card: dict
    weights: list[tuple[np.ndarray, np.ndarray]]
    activation: str
    obs_mean: np.ndarray
    obs_std: np.ndarray
    clip_obs: float | None
    low: np.ndarray
    high: np.ndarray
    path: str = ""
    action: ActionSpec = ActionSpec()

    @property
    def k(self) -> int:
        return int(self.card["action_dim"])

    @property
    def obs_variant(self) -> str:
        return str(self.card.get("obs_variant", "paper"))

    def act(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.card["obs_dim"]:
            raise ModuleError(
                f"{self.path}: observation of shape {x.shape}, expected (B, {self.card['obs_dim']})"
            )
        if self.clip_obs is not None:
            x = np.clip((x - self.obs_mean) / self.obs_std, -self.clip_obs, self.clip_obs)
        act = np.tanh if self.activation == "tanh" else (lambda z: np.maximum(z, 0.0))
        for i, (w, b) in enumerate(self.weights):
            x = x @ w + b
            if i < len(self.weights) - 1:
                x = act(x)
        return np.clip(x, self.low, self.high)


def load_numpy_policy(path: str | Path, expect_k: int | None = None) -> NumpyPolicy:
    """Load ``<path>.safetensors`` + ``<path>.json`` (no pickle) with clear errors."""
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    base = Path(path)
    if base.suffix in (".safetensors", ".json"):
        base = base.with_suffix("")
    st, js = base.with_suffix(".safetensors"), base.with_suffix(".json")
    for p in (st, js):
        if not p.exists():
            raise ModuleError(f"module file {p} not found")
    try:
        card = json.loads(js.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModuleError(f"{js}: model card is not valid JSON ({exc})") from exc
    if not isinstance(card, dict) or card.get("format") != MODULE_FORMAT:
        raise ModuleError(f"{js}: not a mixedplatoon module card (format {MODULE_FORMAT})")
    try:
        tensors = load_file(str(st))
    except (SafetensorError, OSError, ValueError) as exc:
        raise ModuleError(f"{st}: corrupt or unreadable weights ({exc})") from exc
    k = int(card.get("action_dim", -1))
    if expect_k is not None and k != expect_k:
        raise ModuleError(f"{base}: this module controls {k} CAVs, not {expect_k} (M_{k} file)")
    try:
        layers = [(tensors[f"actor.{i}.weight"].T.astype(np.float32),
                   tensors[f"actor.{i}.bias"].astype(np.float32))
                  for i in range(int(card["n_layers"]))]
        layers.append((tensors["action.weight"].T.astype(np.float32),
                       tensors["action.bias"].astype(np.float32)))
        mean = tensors["obs_mean"].astype(np.float32)
        var = tensors["obs_var"].astype(np.float64)
    except KeyError as exc:
        raise ModuleError(f"{st}: missing tensor {exc}") from exc
    if layers[0][0].shape[0] != card["obs_dim"] or layers[-1][0].shape[1] != k:
        raise ModuleError(f"{st}: weight shapes do not match the card's obs_dim/action_dim")
    try:
        action = ActionSpec.from_card(card)
    except ActionError as exc:
        raise ModuleError(f"{js}: {exc}") from exc
    normalized = bool(card.get("obs_normalized"))
    std = np.sqrt(var + (card.get("obs_epsilon") or 0.0)).astype(np.float32)
    return NumpyPolicy(
        card=card, weights=layers, activation=card["activation"], obs_mean=mean, obs_std=std,
        clip_obs=float(card["clip_obs"]) if normalized else None,
        low=np.asarray(card["action_low"], np.float32),
        high=np.asarray(card["action_high"], np.float32), path=str(base), action=action,
    )


_CACHE: dict[str, NumpyPolicy] = {}


def load_module(k: int, energy_weight: float = 2.5, preset: str = "default",
                root: str | Path | None = None) -> NumpyPolicy:
    """The module M_k (energy weight > 0) or M_k^0 (= 0), cached per process."""
    path = module_path(k, energy_weight, preset, root)
    key = str(path)
    if key not in _CACHE:
        _CACHE[key] = load_numpy_policy(path, expect_k=check_module_size(k))
    return _CACHE[key]


class ModuleController:
    """CAV controller: each subsystem of the topology driven by its module M_k (cooperative).

    strategy: None/'cooperative' (runs cut into M_5 + remainder), 'non-cooperative' (all M_1),
    or a partition like '2-2-1' applied to every CAV run (must sum to the run's length).
    """

    def __init__(self, energy_weight: float = 2.5, strategy: str | None = None,
                 preset: str = "default", modules_dir: str | Path | None = None):
        self.energy_weight = float(energy_weight)
        self.strategy = strategy
        self.preset = preset
        self.modules_dir = modules_dir
        self.name = "rl" if self.energy_weight > 0 else "rl0"
        self.subsystems = []
        self.policies: list[NumpyPolicy] = []
        self.histories: list[LeaderHistory | None] = []  # env.history buffers per subsystem

    def reset(self, n_platoons: int, topology) -> None:
        self.subsystems = decompose(topology, strategy=self.strategy)
        self.policies = [load_module(s.size, self.energy_weight, self.preset, self.modules_dir)
                         for s in self.subsystems]

    def _history_block(self, i: int, obs: Observation, sub, policy) -> np.ndarray | None:
        spec = HistorySpec.from_card(policy.card.get("history"))
        if spec is None:
            return None
        v, acc = obs.speed[:, sub.leader], obs.accel[:, sub.leader]
        if obs.step == 0 or len(self.histories) != len(self.subsystems):
            self.histories = [None] * len(self.subsystems)  # a new run: no past yet
        if self.histories[i] is None:
            self.histories[i] = LeaderHistory(spec, v.shape[0])
            self.histories[i].reset(np.arange(v.shape[0]), v, acc)
        else:
            self.histories[i].push(v, acc)
        return self.histories[i].block()

    def __call__(self, obs: Observation) -> np.ndarray:
        a = np.zeros_like(obs.speed)
        for i, (sub, policy) in enumerate(zip(self.subsystems, self.policies, strict=True)):
            x = observation_from_platoon(obs, sub, policy.obs_variant)
            hist = self._history_block(i, obs, sub, policy)
            if hist is not None:
                x = np.concatenate([x, hist], axis=1)
            a[:, list(sub.cavs)] = command_from_platoon(policy.act(x), obs, sub, policy.action)
        return a

