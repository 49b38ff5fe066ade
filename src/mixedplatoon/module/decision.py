"""The compiled decision of one subsystem: observation, policy, prior and cap in one call.

``compile_decision(policy, subsystem, n_rows)`` runs at the controller's reset. It fixes the
subsystem's column slices (the module leader and its k CAVs are consecutive vehicles), one
observation buffer and the policy's work buffers, so a step does no index building and no
allocation in numpy. The residual prior and the braking-distance cap of one platoon
(rows * k <= SCALAR_MAX_CAVS) then run element by element (module.cap.decide_rows) in Python
scalar math: the same formula text as the numpy path, with the same IEEE operations in the
same order (a few CAVs cost far less in float operations than in numpy calls). Larger batches
use the vectorised module.ops.command. The 'numba' backend compiles the same loop. Every
backend gives the numbers of the reference path bit for bit (tests/test_module.py);
benchmarks/bench_controllers.py times them side by side.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mixedplatoon.module.cap import backend
from mixedplatoon.module.ops import ObservationBuilder
from mixedplatoon.module.ops import command as vector_command
from mixedplatoon.module.policy import NumpyPolicy
from mixedplatoon.module.spec import ModuleError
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
from mixedplatoon.units import ACCEL_MIN_MPS2, DT_S

SCALAR_MAX_CAVS = 5  # scalar backend: rows * k up to this in Python floats, else numpy
# Backend of new decisions: 'scalar' (Python floats; numpy for larger batches), 'numpy'
# (vectorised) or 'numba' (the same loop compiled: faster per call, but the compilation costs
# seconds in every process, and a cache would load compiled code from disk: docs/modules.md).
BACKEND = "scalar"


class NonFiniteCommandError(ModuleError, _RolloutNonFinite):
    """A controller produced a NaN/inf command (names the controller, step and vehicle)."""


class CompiledDecision:
    """Commands of one subsystem's k CAVs into the platoon's command array, per step."""

    def __init__(self, policy: NumpyPolicy, leader: int, cavs: tuple[int, ...], n_rows: int,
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
        lay = spec.observation
        self.buf = np.zeros((self.n_rows, spec.obs_dim), np.float32)
        per_cav = self.buf[:, :4 * k].reshape(self.n_rows, k, 4)
        if not np.shares_memory(per_cav, self.buf):  # pragma: no cover - numpy guarantees it
            raise AssertionError("observation view is a copy")
        self.fills = [(field, scale, per_cav[:, :, j]) for j, (field, scale) in enumerate(
            (("speed", lay.speed_scale_mps), ("gap", lay.gap_scale_m),
             ("dv", lay.dv_scale_mps), ("dd", lay.dd_scale_m)))]
        self.accels = lay.has_accels
        self.a_scale = lay.accel_scale_mps2
        base = lay.base_size(k)
        self.extra: ObservationBuilder | None = None
        if lay.extra:
            self.extra = ObservationBuilder(spec, self.n_rows)
            self.extra_cols = slice(base, spec.obs_dim)
        # the V2X block's source (module.v2x): the vehicle index of the nearest connected
        # vehicle ahead of the leader, or the recorded broadcast ahead of the platoon leader
        self.ahead = ahead if uses_v2x(spec) else None
        if isinstance(self.ahead, RecordedAhead) and self.ahead.n_rows != self.n_rows:
            raise V2XError(f"controller {name}: recorded vehicles ahead for "
                           f"{self.ahead.n_rows} platoons, reset() was called for {self.n_rows}")
        self.work = policy.buffers(self.n_rows)
        law = spec.action
        self.residual = law.uses_state  # a prior and/or the cap: not the raw output
        self.backend = BACKEND if law.residual else "numpy"  # kernels: the residual law
        if self.backend == "scalar" and self.n_rows * k > SCALAR_MAX_CAVS:
            self.backend = "numpy"
        self.kernel: Any = backend(self.backend).decide_rows if self.backend != "numpy" else None
        lo, hi = law.bounds()
        self.law_args = (leader + 1, k, law.spacing_gain, law.speed_gain, law.feedforward_gain,
                         float(lo), float(hi), law.guard_margin_m, law.capped, ACCEL_MIN_MPS2,
                         DT_S)

    def observe(self, obs: Observation) -> np.ndarray:
        """The policy input (n_rows, obs_dim) float32 of this step (the shared buffer)."""
        if obs.speed.shape[0] != self.n_rows:
            raise ModuleError(f"controller {self.name}: observation of {obs.speed.shape[0]} "
                              f"platoons, reset() was called for {self.n_rows}")
        cav = self.cav
        for field, scale, view in self.fills:
            np.divide(getattr(obs, field)[:, cav], scale, out=view)
        if self.accels:
            k4 = 4 * self.k
            np.divide(obs.accel[:, self.leader], self.a_scale, out=self.buf[:, k4])
            np.divide(obs.accel[:, cav], self.a_scale, out=self.buf[:, k4 + 1:k4 + 1 + self.k])
        if self.extra is not None:
            s, c = obs.speed[:, cav], obs.accel
            self.buf[:, self.extra_cols] = self.extra(
                s, obs.gap[:, cav], obs.dv[:, cav], obs.dd[:, cav], c[:, self.leader],
                c[:, cav], step=obs.step, v2x_ahead=self.v2x_inputs(obs))[:, self.extra_cols]
        return self.buf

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
        u = self.policy.act_into(self.observe(obs), self.work)
        if not self.residual:
            out[:, self.cav] = u
        elif self.backend == "numba":
            self.kernel(u, obs.dd, obs.dv, obs.accel, obs.gap, obs.speed, *self.law_args, out)
        elif self.backend == "scalar":  # Python floats read from lists
            self.kernel(u.tolist(), obs.dd.tolist(), obs.dv.tolist(), obs.accel.tolist(),
                        obs.gap.tolist(), obs.speed.tolist(), *self.law_args, out)
        else:
            out[:, self.cav] = vector_command(
                self.spec.action, u, obs.dd[:, self.cav], obs.dv[:, self.cav],
                obs.accel[:, self.pred], obs.gap[:, self.cav], obs.speed[:, self.cav],
                obs.speed[:, self.pred])
        cmd = out[:, self.cav]
        if not np.isfinite(cmd).all():
            self._raise(obs, cmd)

    def _raise(self, obs: Observation, cmd: np.ndarray) -> None:
        rows, cols = np.nonzero(~np.isfinite(cmd))
        raise NonFiniteCommandError(
            f"controller {self.name}: non-finite command {cmd[rows[0], cols[0]]} for vehicle "
            f"{self.cav.start + cols[0]} (platoon {rows[0]}) at step {obs.step} "
            f"(module M_{self.k}, {self.policy.path})")


def compile_decision(policy: NumpyPolicy, subsystem: Subsystem, n_rows: int,
                     name: str = "module", ahead: int | RecordedAhead | None = None
                     ) -> CompiledDecision:
    return CompiledDecision(policy, subsystem.leader, tuple(subsystem.cavs), n_rows, name,
                            ahead)
