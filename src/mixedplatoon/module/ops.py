"""The module contract's two operations, written once: observe and command.

``observe_into`` writes the policy input of B rows into a preallocated float32 buffer (the
layout variant's columns, then the extra blocks' columns with their state in an
``ObservationBuilder``); the training env (``ObservationBuilder`` / ``ModuleSpec.observe``)
and the compiled per-platoon decision (module.decision) both call it. ``command`` maps the
policy output to commanded accelerations through one backend table (``law_backend``): the
numpy law (the env, batched evaluation) and the element-wise kernels of module.cap ('scalar',
'numba': the per-platoon decision), all fed the same arguments derived from the ActionSpec
(``law_arguments``), with the same IEEE operations in the same order, so every backend gives
the same bits (tests/test_module_contract.py). The observation has the same backends: the
numpy divides into float32 views, or the element-wise kernel ``observe_rows`` ('scalar',
'numba'). The kernels read their state arrays at column offsets packed with their
parameters in one float64 array (``observe_arguments``, ``kernel_law_arguments``), so the
compiled decision passes the platoon's (B, V) arrays without slicing them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from mixedplatoon.arraytypes import ArrayLike
from mixedplatoon.module import cap
from mixedplatoon.module.blocks import get_block
from mixedplatoon.module.cap import capped_command, residual_command
from mixedplatoon.module.errors import ActionError, ObservationError
from mixedplatoon.units import ACCEL_MIN_MPS2, DT_S

# ``spec`` below is a module.spec.ModuleSpec and ``law`` its ActionSpec (not imported here:
# module.spec builds on this file).


def _state(speed: ArrayLike, gap: ArrayLike, dv: ArrayLike, dd: ArrayLike
           ) -> tuple[np.ndarray, list[np.ndarray]]:
    speed = np.asarray(speed, dtype=float)
    if speed.ndim != 2:
        raise ObservationError(f"state arrays must be (B, k), got speed of shape {speed.shape}")
    b, k = speed.shape
    parts = [np.asarray(x, dtype=float) for x in (gap, dv, dd)]
    for name, arr in zip(("gap", "dv", "dd"), parts, strict=True):
        if arr.shape != (b, k):
            raise ObservationError(f"{name} has shape {arr.shape}, expected {(b, k)}")
    return speed, parts


def _checked(spec: Any, speed: ArrayLike, gap: ArrayLike, dv: ArrayLike, dd: ArrayLike,
             leader_accel: ArrayLike | None, prev_accel: ArrayLike | None) -> tuple:
    """The inputs of the allocating paths as float64 arrays of the shapes observe_into reads
    (shapes checked; leader_accel (B,), prev_accel (B, k) only where the layout has them)."""
    speed_a, (gap_a, dv_a, dd_a) = _state(speed, gap, dv, dd)
    b, k = speed_a.shape
    if k != spec.k:
        raise ObservationError(f"state of {k} CAVs for module M_{spec.k}")
    lead = None if leader_accel is None else np.asarray(leader_accel, dtype=float)
    prev = None if prev_accel is None else np.asarray(prev_accel, dtype=float)
    if spec.observation.has_accels:
        if lead is None or prev is None:
            raise ObservationError(f"variant {spec.observation.variant!r} needs leader_accel "
                                   "(B,) and prev_action (B, k)")
        lead = lead.reshape(b)
        if prev.shape != (b, k):
            raise ObservationError(f"prev_action has shape {prev.shape}, expected {(b, k)}")
    return speed_a, gap_a, dv_a, dd_a, lead, prev


def _base_views(lay: Any, k: int, out: np.ndarray) -> tuple[np.ndarray, ...]:
    """The variant's columns of ``out`` as views: CAV i's block of 4 is columns 4 i .. 4 i + 3,
    so quantity j of every CAV is the stride-4 view out[:, j:4k:4] (a view of any 2-d
    buffer, no reshape that could copy); then the leader's and the CAVs' accelerations."""
    k4 = 4 * k
    views = tuple(out[:, j:k4:4] for j in range(4))
    if lay.has_accels:
        views += (out[:, k4], out[:, k4 + 1:k4 + 1 + k])
    return views


def observe_into(spec: Any, out: np.ndarray, speed: np.ndarray, gap: np.ndarray,
                 dv: np.ndarray, dd: np.ndarray, leader_accel: np.ndarray | None = None,
                 prev_accel: np.ndarray | None = None, *, step: Any = None,
                 v2x_ahead: Any = None, extra_state: ObservationBuilder | None = None,
                 backend: str = "numpy") -> np.ndarray:
    """M_k's policy input of B rows written into ``out`` (B, obs_dim) float32; returns out.

    The one implementation of the observation (module doc). State arrays float64, SI:
    speed, gap, dv, dd (B, k) of the k CAVs (head first), leader_accel (B,) the module
    leader's current acceleration and prev_accel (B, k) each CAV's latest effective one
    (layouts with accelerations). A layout with extra blocks needs ``extra_state``, the
    ObservationBuilder that holds the blocks' per-row state; ``step`` (steps since the
    episode / run start) and ``v2x_ahead`` (module.v2x.ahead_inputs) are the blocks' inputs.
    ``backend``: the variant's columns vectorised ('numpy') or by the element-wise kernel
    observe_rows ('scalar', 'numba': observe_kernel), the same bits; the blocks are numpy.
    Shapes are not checked here (the hot path): the allocating wrappers check them.
    """
    lay = spec.observation
    if backend != "numpy":
        if lay.has_accels and (leader_accel is None or prev_accel is None):
            raise ObservationError(f"variant {lay.variant!r} needs leader_accel (B,) and "
                                   "prev_action (B, k)")
        lead = speed if leader_accel is None else np.reshape(leader_accel, (-1, 1))
        observe_kernel(backend)(speed, gap, dv, dd, lead,
                                speed if prev_accel is None else prev_accel,
                                observe_arguments(spec), out)
        return _fill_blocks(lay, out, speed, gap, dv, dd, leader_accel, prev_accel, step,
                            v2x_ahead, extra_state)
    views = (_base_views(lay, spec.k, out) if extra_state is None
             else extra_state.base_views(out))
    # the variant's columns: each quantity divided by its scale in float64, rounded once to
    # float32 (the buffer's dtype)
    np.divide(speed, lay.speed_scale_mps, out=views[0])
    np.divide(gap, lay.gap_scale_m, out=views[1])
    np.divide(dv, lay.dv_scale_mps, out=views[2])
    np.divide(dd, lay.dd_scale_m, out=views[3])
    if lay.has_accels:
        if leader_accel is None or prev_accel is None:
            raise ObservationError(f"variant {lay.variant!r} needs leader_accel (B,) and "
                                   "prev_action (B, k)")
        np.divide(leader_accel, lay.accel_scale_mps2, out=views[4])
        np.divide(prev_accel, lay.accel_scale_mps2, out=views[5])
    return _fill_blocks(lay, out, speed, gap, dv, dd, leader_accel, prev_accel, step,
                        v2x_ahead, extra_state)


def _fill_blocks(lay: Any, out: np.ndarray, speed: np.ndarray, gap: np.ndarray,
                 dv: np.ndarray, dd: np.ndarray, leader_accel: Any, prev_accel: Any, step: Any,
                 v2x_ahead: Any, extra_state: ObservationBuilder | None) -> np.ndarray:
    """The extra blocks' columns of observe_into (none: out as it is)."""
    if lay.extra:
        if extra_state is None:
            raise ObservationError("a layout with extra blocks is observed with the "
                                   "module.ops.ObservationBuilder that keeps their state")
        extra_state.fill_blocks(out, {
            "speed": speed, "gap": gap, "dv": dv, "dd": dd, "leader_accel": leader_accel,
            "prev_accel": prev_accel, "step": step, "v2x_ahead": v2x_ahead})
    return out


# observe_rows' parameters (observe_arguments packs them, float64)
O_COL, O_LEAD_COL, O_PREV_COL, O_K, O_ACCELS, O_SPEED, O_GAP, O_DV, O_DD, O_ACCEL = range(10)


def observe_arguments(spec: Any, col: int = 0, lead_col: int = 0, prev_col: int = 0
                      ) -> np.ndarray:
    """observe_rows' parameters of M_k's layout: the column offsets of the state arrays (CAV i
    is column col + i of speed, gap, dv, dd and prev_col + i of prev_accel; the leader's
    acceleration column lead_col), k, accelerations or not, and the scales (SI)."""
    lay = spec.observation
    return np.array([col, lead_col, prev_col, spec.k, lay.has_accels, lay.speed_scale_mps,
                     lay.gap_scale_m, lay.dv_scale_mps, lay.dd_scale_m, lay.accel_scale_mps2],
                    dtype=float)


def observe_rows(speed: Any, gap: Any, dv: Any, dd: Any, leader_accel: Any, prev_accel: Any,
                 obs: Any, out: Any) -> None:
    """The variant's columns element by element (the 'scalar' and 'numba' backends of
    observe_into): row r of every state array indexed [r][column] at the offsets in ``obs``
    (observe_arguments; (B, k) arrays at offset 0, or the platoon's (B, V) arrays with the
    subsystem's columns), written into out[r] (float32) in the column map of _base_views /
    ObservationLayout.column. Each quantity is divided by its scale in float64 and rounded
    once to float32 on the store, as numpy's divide into the float32 views does."""
    col, k = int(obs[O_COL]), int(obs[O_K])
    s_v, s_g, s_dv, s_dd = obs[O_SPEED], obs[O_GAP], obs[O_DV], obs[O_DD]
    accels = obs[O_ACCELS] != 0.0
    for row in range(len(out)):
        sr, gr, dvr, ddr, outr = speed[row], gap[row], dv[row], dd[row], out[row]
        for i in range(k):
            c, j = col + i, 4 * i  # CAV i's block of 4: v, g, dv, dd
            outr[j] = sr[c] / s_v
            outr[j + 1] = gr[c] / s_g
            outr[j + 2] = dvr[c] / s_dv
            outr[j + 3] = ddr[c] / s_dd
        if accels:  # then the leader's and the CAVs' accelerations
            s_a, pcol, par = obs[O_ACCEL], int(obs[O_PREV_COL]), prev_accel[row]
            outr[4 * k] = leader_accel[row][int(obs[O_LEAD_COL])] / s_a
            for i in range(k):
                outr[4 * k + 1 + i] = par[pcol + i] / s_a


ObserveKernel = Callable[..., None]
_OBSERVE_KERNELS: dict[str, ObserveKernel] = {}


def _scalar_observe(speed: Any, gap: Any, dv: Any, dd: Any, leader_accel: Any,
                    prev_accel: Any, obs: Any, out: np.ndarray) -> None:
    # Python floats: the arrays as lists, the row built in a list and stored at once (one
    # rounding to float32 per number, as an element store)
    rows = [[0.0] * out.shape[1] for _ in range(out.shape[0])]
    observe_rows(speed.tolist(), gap.tolist(), dv.tolist(), dd.tolist(), leader_accel.tolist(),
                 prev_accel.tolist(), obs.tolist(), rows)
    n = 4 * int(obs[O_K]) + (int(obs[O_K]) + 1 if obs[O_ACCELS] else 0)
    out[:, :n] = [r[:n] for r in rows]


def observe_kernel(name: str) -> ObserveKernel:
    """observe_rows for 'scalar' (Python floats) or 'numba' (compiled once per process):
    (speed, gap, dv, dd, leader_accel, prev_accel, observe_arguments, out) -> None, every
    state array 2-d (leader_accel too: (B, 1) at offset 0, or the platoon's accelerations)."""
    if name not in _OBSERVE_KERNELS:
        if name == "scalar":
            _OBSERVE_KERNELS[name] = _scalar_observe
        elif name == "numba":
            _OBSERVE_KERNELS[name] = cap.numba_jit()(observe_rows)
        else:
            raise ValueError(f"unknown observation kernel {name!r}: scalar or numba")
    return _OBSERVE_KERNELS[name]


def observe_base(spec: Any, speed: ArrayLike, gap: ArrayLike, dv: ArrayLike, dd: ArrayLike,
                 leader_accel: ArrayLike | None = None,
                 prev_action: ArrayLike | None = None) -> np.ndarray:
    """The layout variant's columns (B, base_size) float32, SI inputs (B, k)."""
    state = _checked(spec, speed, gap, dv, dd, leader_accel, prev_action)
    if spec.observation.extra:  # the same function on the layout without its blocks
        spec = replace(spec, observation=replace(spec.observation, extra=()))
    return observe_into(spec, np.empty((state[0].shape[0], spec.obs_dim), np.float32), *state)


def observe(spec: Any, speed: ArrayLike, gap: ArrayLike, dv: ArrayLike, dd: ArrayLike,
            leader_accel: ArrayLike | None = None,
            prev_action: ArrayLike | None = None) -> np.ndarray:
    """Policy input (B, obs_dim) float32 of a layout without stateful extra blocks."""
    if spec.observation.extra:
        raise ObservationError("a layout with extra blocks is observed through "
                               "module.ops.ObservationBuilder (its blocks keep state)")
    return observe_base(spec, speed, gap, dv, dd, leader_accel, prev_action)


class ObservationBuilder:
    """Observation of B rows with the layout's extra blocks (their state lives here), and the
    column views of the buffer it last wrote (observe_into's ``extra_state``)."""

    def __init__(self, spec: Any, n_rows: int):
        self.spec = spec
        self.blocks = [get_block(name) for name in spec.observation.extra]
        self.states = [blk.start(int(n_rows), spec.k) for blk in self.blocks]
        cols, start = [], spec.observation.base_size(spec.k)
        for blk in self.blocks:  # each block's columns, after the variant's
            cols.append(slice(start, start + blk.size(spec.k)))
            start = cols[-1].stop
        self.columns = cols
        self._buffer: np.ndarray | None = None
        self._views: tuple[np.ndarray, ...] = ()

    def base_views(self, out: np.ndarray) -> tuple[np.ndarray, ...]:
        """_base_views of ``out``, kept for the buffer of the last call (a decision observes
        into one buffer every step)."""
        if out is not self._buffer:
            self._buffer, self._views = out, _base_views(self.spec.observation, self.spec.k,
                                                         out)
        return self._views

    def get_state(self) -> dict[str, np.ndarray]:
        """The blocks' per-row state (``<block index>.<name>``) of blocks that keep one."""
        return {f"{i}.{name}": arr for i, st in enumerate(self.states)
                if hasattr(st, "get_state") for name, arr in st.get_state().items()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        for i, st in enumerate(self.states):
            if hasattr(st, "set_state"):
                st.set_state({key.split(".", 1)[1]: arr for key, arr in state.items()
                              if key.split(".", 1)[0] == str(i)})

    def reset_rows(self, mask: np.ndarray) -> None:
        for blk, st in zip(self.blocks, self.states, strict=True):
            blk.reset_rows(st, mask)

    def fill_blocks(self, out: np.ndarray, quantities: dict) -> None:
        """Every block's columns of this step into ``out`` (B, obs_dim) (module.blocks: the
        quantities dict); a block's columns start from 0, as in a fresh array."""
        for blk, st, cols in zip(self.blocks, self.states, self.columns, strict=True):
            view = out[:, cols]
            view.fill(0.0)
            blk.fill(st, view, quantities)

    def __call__(self, speed: ArrayLike, gap: ArrayLike, dv: ArrayLike, dd: ArrayLike,
                 leader_accel: ArrayLike | None = None, prev_action: ArrayLike | None = None,
                 step: ArrayLike | None = None, v2x_ahead: Any = None) -> np.ndarray:
        """A new (B, obs_dim) float32 array (observe_into with these blocks).
        ``v2x_ahead``: the (speed, latest accel, spacing) arrays (B,) of the connected
        vehicle ahead of the subsystem leader (module.v2x.ahead_inputs), for its block."""
        state = _checked(self.spec, speed, gap, dv, dd, leader_accel, prev_action)
        out = np.empty((state[0].shape[0], self.spec.obs_dim), np.float32)
        return observe_into(self.spec, out, *state, step=step, v2x_ahead=v2x_ahead,
                            extra_state=self)


def ctgff_prior(dd: ArrayLike, dv: ArrayLike, pred_accel: ArrayLike, law: Any) -> np.ndarray:
    """a_prior = k_s dd + k_v dv + k_a a_pred, arrays (B, k), SI."""
    return (law.spacing_gain * np.asarray(dd, dtype=float)
            + law.speed_gain * np.asarray(dv, dtype=float)
            + law.feedforward_gain * np.asarray(pred_accel, dtype=float))


# -- the command law -------------------------------------------------------------------------
LawArguments = tuple[bool, bool, float, float, float, float, float, float, float, float]


def law_arguments(law: Any) -> LawArguments:
    """What every backend of the law reads from the ActionSpec, derived here only: (residual,
    capped, k_s, k_v, k_a, u_min, u_max (the policy output's bounds, m/s^2), the cap's margin
    (m), a_min (m/s^2), the step h (s))."""
    lo, hi = law.bounds()
    return (bool(law.residual), bool(law.capped), float(law.spacing_gain),
            float(law.speed_gain), float(law.feedforward_gain), float(lo), float(hi),
            float(law.guard_margin_m), ACCEL_MIN_MPS2, DT_S)


# A backend: (u, dd, dv, pred_accel, gap, speed, pred_speed, law arguments, out) -> out, every
# state array (B, k) float64 (u may be float32), out (B, k) float64 or None (allocate).
LawBackend = Callable[..., np.ndarray]


def _numpy_law(u: Any, dd: Any, dv: Any, pred_accel: Any, gap: Any, speed: Any,
               pred_speed: Any, args: LawArguments, out: np.ndarray | None) -> np.ndarray:
    residual, capped, k_s, k_v, k_a, lo, hi, margin_m, a_min, dt_s = args
    u = np.asarray(u, dtype=float)
    if residual:
        cmd = residual_command(u, np.asarray(dd, dtype=float), np.asarray(dv, dtype=float),
                               np.asarray(pred_accel, dtype=float), k_s, k_v, k_a, lo, hi)
    else:  # direct-capped: the policy's own acceleration, only capped below
        cmd = np.clip(u, lo, hi)
    if capped:
        cmd = capped_command(cmd, np.asarray(gap, dtype=float), np.asarray(speed, dtype=float),
                             np.asarray(pred_speed, dtype=float), margin_m, a_min, dt_s)
    if out is None:
        return cmd
    out[...] = cmd
    return out


def kernel_law_arguments(law: Any, col: int = 0, pred_col: int = 0, out_col: int = 0
                         ) -> np.ndarray:
    """module.cap.decide_rows' parameters, float64: the column offsets of its state arrays
    and of out (cap.COL, PRED_COL, OUT_COL), then law_arguments."""
    return np.array([col, pred_col, out_col, *law_arguments(law)], dtype=float)


LawKernel = Callable[..., int]
_LAW_KERNELS: dict[str, LawKernel] = {}


def _scalar_decide() -> LawKernel:
    decide_rows = cap.backend("scalar").decide_rows

    def scalar_decide(u: Any, dd: Any, dv: Any, pred_accel: Any, gap: Any, speed: Any,
                      pred_speed: Any, law: np.ndarray, out: np.ndarray) -> int:
        # Python floats read from lists; a few CAVs cost less in float operations than in
        # numpy calls. Without the cap gap, speed and pred_speed are not read.
        dd_l = dd.tolist()
        if law[cap.CAPPED]:
            g, s, ps = gap.tolist(), speed.tolist(), pred_speed.tolist()
        else:
            g = s = ps = dd_l
        return decide_rows(u.tolist(), dd_l, dv.tolist(), pred_accel.tolist(), g, s, ps,
                           law.tolist(), out)

    return scalar_decide


def law_kernel(name: str) -> LawKernel:
    """module.cap.decide_rows for 'scalar' (Python floats, read from the arrays as lists) or
    'numba' (the compiled function itself: nothing between the call and the loop):
    (u, dd, dv, pred_accel, gap, speed, pred_speed, kernel_law_arguments, out) -> the number
    of non-finite commands."""
    if name not in _LAW_KERNELS:
        if name == "scalar":
            _LAW_KERNELS[name] = _scalar_decide()
        elif name == "numba":
            _LAW_KERNELS[name] = cap.backend("numba").decide_rows
        else:
            raise ValueError(f"unknown law kernel {name!r}: scalar or numba")
    return _LAW_KERNELS[name]


def _kernel_law(name: str) -> LawBackend:
    """The law backend ``name`` of command: law_kernel on (B, k) arrays (offsets 0)."""
    kernel = law_kernel(name)

    def kernel_law(u: Any, dd: Any, dv: Any, pred_accel: Any, gap: Any, speed: Any,
                   pred_speed: Any, args: LawArguments, out: np.ndarray | None) -> np.ndarray:
        if out is None:
            out = np.empty(np.shape(u))
        u, dd, dv, pred_accel = (np.asarray(x) for x in (u, dd, dv, pred_accel))
        if args[1]:
            gap, speed, pred_speed = (np.asarray(x) for x in (gap, speed, pred_speed))
        else:  # read by the cap only: dd stands in
            gap = speed = pred_speed = dd
        kernel(u, dd, dv, pred_accel, gap, speed, pred_speed,
               np.array([0, 0, 0, *args], dtype=float), out)
        return out

    return kernel_law


_LAWS: dict[str, LawBackend] = {"numpy": _numpy_law}
LAW_BACKENDS = ("numpy", "scalar", "numba")


def law_backend(name: str) -> LawBackend:
    """The backend ``name`` of the law ('numpy', 'scalar' or 'numba'; built once)."""
    if name not in _LAWS:
        if name not in LAW_BACKENDS:
            raise ValueError(f"unknown law backend {name!r}: {', '.join(LAW_BACKENDS)}")
        _LAWS[name] = _kernel_law(name)
    return _LAWS[name]


def command(law: Any, output: ArrayLike, dd: ArrayLike, dv: ArrayLike, pred_accel: ArrayLike,
            gap: ArrayLike | None = None, speed: ArrayLike | None = None,
            pred_speed: ArrayLike | None = None, *, backend: str = "numpy",
            out: np.ndarray | None = None) -> np.ndarray:
    """Commanded accelerations (B, k) from the policy output (B, k) and the subsystem state.

    dd, dv: (B, k) of the k CAVs; pred_accel: (B, k) latest acceleration of each CAV's
    predecessor (column 0: the module leader's current one). With the safety cap, gap, speed
    and pred_speed (B, k) give the braking-distance bound (module.cap, margin
    ``guard_margin_m``); the total is capped there (never below a_min). ``backend``: the
    law's implementation (law_backend; every one gives the same bits); ``out``: (B, k) float64
    to write into (else a new array). The kernels ('scalar', 'numba') take arrays.
    """
    if not law.uses_state:  # 'direct': the output is the command
        u = np.asarray(output, dtype=float)
        if out is None:
            return u
        out[...] = u
        return out
    if law.capped and (gap is None or speed is None or pred_speed is None):
        raise ActionError("the safety guard needs gap, speed and pred_speed")
    return law_backend(backend)(output, dd, dv, pred_accel, gap, speed, pred_speed,
                                law_arguments(law), out)
