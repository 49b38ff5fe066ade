"""The compiled decision of one subsystem: observation, policy, prior and cap in one call.

``compile_decision(policy, subsystem, n_rows)`` runs at the controller's reset. It fixes the
subsystem's columns (the module leader and its k CAVs are consecutive vehicles), one
observation buffer, the policy's work buffers and the backend's kernels with their arguments
packed once (module.ops.observe_arguments, kernel_law_arguments), so a step is three calls on
the platoon's arrays as they are: module.ops.observe_rows into the buffer, the policy's
forward pass into its buffers, and module.cap.decide_rows, which writes the commands and
counts the non-finite ones. No slice, dict or dataclass is built per step. The kernels are the
'numba' or 'scalar' (Python floats; rows * k <= SCALAR_MAX_CAVS, else numpy) backend of
module.ops.observe_into and module.ops.command, the functions the training env calls, so every
backend gives the same numbers bit for bit (tests/test_module_contract.py,
tests/test_decision_kernels.py); the 'numpy' backend and layouts with extra blocks take the
vectorised path. benchmarks/bench_controllers.py times them side by side.

The policy is any ``DecisionPolicy`` (``spec``, ``path``, ``buffers(n_rows)``,
``act_into(x, buffers)``): module.policy.NumpyPolicy, or train.guided's sampling policy.
"""

from __future__ import annotations

import os
from typing import Any, Protocol

import numpy as np

from mixedplatoon.module.ops import (
    ObservationBuilder,
    kernel_law_arguments,
    law_arguments,
    law_backend,
    law_kernel,
    observe_arguments,
    observe_into,
    observe_kernel,
)
from mixedplatoon.module.spec import ModuleError, ModuleSpec
from mixedplatoon.module.v2x import (
    AheadInputs,
    RecordedAhead,
    V2XError,
    ahead_inputs,
    uses_v2x,
)
from mixedplatoon.physics.rollout import NonFiniteCommandError as _RolloutNonFinite
from mixedplatoon.physics.rollout import Observation
from mixedplatoon.topology import Subsystem

SCALAR_MAX_CAVS = 5  # scalar backend: rows * k up to this in Python floats, else numpy
DECISION_BACKENDS = ("auto", "numba", "scalar", "numpy")
BACKEND_ENV = "MIXEDPLATOON_DECISION_BACKEND"
# Backend of new decisions: 'numba' (the kernels compiled: the fastest per call; the
# compilation costs seconds once per process, and no compiled code is cached on disk:
# docs/modules.md), 'scalar' (the same kernels in Python floats; numpy for larger batches),
# 'numpy' (vectorised), or 'auto': numba where it imports (the optional extra), else scalar.
# The environment variable MIXEDPLATOON_DECISION_BACKEND sets it for a process. Every
# backend gives the same commands bit for bit.
BACKEND = os.environ.get(BACKEND_ENV, "auto")
_NUMBA: list[bool] = []  # whether numba imports, found once per process


def numba_available() -> bool:
    """Whether the optional numba extra imports in this process (tried once)."""
    if not _NUMBA:
        try:
            import numba  # noqa: F401
        except ImportError:
            _NUMBA.append(False)
        else:
            _NUMBA.append(True)
    return _NUMBA[0]


def resolve_backend(name: str) -> str:
    """The backend a decision runs on for the setting ``name`` ('auto': numba if it imports,
    else scalar)."""
    if name not in DECISION_BACKENDS:
        raise ModuleError(f"unknown decision backend {name!r} (module.decision.BACKEND or "
                          f"{BACKEND_ENV}): {', '.join(DECISION_BACKENDS)}")
    if name == "auto":
        return "numba" if numba_available() else "scalar"
    return name


class DecisionPolicy(Protocol):
    """What the compiled decision needs of a policy (module.policy.NumpyPolicy has it)."""

    @property
    def spec(self) -> ModuleSpec: ...

    @property
    def path(self) -> str: ...

    def buffers(self, n_rows: int) -> list[np.ndarray]: ...

    def act_into(self, x: np.ndarray, bufs: list[np.ndarray]) -> np.ndarray: ...


class NonFiniteCommandError(ModuleError, _RolloutNonFinite):
    """A controller produced a NaN/inf command (names the controller, step and vehicle)."""


class CompiledDecision:
    """Commands of one subsystem's k CAVs into the platoon's command array, per step."""

    def __init__(self, policy: DecisionPolicy, leader: int, cavs: tuple[int, ...], n_rows: int,
                 name: str = "module", ahead: int | RecordedAhead | None = None):
        spec = policy.spec
        k = spec.k
        if len(cavs) != k or tuple(cavs) != tuple(range(leader + 1, leader + 1 + k)):
            raise ModuleError(f"M_{k} needs {k} consecutive CAVs behind vehicle {leader}, "
                              f"got {cavs}")
        self.policy, self.spec, self.name = policy, spec, name
        self.k, self.leader, self.n_rows = k, leader, int(n_rows)
        self.cav = slice(leader + 1, leader + 1 + k)  # the CAV columns
        self.pred = slice(leader, leader + k)  # their predecessors' columns
        self.buf = np.zeros((self.n_rows, spec.obs_dim), np.float32)
        self.extra = ObservationBuilder(spec, self.n_rows)  # blocks' state, buffer views
        # the V2X block's source (module.v2x): the vehicle index of the nearest connected
        # vehicle ahead of the leader, or the recorded broadcast ahead of the platoon leader
        self.ahead = ahead if uses_v2x(spec) else None
        if isinstance(self.ahead, RecordedAhead) and self.ahead.n_rows != self.n_rows:
            raise V2XError(f"controller {name}: recorded vehicles ahead for "
                           f"{self.ahead.n_rows} platoons, reset() was called for {self.n_rows}")
        self.work = policy.buffers(self.n_rows)
        self.act_into = policy.act_into
        law = spec.action
        self.uses_state = law.uses_state  # a prior and/or the cap: not the raw output
        self.backend = resolve_backend(BACKEND)
        if self.backend == "scalar" and self.n_rows * k > SCALAR_MAX_CAVS:
            self.backend = "numpy"
        # the kernels (module.ops: observe_rows, module.cap.decide_rows) read the platoon's
        # (B, V) arrays at the subsystem's columns, with their arguments packed here once
        kernels = self.backend != "numpy"
        self.observe_rows: Any = observe_kernel(self.backend) if kernels else None
        self.obs_args = observe_arguments(spec, leader + 1, leader, leader + 1)
        self.fast_observe = kernels and not spec.observation.extra
        self.decide_rows: Any = law_kernel(self.backend) if kernels and self.uses_state else None
        self.law_args = kernel_law_arguments(law, leader + 1, leader, leader + 1)
        # the numpy law on the CAVs' columns (kernels: decide_rows; 'direct': the output)
        self.law = law_backend("numpy") if self.uses_state and not kernels else None
        self.numpy_law_args = law_arguments(law)
        self.n_vehicles = leader + 1 + k  # the observation's columns the decision reads

    def _check_rows(self, obs: Observation) -> None:
        shape = obs.speed.shape
        if shape[0] != self.n_rows:
            raise ModuleError(f"controller {self.name}: observation of {shape[0]} "
                              f"platoons, reset() was called for {self.n_rows}")
        if len(shape) != 2 or shape[1] < self.n_vehicles:
            raise ModuleError(f"controller {self.name}: observation of shape {shape}, M_{self.k} "
                              f"drives vehicles {self.cav.start}..{self.cav.stop - 1}")

    def observe(self, obs: Observation) -> np.ndarray:
        """The policy input (n_rows, obs_dim) float32 of this step (the shared buffer)."""
        cav = self.cav
        return self._observe(obs, obs.speed[:, cav], obs.gap[:, cav], obs.dv[:, cav],
                             obs.dd[:, cav])

    def _observe(self, obs: Observation, speed: np.ndarray, gap: np.ndarray, dv: np.ndarray,
                 dd: np.ndarray) -> np.ndarray:
        self._check_rows(obs)
        a = obs.accel
        if self.observe_rows is not None and not self.spec.observation.extra:
            self.observe_rows(obs.speed, obs.gap, obs.dv, obs.dd, a, a, self.obs_args, self.buf)
            return self.buf
        return observe_into(self.spec, self.buf, speed, gap, dv, dd, a[:, self.leader],
                            a[:, self.cav], step=obs.step,
                            v2x_ahead=None if self.ahead is None else self.v2x_inputs(obs),
                            extra_state=self.extra, backend=self.backend)

    def v2x_inputs(self, obs: Observation) -> AheadInputs | None:
        """The V2X block's quantities of this step (None without the V2X option)."""
        src = self.ahead
        if src is None:
            return None
        if isinstance(src, RecordedAhead):  # at the message's step (obs.step: delay included)
            x, v, a = src.state(slice(None), obs.step)
        else:
            x, v, a = obs.position[:, src], obs.speed[:, src], obs.accel[:, src]
        return ahead_inputs(x, v, a, obs.position[:, self.leader])

    def __call__(self, obs: Observation, out: np.ndarray) -> None:
        """Write the k commands of every row into ``out[:, cavs]`` (m/s^2, before the
        simulator's own bounds). Raises NonFiniteCommandError on a NaN/inf command."""
        decide = self.decide_rows
        if self.fast_observe and decide is not None:
            # the kernels' path: the observation, the policy and the law on the platoon's
            # arrays as they are (no slices, no checks but the shape and the kernel's count)
            self._check_rows(obs)
            a, v = obs.accel, obs.speed
            self.observe_rows(v, obs.gap, obs.dv, obs.dd, a, a, self.obs_args, self.buf)
            u = self.act_into(self.buf, self.work)
            if decide(u, obs.dd, obs.dv, a, obs.gap, v, v, self.law_args, out):
                self._raise(obs, out[:, self.cav])
            return
        cav = self.cav
        # the CAVs' columns, sliced once for the observation and the law
        speed, gap, dv, dd = obs.speed[:, cav], obs.gap[:, cav], obs.dv[:, cav], obs.dd[:, cav]
        u = self.act_into(self._observe(obs, speed, gap, dv, dd), self.work)
        if decide is not None:
            if decide(u, obs.dd, obs.dv, obs.accel, obs.gap, obs.speed, obs.speed,
                      self.law_args, out):
                self._raise(obs, out[:, cav])
            return
        if self.law is None:
            out[:, cav] = u
        else:
            pred = self.pred
            self.law(u, dd, dv, obs.accel[:, pred], gap, speed, obs.speed[:, pred],
                     self.numpy_law_args, out[:, cav])
        cmd = out[:, cav]
        if not np.isfinite(cmd).all():
            self._raise(obs, cmd)

    def _raise(self, obs: Observation, cmd: np.ndarray) -> None:
        rows, cols = np.nonzero(~np.isfinite(cmd))
        raise NonFiniteCommandError(
            f"controller {self.name}: non-finite command {cmd[rows[0], cols[0]]} for vehicle "
            f"{self.cav.start + cols[0]} (platoon {rows[0]}) at step {obs.step} "
            f"(module M_{self.k}, {self.policy.path})")


def compile_decision(policy: DecisionPolicy, subsystem: Subsystem, n_rows: int,
                     name: str = "module", ahead: int | RecordedAhead | None = None
                     ) -> CompiledDecision:
    return CompiledDecision(policy, subsystem.leader, tuple(subsystem.cavs), n_rows, name,
                            ahead)
