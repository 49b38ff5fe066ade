"""The CAV channel (docs/spec.md §4): what stands between the platoon and its CAV controllers.

In order: sensor noise on the positions and speeds a CAV observes (speeds floored at 0), the
V2X delay (the message is whole steps old), packet loss (a lost message leaves the last one
received in force) and, on the way back, the first-order actuator lag on the command
(physics.kinematics.lagged_command). ``receive`` is the one implementation of the message
path, used by the engines (``CavChannel``) and by the training environment (env.core), which
draws its noise and losses per episode in the same order as ``CavChannel`` draws them per step.
"""

from __future__ import annotations

import numpy as np

from mixedplatoon.physics.kinematics import lag_factor, lagged_command
from mixedplatoon.physics.observe import ObservationBuffers
from mixedplatoon.physics.rollout_types import Controller, Observation, SimulationOptions

Triple = tuple[np.ndarray, np.ndarray, np.ndarray]  # (x, v, a) buffers


def receive(ring: Triple, held: Triple, rows: np.ndarray, t: np.ndarray | int,
            x: np.ndarray, v: np.ndarray, a: np.ndarray,
            noise_x: np.ndarray | None, noise_v: np.ndarray | None,
            delay_steps: np.ndarray | int, arrived: np.ndarray) -> None:
    """One step of the message path for platoons ``rows`` (int array), in place.

    ring: (x, v, a) arrays (B, M, V) of the last M >= delay + 1 sensed states; held: (x, v, a)
    arrays (B, V), the message each platoon's CAVs act on. x, v, a: (n, V) true states of the
    rows at their step t ((n,) or a scalar); noise_x / noise_v: (n, V) sensor noise or None;
    delay_steps: (n,) or a scalar; arrived: (n,) bool, False where the message is lost."""
    ring_x, ring_v, ring_a = ring
    held_x, held_v, held_a = held
    t = np.asarray(t)
    slot = t % ring_x.shape[1]
    ring_x[rows, slot] = x if noise_x is None else x + noise_x
    ring_v[rows, slot] = v if noise_v is None else np.maximum(0.0, v + noise_v)
    ring_a[rows, slot] = a
    message = np.broadcast_to(np.maximum(t - delay_steps, 0) % ring_x.shape[1], rows.shape)
    got, slot_got = rows[arrived], message[arrived]
    held_x[got] = ring_x[got, slot_got]
    held_v[got] = ring_v[got, slot_got]
    held_a[got] = ring_a[got, slot_got]


class CavChannel:
    """The channel of one engine run: B platoons under one SimulationOptions condition (all
    off by default, then controllers see the true observation, uncopied)."""

    def __init__(self, opts: SimulationOptions, b: int, v_count: int, lengths: np.ndarray):
        if not 0.0 <= opts.packet_loss_prob < 1.0:
            raise ValueError(f"packet_loss_prob must be in [0, 1), got {opts.packet_loss_prob}")
        self.opts = opts
        self.b = b
        self.rng = np.random.default_rng(opts.seed)
        self.noisy = opts.speed_noise_std_mps > 0 or opts.position_noise_std_m > 0
        self.lossy = opts.packet_loss_prob > 0
        self.delay = int(opts.v2x_delay_steps)
        self.through = not (self.noisy or self.lossy or self.delay > 0)
        self.lagging = opts.actuator_lag_s > 0
        self.alpha = lag_factor(opts.actuator_lag_s, opts.dt_s)
        self.actual = np.zeros((b, v_count))  # lagged actuator state
        if not self.through:
            m = self.delay + 1
            self.ring: Triple = (np.zeros((b, m, v_count)), np.zeros((b, m, v_count)),
                                 np.zeros((b, m, v_count)))
            self.held: Triple = (np.zeros((b, v_count)), np.zeros((b, v_count)),
                                 np.zeros((b, v_count)))
            self.rows = np.arange(b)
            self.everyone = np.ones(b, bool)
            self.buffers = ObservationBuffers(b, v_count, lengths)

    def message(self, obs: Observation, position: np.ndarray, speed: np.ndarray,
                accel: np.ndarray, t: int) -> Observation:
        """What the CAVs receive at step t, given the true state and its observation ``obs``."""
        if self.through:
            return obs
        opts, rng = self.opts, self.rng
        noise_x = noise_v = None
        if self.noisy:
            noise_x = rng.normal(0.0, opts.position_noise_std_m, position.shape)
            noise_v = rng.normal(0.0, opts.speed_noise_std_mps, speed.shape)
        arrived = self.everyone
        if self.lossy and t > 0:
            arrived = rng.random(self.b) >= opts.packet_loss_prob
        receive(self.ring, self.held, self.rows, t, position, speed, accel, noise_x, noise_v,
                self.delay, arrived)
        step = t if self.lossy else max(t - self.delay, 0)
        held_x, held_v, held_a = self.held
        return self.buffers.observe(held_x, held_v, held_a, step)

    def command(self, controller: Controller, obs: Observation, position: np.ndarray,
                speed: np.ndarray, accel: np.ndarray, t: int) -> np.ndarray:
        """The CAV commands (B, V) for step t, given the true observation ``obs``: the
        controller acts on the received message, the actuator lags behind its command."""
        cmd = np.asarray(controller(self.message(obs, position, speed, accel, t)), dtype=float)
        if self.lagging:
            self.actual = lagged_command(self.actual, cmd, self.alpha)
            cmd = self.actual
        return cmd
