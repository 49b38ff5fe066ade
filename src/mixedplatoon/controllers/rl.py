"""The trained control modules M_k as a CAV controller for any topology (paper Sec. 2).

``ModuleController`` decomposes the platoon (topology.decompose, with a strategy) and, at
reset, compiles one decision per subsystem (module.decision): the module's observation
(module.spec layout), the numpy forward pass of the shipped policy of its size, the residual
prior and the braking-distance cap, with the subsystem's columns, buffers and kernels fixed
(numba where it is installed, else Python scalar math: module.decision.BACKEND). It calls the
training environment's observe and command functions (module.ops), so the numbers are the
same bit for bit. A non-finite command is
an error naming the controller and the step (module.decision.NonFiniteCommandError).

Shipped modules live in ``mixedplatoon/resources/modules/<preset>/M<k>`` (energy weight 2.5)
and ``M<k>_0`` (energy weight 0), each a ``.safetensors`` + ``.json`` model card; a file that
cannot control (non-finite weights, a card outside the schema) is refused on load.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mixedplatoon.module.decision import CompiledDecision, NonFiniteCommandError, compile_decision
from mixedplatoon.module.files import read_module
from mixedplatoon.module.policy import NumpyPolicy, numpy_policy
from mixedplatoon.module.shipped import (
    check_module_size,
    module_name,
    module_path,
    modules_root,
)
from mixedplatoon.module.spec import MODULE_FORMAT, ModuleError
from mixedplatoon.module.v2x import (
    RecordedAhead,
    V2XError,
    connected_vehicle_ahead,
    no_vehicle_ahead,
    uses_v2x,
)
from mixedplatoon.physics.rollout import LeaderProfiles, Observation
from mixedplatoon.topology import Subsystem, decompose

__all__ = ["MODULE_FORMAT", "ModuleController", "ModuleError", "NonFiniteCommandError",
           "NumpyPolicy", "check_module_size", "load_module", "load_numpy_policy",
           "module_name", "module_path", "modules_root"]


def load_numpy_policy(path: str | Path, expect_k: int | None = None) -> NumpyPolicy:
    """Load ``<path>.safetensors`` + ``<path>.json`` (no pickle), validated (module.card)."""
    return numpy_policy(read_module(path, expect_k))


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

    A module with the V2X option (module.v2x, block ``v2x_ahead``) observes the nearest CAV
    in front of its subsystem's leader; a subsystem without one raises V2XError at reset,
    naming it, unless ``leader_ahead`` (a module.v2x.RecordedAhead, or LeaderProfiles, of one
    recorded vehicle ahead of each platoon leader) gives the first subsystem its broadcast, or
    ``fallback_preset`` names the shipped module set (e.g. 'default') that drives such
    subsystems instead (an explicit choice: nothing falls back by default).
    """

    def __init__(self, energy_weight: float = 2.5, strategy: str | None = None,
                 preset: str = "default", modules_dir: str | Path | None = None,
                 leader_ahead: RecordedAhead | LeaderProfiles | None = None,
                 fallback_preset: str | None = None):
        self.energy_weight = float(energy_weight)
        self.strategy = strategy
        self.preset = preset
        self.modules_dir = modules_dir
        self.name = "rl" if self.energy_weight > 0 else "rl0"
        self.subsystems: list[Subsystem] = []
        self.policies: list[NumpyPolicy] = []
        self.decisions: list[CompiledDecision] = []
        self.fallback_preset = fallback_preset
        self.leader_ahead = (leader_ahead if leader_ahead is None
                             or isinstance(leader_ahead, RecordedAhead)
                             else RecordedAhead.from_profiles(leader_ahead))

    def reset(self, n_platoons: int, topology: tuple[int, ...]) -> None:
        self.subsystems = decompose(topology, strategy=self.strategy)
        self.policies = [self.policy_for(s.size) for s in self.subsystems]
        sources = []
        for i, (sub, policy) in enumerate(zip(self.subsystems, self.policies, strict=True)):
            try:
                sources.append(self._ahead_of(i, sub, policy, topology))
            except V2XError:
                if self.fallback_preset is None:
                    raise
                self.policies[i] = load_module(sub.size, self.energy_weight,
                                               self.fallback_preset, self.modules_dir)
                sources.append(self._ahead_of(i, sub, self.policies[i], topology))
        self.decisions = [compile_decision(p, s, n_platoons, self.name, src)
                          for s, p, src in zip(self.subsystems, self.policies, sources,
                                               strict=True)]

    def _ahead_of(self, i: int, sub: Subsystem, policy: NumpyPolicy,
                  topology: tuple[int, ...]) -> int | RecordedAhead | None:
        """The V2X block's source of subsystem ``i`` (None: its module has no V2X option)."""
        if not uses_v2x(policy.spec):
            return None
        vehicle = connected_vehicle_ahead(topology, sub.leader)
        if vehicle is not None:
            return vehicle
        if sub.leader == 0 and self.leader_ahead is not None:
            return self.leader_ahead
        raise no_vehicle_ahead(i, sub.leader, sub.cavs, topology)

    def policy_for(self, k: int) -> NumpyPolicy:
        """The module that drives subsystems of k CAVs."""
        return load_module(k, self.energy_weight, self.preset, self.modules_dir)

    def __call__(self, obs: Observation) -> np.ndarray:
        s = obs.speed
        # zeros in the layout of the state arrays (one row: C and F order at once, and
        # np.zeros costs less than np.zeros_like)
        a = np.zeros(s.shape) if s.shape[0] == 1 else np.zeros_like(s)
        for decide in self.decisions:
            decide(obs, a)
        return a
