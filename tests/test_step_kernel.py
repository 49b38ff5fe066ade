"""The one step kernel (physics.kinematics) and the one message path (physics.channel)."""

from __future__ import annotations

import numpy as np

from mixedplatoon.physics.channel import CavChannel, receive
from mixedplatoon.physics.kinematics import (
    StepBounds,
    ballistic_step,
    bound_acceleration,
    bounded_ballistic_step,
    lag_factor,
    lagged_command,
)
from mixedplatoon.physics.observe import ObservationBuffers
from mixedplatoon.physics.rollout import SimulationOptions


def test_bounded_step_by_hand():
    # v = 1 m/s, a = -30 m/s^2: clipped to a_min = -3.9624, v' = 1 - 0.39624, x' by trapezoid
    x, v, a = bounded_ballistic_step(np.array([10.0]), np.array([1.0]), np.array([-30.0]))
    assert abs(v[0] - (1.0 - 0.39624)) < 1e-15 and x[0] == 10.0 + (1.0 + v[0]) * 0.05
    assert abs(a[0] - (-3.9624)) < 1e-12
    # v = 0.1 m/s braking at a_min: stops inside the step, never reverses (floor -v / dt)
    x, v, a = bounded_ballistic_step(np.array([0.0]), np.array([0.1]), np.array([-3.0]))
    assert v[0] == 0.0 and abs(a[0] + 1.0) < 1e-12 and abs(x[0] - 0.005) < 1e-15
    # the top speed binds: v = 49.9, a = +3 gives v' = v_max = 50 m/s
    _, v, _ = bounded_ballistic_step(np.array([0.0]), np.array([49.9]), np.array([3.0]))
    assert abs(v[0] - 50.0) < 1e-12


def test_in_place_buffers_give_the_same_bits():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 500, (64, 9))
    v = rng.uniform(0, 40, (64, 9))
    cmd = rng.uniform(-8, 8, (64, 9))
    bounds = StepBounds(0.1, -3.9624, 3.9624, 50.0)
    ref = bounded_ballistic_step(x, v, cmd, bounds)
    x_buf, v_buf, a_buf, work = x.copy(), np.empty_like(v), cmd.copy(), np.empty_like(v)
    out = bounded_ballistic_step(x_buf, v, a_buf, bounds, out=(x_buf, v_buf, a_buf), work=work)
    for got, want in zip(out, ref, strict=True):
        np.testing.assert_array_equal(got, want)
    # the two halves give the same as the whole
    a = bound_acceleration(v, cmd, 0.1)
    for got, want in zip(ballistic_step(x, v, a, 0.1), ref, strict=True):
        np.testing.assert_array_equal(got, want)


def test_lag_is_the_exact_discretisation():
    alpha = lag_factor(0.5, 0.1)
    assert abs(alpha - (1 - np.exp(-0.2))) < 1e-15 and lag_factor(0.0, 0.1) == 1.0
    a = np.zeros(1)
    for _ in range(10):  # a step command held for 1 s reaches 1 - exp(-1 / T_a)
        a = lagged_command(a, np.ones(1), alpha)
    assert abs(a[0] - (1 - np.exp(-2.0))) < 1e-12


def test_receive_delays_and_holds_lost_messages():
    b, v_count, delay = 2, 3, 2
    ring = tuple(np.zeros((b, delay + 1, v_count)) for _ in range(3))
    held = tuple(np.zeros((b, v_count)) for _ in range(3))
    rows = np.arange(b)
    for t in range(6):
        state = np.full((b, v_count), float(t))
        arrived = np.array([True, t not in (4, 5)])  # platoon 1 loses the messages of t = 4, 5
        receive(ring, held, rows, t, state, state, state, None, None, delay, arrived)
        expect0 = max(t - delay, 0)
        expect1 = expect0 if t < 4 else 1  # held: the message received at t = 3 (state 1)
        assert held[0][0, 0] == expect0 and held[1][1, 0] == expect1


def test_channel_with_only_delay_shows_the_old_observation():
    opts = SimulationOptions(v2x_delay_steps=2)
    lengths = np.full((1, 3), 4.572)
    lengths[0, 0] = np.nan
    channel = CavChannel(opts, 1, 3, lengths)
    ws = ObservationBuffers(1, 3, lengths)
    seen = []
    for t in range(5):
        x = np.array([[100.0 + t, 80.0 + t, 60.0 + t]])
        v = np.array([[10.0 + t, 10.0, 10.0]])
        obs = ws.observe(x, v, np.zeros((1, 3)), t)
        msg = channel.message(obs, x, v, np.zeros((1, 3)), t)
        seen.append((msg.step, msg.speed[0, 0], msg.dv[0, 1]))
    assert seen == [(0, 10.0, 0.0), (0, 10.0, 0.0), (0, 10.0, 0.0), (1, 11.0, 1.0), (2, 12.0, 2.0)]
