"""Batched platoon rollout: a data leader, followers driven by IDM (HDVs) or a controller (CAVs).

State arrays are (B platoons, V vehicles), vehicle 0 the platoon leader, 1..N the followers, head
first. The loop runs over time only; each step is a handful of whole-array numpy operations.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from mixedplatoon.physics.idm import IDMParams, idm_acceleration, idm_equilibrium_gap
from mixedplatoon.physics.kinematics import (
    MAX_VEHICLE_SPEED_MPS,
    ballistic_step,
    bound_acceleration,
    first_order_lag,
)
from mixedplatoon.units import (
    ACCEL_MAX_MPS2,
    ACCEL_MIN_MPS2,
    DT_S,
    STANDSTILL_SPACING_M,
    TIME_GAP_S,
    VEHICLE_LENGTH_M,
)


@dataclass(frozen=True)
class LeaderProfiles:
    """B leader trajectories on a common time grid, padded to the longest.

    position_m, speed_mps, accel_mps2: (B, T); accel[t] takes speed[t] to speed[t+1]
    (accel = diff(speed) / dt, so the leader obeys the same ballistic kinematics).
    length_m: (B,) the leader's vehicle length; n_samples: (B,) valid samples per leader.
    """

    position_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    length_m: np.ndarray
    n_samples: np.ndarray
    ids: tuple[str, ...] = ()
    dt_s: float = DT_S

    @property
    def n_platoons(self) -> int:
        return self.speed_mps.shape[0]

    @property
    def n_steps(self) -> int:
        return self.speed_mps.shape[1]

    @classmethod
    def from_speeds(
        cls,
        speeds: Sequence[np.ndarray],
        initial_positions_m: Sequence[float] | None = None,
        lengths_m: Sequence[float] | None = None,
        ids: Sequence[str] | None = None,
        dt_s: float = DT_S,
    ) -> LeaderProfiles:
        """Build leaders from speed series: position integrated ballistically, accel = dv/dt.

        Shorter series are padded by holding their last speed (valid length in n_samples).
        """
        if len(speeds) == 0:
            raise ValueError("no leader trajectories given")
        n = np.array([len(s) for s in speeds])
        if np.any(n < 2):
            raise ValueError("a leader trajectory needs at least 2 samples")
        horizon = int(n.max())
        speed = np.empty((len(speeds), horizon))
        for b, s in enumerate(speeds):
            s = np.asarray(s, dtype=float)
            speed[b, : len(s)] = s
            speed[b, len(s) :] = s[-1]
        if np.any(~np.isfinite(speed)) or np.any(speed < 0):
            raise ValueError("leader speeds must be finite and >= 0")
        x0 = np.zeros(len(speeds)) if initial_positions_m is None else np.asarray(
            initial_positions_m, dtype=float
        )
        increments = (speed[:, 1:] + speed[:, :-1]) * (0.5 * dt_s)
        position = np.concatenate([x0[:, None], x0[:, None] + np.cumsum(increments, axis=1)], 1)
        accel = np.zeros_like(speed)
        accel[:, :-1] = np.diff(speed, axis=1) / dt_s
        lengths = (
            np.full(len(speeds), VEHICLE_LENGTH_M)
            if lengths_m is None
            else np.asarray(lengths_m, dtype=float)
        )
        return cls(position, speed, accel, lengths, n, tuple(ids or ()), dt_s)


@dataclass
class Observation:
    """What controllers see at step t. Arrays (B, V); column 0 is the platoon leader.

    spacing: front-to-front distance to the predecessor (m); gap: bumper-to-bumper (m);
    dv: v_predecessor - v (m/s, eq. 4); dd: spacing - (v tau* + l_i) (m, eq. 3);
    accel: each vehicle's latest acceleration (leader: the data's at t; followers: the
    effective acceleration of the previous step). Leader columns of spacing/gap/dv/dd are NaN.
    """

    step: int
    position: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    spacing: np.ndarray
    gap: np.ndarray
    dv: np.ndarray
    dd: np.ndarray


class Controller(Protocol):
    """A CAV controller: accelerations (B, V) for every vehicle; only CAV columns are used."""

    def reset(self, n_platoons: int, topology: tuple[int, ...]) -> None: ...

    def __call__(self, obs: Observation) -> np.ndarray: ...


@dataclass(frozen=True)
class SimulationOptions:
    """Bounds and the optional non-idealities (all off by default)."""

    dt_s: float = DT_S
    a_min_mps2: float = ACCEL_MIN_MPS2
    a_max_mps2: float = ACCEL_MAX_MPS2
    max_speed_mps: float = MAX_VEHICLE_SPEED_MPS
    actuator_lag_s: float = 0.0  # first-order lag T_a of CAV actuators
    v2x_delay_steps: int = 0  # CAV controllers see the observation this many steps old
    speed_noise_std_mps: float = 0.0  # Gaussian sensor noise on observed speeds
    position_noise_std_m: float = 0.0  # Gaussian sensor noise on observed positions
    seed: int = 0
    stop_on_collision: bool = False


@dataclass
class Rollout:
    """A finished rollout. Arrays (B, T, V) over samples; accel[:, t] acts from t to t+1.

    collision_step: (B,) first sample index with a gap <= 0, or -1. n_samples: (B,) valid
    samples of each platoon's leader. topology: follower roles, head first (0 CAV, 1 HDV).
    """

    time_s: np.ndarray
    position: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    gap: np.ndarray
    leader_length_m: np.ndarray
    n_samples: np.ndarray
    collision_step: np.ndarray
    topology: tuple[int, ...]
    leader_ids: tuple[str, ...] = ()
    extras: dict = field(default_factory=dict)

    @property
    def valid_steps(self) -> np.ndarray:
        """(B,) number of transitions the indexes cover: up to the end or the collision."""
        end = self.n_samples - 1
        return np.where(self.collision_step >= 0, np.minimum(self.collision_step, end), end)


def initial_spacings(speed0_mps: np.ndarray, topology: tuple[int, ...], hdv: IDMParams,
                     leader_length_m: np.ndarray) -> np.ndarray:
    """Front-to-front spacings (B, N) of each follower at the initial equilibrium (SPEC 4)."""
    n = len(topology)
    b = speed0_mps.shape[0]
    spacing = np.empty((b, n))
    is_cav = np.array([t == 0 for t in topology])
    cav_spacing = speed0_mps * TIME_GAP_S + STANDSTILL_SPACING_M
    hdv_gap = np.broadcast_to(
        idm_equilibrium_gap(speed0_mps[:, None], _params_for(hdv, b, n + 1, slice(1, None))),
        (b, n),
    )
    pred_length = np.concatenate(
        [leader_length_m[:, None], np.full((b, n - 1), VEHICLE_LENGTH_M)], 1
    )
    spacing[:] = np.where(is_cav[None, :], cav_spacing[:, None], hdv_gap + pred_length)
    return spacing


def _params_for(params: IDMParams, b: int, v: int, cols) -> IDMParams:
    """Broadcast array-valued IDM parameters to (B, V) and take columns ``cols``."""
    out = {}
    for name, value in params.__dict__.items():
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            out[name] = float(arr)
        else:
            if arr.ndim == 1 and arr.shape[0] == v - 1:  # one value per follower
                arr = np.concatenate([[arr[0]], arr])
            out[name] = np.broadcast_to(arr, (b, v))[:, cols]
    return IDMParams(**out)


def _observe(position, speed, accel, lengths) -> Observation:
    spacing = np.full_like(position, np.nan)
    spacing[:, 1:] = position[:, :-1] - position[:, 1:]
    gap = spacing - lengths
    dv = np.full_like(speed, np.nan)
    dv[:, 1:] = speed[:, :-1] - speed[:, 1:]
    dd = spacing - (speed * TIME_GAP_S + STANDSTILL_SPACING_M)
    return Observation(0, position, speed, accel, spacing, gap, dv, dd)


def simulate(
    leaders: LeaderProfiles,
    topology: Sequence[int] | str,
    cav_controller: Controller | None,
    hdv_params: IDMParams,
    options: SimulationOptions | None = None,
    record: bool = True,
) -> Rollout:
    """Run B platoons behind their leaders over the leaders' common horizon.

    HDVs follow IDM with ``hdv_params`` (floats, or arrays per follower / per (platoon,
    vehicle)); CAVs follow ``cav_controller``. Followers start in equilibrium at the leader's
    initial speed (SPEC 4). With ``record=False`` only the final state and collisions are kept
    (for throughput benchmarks).
    """
    from mixedplatoon.topology import parse_topology

    opts = options or SimulationOptions()
    topo = parse_topology(topology)
    n_f = len(topo)
    b, horizon = leaders.speed_mps.shape
    v_count = n_f + 1
    is_cav = np.array([False] + [t == 0 for t in topo])
    is_hdv = np.array([False] + [t == 1 for t in topo])
    if is_cav.any() and cav_controller is None:
        raise ValueError(f"topology {''.join(map(str, topo))} has CAVs but no CAV controller")
    dt = opts.dt_s
    lengths = np.empty((b, v_count))
    lengths[:, 0] = np.nan
    lengths[:, 1] = leaders.length_m
    lengths[:, 2:] = VEHICLE_LENGTH_M
    hdv_cols = np.flatnonzero(is_hdv)
    hdv = _params_for(hdv_params, b, v_count, hdv_cols)

    # Initial equilibrium.
    v0 = leaders.speed_mps[:, 0]
    spacing0 = initial_spacings(v0, topo, hdv_params, leaders.length_m)
    position = np.empty((b, v_count))
    position[:, 0] = leaders.position_m[:, 0]
    position[:, 1:] = position[:, :1] - np.cumsum(spacing0, axis=1)
    speed = np.repeat(v0[:, None], v_count, axis=1)
    accel = np.zeros((b, v_count))
    accel[:, 0] = leaders.accel_mps2[:, 0]
    actual = np.zeros((b, v_count))  # lagged actuator state

    rng = np.random.default_rng(opts.seed)
    noisy = opts.speed_noise_std_mps > 0 or opts.position_noise_std_m > 0
    history: deque[Observation] = deque(maxlen=opts.v2x_delay_steps + 1)
    if cav_controller is not None:
        cav_controller.reset(b, topo)

    shape = (b, horizon, v_count) if record else (b, 1, v_count)
    rec_x, rec_v, rec_a, rec_g = (np.zeros(shape) for _ in range(4))
    collision = np.full(b, -1, dtype=np.int64)
    last_valid = leaders.n_samples - 1

    for t in range(horizon):
        obs = _observe(position, speed, accel, lengths)
        obs.step = t
        gap_now = obs.gap
        hit = (collision < 0) & np.any(gap_now[:, 1:] <= 0.0, axis=1) & (t <= last_valid)
        collision[hit] = t
        if record:
            rec_x[:, t], rec_v[:, t], rec_g[:, t] = position, speed, gap_now
        if t == horizon - 1 or (opts.stop_on_collision and np.all(collision >= 0)):
            if record:
                rec_a[:, t] = accel
            break
        cmd = np.zeros((b, v_count))
        if hdv_cols.size:
            cmd[:, hdv_cols] = idm_acceleration(
                speed[:, hdv_cols], gap_now[:, hdv_cols], speed[:, hdv_cols - 1], hdv
            )
        if is_cav.any():
            seen = obs
            if noisy:
                seen = _observe(
                    position + rng.normal(0.0, opts.position_noise_std_m, position.shape),
                    np.maximum(0.0, speed + rng.normal(0.0, opts.speed_noise_std_mps, speed.shape)),
                    accel,
                    lengths,
                )
                seen.step = t
            history.append(seen)
            cav_cmd = np.asarray(cav_controller(history[0]), dtype=float)
            if opts.actuator_lag_s > 0:
                actual = first_order_lag(actual, cav_cmd, opts.actuator_lag_s, dt)
                cav_cmd = actual
            cmd[:, is_cav] = cav_cmd[:, is_cav]
        follower_a = bound_acceleration(
            speed[:, 1:], cmd[:, 1:], dt, opts.a_min_mps2, opts.a_max_mps2, opts.max_speed_mps
        )
        new_x, new_v, a_eff = ballistic_step(position[:, 1:], speed[:, 1:], follower_a, dt)
        accel[:, 1:] = a_eff
        accel[:, 0] = leaders.accel_mps2[:, t]
        if record:
            rec_a[:, t] = accel
        position = np.concatenate([leaders.position_m[:, t + 1, None], new_x], axis=1)
        speed = np.concatenate([leaders.speed_mps[:, t + 1, None], new_v], axis=1)
        accel = accel.copy()
        accel[:, 0] = leaders.accel_mps2[:, t + 1]

    if not record:
        rec_x[:, 0], rec_v[:, 0], rec_a[:, 0] = position, speed, accel
        rec_g[:, 0] = _observe(position, speed, accel, lengths).gap
    return Rollout(
        time_s=np.arange(horizon) * dt if record else np.array([horizon * dt]),
        position=rec_x,
        speed=rec_v,
        accel=rec_a,
        gap=rec_g,
        leader_length_m=leaders.length_m,
        n_samples=leaders.n_samples,
        collision_step=collision,
        topology=topo,
        leader_ids=leaders.ids,
    )
