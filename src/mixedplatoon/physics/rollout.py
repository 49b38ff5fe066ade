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

from mixedplatoon.physics.equilibrium import initial_spacings, predecessor_lengths_m
from mixedplatoon.physics.hdv.registry import make_stepper
from mixedplatoon.physics.idm import MIN_GAP_EPS_M, IDMParams, idm_acceleration
from mixedplatoon.physics.kinematics import MAX_VEHICLE_SPEED_MPS, first_order_lag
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
        x0 = (
            np.zeros(len(speeds))
            if initial_positions_m is None
            else np.asarray(initial_positions_m, dtype=float)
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
    packet_loss_prob: float = 0.0  # per platoon and step: the V2X message is lost, the
    # controller keeps acting on the last message it received (held last message)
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


def _params_for(params: IDMParams, b: int, v: int, cols) -> IDMParams:
    """Broadcast IDM parameters to (B, V) and take columns ``cols``.

    Array-valued parameters are per follower: shape (N,) or (B, N) with N = V - 1 followers
    (the leader column is filled with the first follower's value and never used).
    """
    out = {}
    for name, value in params.__dict__.items():
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            out[name] = float(arr)
            continue
        if arr.shape[-1] != v - 1 or arr.ndim > 2 or (arr.ndim == 2 and arr.shape[0] not in (1, b)):
            raise ValueError(
                f"IDM parameter {name} has shape {arr.shape}: use a float, one value per "
                f"follower ({v - 1},) or per platoon and follower ({b}, {v - 1})"
            )
        arr = np.broadcast_to(arr, (b, v - 1))
        out[name] = np.concatenate([arr[:, :1], arr], axis=1)[:, cols]
    return IDMParams(**out)


def _vehicle_major(b: int, v: int) -> np.ndarray:
    """A (B, V) array stored vehicle-major, so follower slices [:, 1:] are contiguous."""
    return np.zeros((v, b)).T


class _Workspace:
    """Preallocated (B, V) buffers for one rollout, so each step allocates (almost) nothing."""

    def __init__(self, b: int, v_count: int, lengths: np.ndarray):
        self.lengths = lengths
        # dd's correction for predecessors longer or shorter than l_v (physics.equilibrium)
        self.length_excess = lengths[:, 1:] - VEHICLE_LENGTH_M
        self.any_excess = bool(np.any(self.length_excess != 0.0))
        self.obs = Observation(0, *(_vehicle_major(b, v_count) for _ in range(7)))
        for name in ("spacing", "gap", "dv", "dd"):
            getattr(self.obs, name)[:, 0] = np.nan
        self.cmd = _vehicle_major(b, v_count - 1)
        self.tmp = _vehicle_major(b, v_count - 1)
        self.tmp2 = _vehicle_major(b, v_count - 1)

    def observe(self, position, speed, accel, step: int) -> Observation:
        o = self.obs
        o.step = step
        o.position[:] = position
        o.speed[:] = speed
        o.accel[:] = accel
        np.subtract(position[:, :-1], position[:, 1:], out=o.spacing[:, 1:])
        np.subtract(o.spacing[:, 1:], self.lengths[:, 1:], out=o.gap[:, 1:])
        np.subtract(speed[:, :-1], speed[:, 1:], out=o.dv[:, 1:])
        np.multiply(speed[:, 1:], TIME_GAP_S, out=o.dd[:, 1:])
        o.dd[:, 1:] += STANDSTILL_SPACING_M
        np.subtract(o.spacing[:, 1:], o.dd[:, 1:], out=o.dd[:, 1:])
        if self.any_excess:
            o.dd[:, 1:] -= self.length_excess
        return o


_OBS_FIELDS = ("position", "speed", "accel", "spacing", "gap", "dv", "dd")


def _copy_obs(o: Observation) -> Observation:
    return Observation(o.step, *(getattr(o, n).copy() for n in _OBS_FIELDS))


def _observe(position, speed, accel, lengths) -> Observation:
    ws = _Workspace(position.shape[0], position.shape[1], lengths)
    return _copy_obs(ws.observe(position, speed, accel, 0))


def _idm_into(out, tmp, speed, gap, dv, p: IDMParams, scalar: bool):
    """IDM acceleration for all followers into ``out`` (dv = v_pred - v), in place."""
    if not scalar:
        out[:] = idm_acceleration(speed, gap, speed + dv, p)
        return out
    v0, T, s0 = float(p.desired_speed_mps), float(p.time_gap_s), float(p.min_gap_m)
    am, b, delta = float(p.max_accel_mps2), float(p.comfort_decel_mps2), float(p.delta)
    # s* = s0 + max(0, v (T + (v - v_pred) / (2 sqrt(a b))))
    np.multiply(dv, -0.5 / np.sqrt(am * b), out=tmp)
    tmp += T
    tmp *= speed
    np.maximum(tmp, 0.0, out=tmp)
    tmp += s0
    np.divide(tmp, np.maximum(gap, MIN_GAP_EPS_M, out=out), out=tmp)
    tmp *= tmp  # (s*/s)^2
    np.multiply(speed, 1.0 / v0, out=out)
    if delta == 4.0:
        out *= out
        out *= out
    else:
        np.power(out, delta, out=out)
    out += tmp
    np.subtract(1.0, out, out=out)
    out *= am
    return out


class CavChannel:
    """What stands between the platoon and its CAV controllers, shared by every engine:
    sensor noise on what CAVs observe, V2X delay, packet loss (held last message) and the
    first-order actuator lag on what they command (SimulationOptions; all off by default)."""

    def __init__(self, opts: SimulationOptions, b: int, v_count: int, lengths: np.ndarray):
        if not 0.0 <= opts.packet_loss_prob < 1.0:
            raise ValueError(f"packet_loss_prob must be in [0, 1), got {opts.packet_loss_prob}")
        self.opts = opts
        self.b = b
        self.rng = np.random.default_rng(opts.seed)
        self.noisy = opts.speed_noise_std_mps > 0 or opts.position_noise_std_m > 0
        self.lossy = opts.packet_loss_prob > 0
        self.keep_copies = opts.v2x_delay_steps > 0 or self.lossy
        self.history: deque[Observation] = deque(maxlen=opts.v2x_delay_steps + 1)
        self.received: Observation | None = None  # last message that reached the CAVs
        self.actual = np.zeros((b, v_count))  # lagged actuator state
        self.seen_ws = _Workspace(b, v_count, lengths) if self.noisy else None

    def command(self, controller: Controller, obs: Observation, position, speed, accel,
                t: int) -> np.ndarray:
        """The CAV commands (B, V) for step t, given the true observation ``obs``."""
        opts = self.opts
        seen = obs
        if self.noisy:
            rng = self.rng
            seen = self.seen_ws.observe(
                position + rng.normal(0.0, opts.position_noise_std_m, position.shape),
                np.maximum(0.0, speed + rng.normal(0.0, opts.speed_noise_std_mps, speed.shape)),
                accel,
                t,
            )
        self.history.append(_copy_obs(seen) if self.keep_copies else seen)
        message = self.history[0]
        if self.lossy:
            if self.received is None:
                self.received = _copy_obs(message)
            else:
                arrived = self.rng.random(self.b) >= opts.packet_loss_prob
                for name in _OBS_FIELDS:
                    held, new = getattr(self.received, name), getattr(message, name)
                    held[arrived] = new[arrived]
                self.received.step = t
            message = self.received
        cmd = np.asarray(controller(message), dtype=float)
        if opts.actuator_lag_s > 0:
            self.actual = first_order_lag(self.actual, cmd, opts.actuator_lag_s, opts.dt_s)
            cmd = self.actual
        return cmd


def mark_collisions(collision: np.ndarray, gap: np.ndarray, t: int, last_valid) -> None:
    """Record sample t in ``collision`` (B,) for platoons whose first follower gap <= 0 is now,
    within their valid samples (shared by every engine)."""
    hit = np.min(gap[:, 1:], axis=1) <= 0.0
    if hit.any():
        hit &= (collision < 0) & (t <= last_valid)
        collision[hit] = t


def finish_rollout(recorded, final_state, leaders: LeaderProfiles, collision, topo,
                   record: bool, dt: float, extras: dict | None = None) -> Rollout:
    """The Rollout of an engine's loop: the recorded (x, v, a, gap) arrays, or with
    ``record=False`` only the final (x, v, a, gap) state in them (shared by every engine)."""
    rec_x, rec_v, rec_a, rec_g = recorded
    horizon = leaders.speed_mps.shape[1]
    if not record:
        rec_x[:, 0], rec_v[:, 0], rec_a[:, 0], rec_g[:, 0] = final_state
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
        extras=extras or {},
    )


def simulate(
    leaders: LeaderProfiles,
    topology: Sequence[int] | str,
    cav_controller: Controller | None,
    hdv_params,
    options: SimulationOptions | None = None,
    record: bool = True,
) -> Rollout:
    """Run B platoons behind their leaders over the leaders' common horizon.

    HDVs follow the car-following model of ``hdv_params`` (IDMParams or a physics.hdv
    parameter set; floats, or arrays per follower / per (platoon, vehicle)); CAVs follow
    ``cav_controller``, which receives an Observation whose arrays are only valid during the
    call (copy what you keep). Followers start at the leader's initial speed, each in its own
    model's equilibrium (physics.equilibrium, docs/spec.md §4; fallback notes in
    ``rollout.extras["notes"]``). With ``record=False`` only the final state and collisions
    are kept (for throughput benchmarks).
    """
    from mixedplatoon.topology import parse_topology

    opts = options or SimulationOptions()
    topo = parse_topology(topology)
    n_f = len(topo)
    b, horizon = leaders.speed_mps.shape
    v_count = n_f + 1
    if hasattr(hdv_params, "draw"):  # heterogeneous drivers (physics.hdv.population)
        hdv_params = hdv_params.draw(b, n_f)
    is_cav = np.array([False] + [t == 0 for t in topo])
    if is_cav.any() and cav_controller is None:
        raise ValueError(f"topology {''.join(map(str, topo))} has CAVs but no CAV controller")
    any_cav, all_cav = bool(is_cav.any()), bool(is_cav[1:].all())
    cav_f = is_cav[1:]  # over followers
    dt = opts.dt_s
    lengths = predecessor_lengths_m(leaders.length_m, n_f)
    # IDM keeps its in-place kernel; the other HDV models (physics.hdv) are batched steppers
    idm_hdv = isinstance(hdv_params, IDMParams)
    scalar_idm = idm_hdv and all(np.ndim(getattr(hdv_params, f)) == 0 for f in hdv_params.__dict__)
    hdv = hdv_params if scalar_idm or not idm_hdv else _params_for(hdv_params, b, v_count,
                                                                   slice(1, None))
    hdv_step = None if idm_hdv else make_stepper(hdv_params, b, n_f, dt, (opts.seed, 0x48))

    # Initial equilibrium.
    v0 = leaders.speed_mps[:, 0]
    notes: list[str] = []
    spacing0 = initial_spacings(v0, topo, hdv_params, leaders.length_m, cav_controller, notes)
    position = _vehicle_major(b, v_count)
    position[:, 0] = leaders.position_m[:, 0]
    position[:, 1:] = position[:, :1] - np.cumsum(spacing0, axis=1)
    speed = _vehicle_major(b, v_count)
    speed[:] = v0[:, None]
    accel = _vehicle_major(b, v_count)
    accel[:, 0] = leaders.accel_mps2[:, 0]
    if cav_controller is not None:
        cav_controller.reset(b, topo)
    ws = _Workspace(b, v_count, lengths)
    channel = CavChannel(opts, b, v_count, lengths)

    # recorded as (T, V, B) for contiguous writes, returned as (B, T, V) views
    shape = (horizon if record else 1, v_count, b)
    rec_x, rec_v, rec_a, rec_g = (np.zeros(shape).transpose(2, 0, 1) for _ in range(4))
    collision = np.full(b, -1, dtype=np.int64)
    last_valid = leaders.n_samples - 1
    cmd, tmp, vplus = ws.cmd, ws.tmp, ws.tmp2
    half_dt = 0.5 * dt

    for t in range(horizon):
        obs = ws.observe(position, speed, accel, t)
        gap_now = obs.gap
        mark_collisions(collision, gap_now, t, last_valid)
        if record:
            rec_x[:, t], rec_v[:, t], rec_g[:, t] = position, speed, gap_now
        if t == horizon - 1 or (opts.stop_on_collision and np.all(collision >= 0)):
            if record:
                rec_a[:, t] = accel
            break
        fspeed = speed[:, 1:]
        if not all_cav:
            if hdv_step is None:
                _idm_into(cmd, tmp, fspeed, gap_now[:, 1:], obs.dv[:, 1:], hdv, scalar_idm)
            else:
                cmd[:] = hdv_step(speed, gap_now, obs.dv, accel, t)
        if any_cav:
            cav_cmd = channel.command(cav_controller, obs, position, speed, accel, t)
            if all_cav:
                cmd[:] = cav_cmd[:, 1:]
            else:
                np.copyto(cmd, cav_cmd[:, 1:], where=cav_f)
        # bounds (docs/spec.md §4): [a_min, a_max], and 0 <= v + a dt <= v_max
        np.clip(cmd, opts.a_min_mps2, opts.a_max_mps2, out=cmd)
        np.multiply(fspeed, -1.0 / dt, out=tmp)
        np.maximum(cmd, tmp, out=cmd)
        np.subtract(opts.max_speed_mps, fspeed, out=tmp)
        tmp *= 1.0 / dt
        np.minimum(cmd, tmp, out=cmd)
        # ballistic update, in place on the follower columns
        np.multiply(cmd, dt, out=vplus)
        vplus += fspeed
        np.maximum(vplus, 0.0, out=vplus)  # v'
        np.subtract(vplus, fspeed, out=tmp)
        tmp *= 1.0 / dt  # effective acceleration
        accel[:, 1:] = tmp
        accel[:, 0] = leaders.accel_mps2[:, t]
        if record:
            rec_a[:, t] = accel
        np.add(fspeed, vplus, out=tmp)
        tmp *= half_dt
        position[:, 1:] += tmp
        fspeed[:] = vplus
        position[:, 0] = leaders.position_m[:, t + 1]
        speed[:, 0] = leaders.speed_mps[:, t + 1]
        accel[:, 0] = leaders.accel_mps2[:, t + 1]

    final_gap = None if record else ws.observe(position, speed, accel, horizon - 1).gap
    return finish_rollout((rec_x, rec_v, rec_a, rec_g), (position, speed, accel, final_gap),
                          leaders, collision, topo, record, dt, {"notes": notes})
