"""Anticipation inputs (env.history): alignment without look-ahead, named errors, and the
determinism of a training run that uses them (with the behaviour-cloning warm start)."""


import numpy as np
import pytest

from mixedplatoon.env.core import ModuleCore
from mixedplatoon.env.leaders import synthetic_profiles
from mixedplatoon.module.history import HistoryError, HistorySpec, LeaderHistory
from mixedplatoon.module.spec import ActionSpec, ModuleSpec, ObservationLayout
from mixedplatoon.physics.rollout import LeaderProfiles
from mixedplatoon.train.presets import SCRATCH, PresetError
from mixedplatoon.train.trainer import train_module
from mixedplatoon.units import ACCEL_MAX_MPS2, DT_S


def _profile(speed):
    """One leader from a speed record: accel[t] takes v[t] to v[t+1], ballistic positions."""
    v = np.asarray(speed, float)
    a = np.append(np.diff(v) / DT_S, 0.0)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * DT_S + 0.5 * a[:-1] * DT_S**2)])
    return LeaderProfiles(x[None], v[None], a[None], np.array([4.5]), np.array([v.size]),
                          ("lead",))


def _observations(profile, spec, steps):
    mspec = ModuleSpec(2, ObservationLayout("v2", extra=(spec.block_name,)), ActionSpec())
    core = ModuleCore(2, profile, num_envs=1, episode_steps=None, spec=mspec)
    obs = [core.reset(seeds=[0])[0].copy()]
    for _ in range(steps):  # a ctg law on the observed dd, dv: actions follow observations
        x = obs[-1][:8].reshape(2, 4)
        o, _, term, trunc, _ = core.step((0.3 * 10 * x[:, 3] + 0.75 * 5 * x[:, 2])[None])
        assert not (term or trunc)
        obs.append(o[0].copy())
    return np.array(obs)


def test_history_sees_only_the_past():
    t = np.arange(400) * DT_S
    base = 12.0 + 2.0 * np.sin(2 * np.pi * t / 20.0)
    cut = 150  # the two leaders' speeds agree on samples 0..cut, so accel agrees on 0..cut-1
    other = base.copy()
    other[cut + 1:] += np.linspace(0.0, 6.0, other.size - cut - 1)
    spec = HistorySpec(horizon_s=2.0, sample_s=0.5)
    a = _observations(_profile(base), spec, 200)
    b = _observations(_profile(other), spec, 200)
    # the leader whose future differs gives the identical observation up to the last step
    # before the difference is observable (the leader's accel at cut broadcasts v[cut+1])
    np.testing.assert_array_equal(a[:cut], b[:cut])
    assert not np.array_equal(a[cut + 5], b[cut + 5])  # afterwards they differ (test can fail)
    # the block holds the recorded speed / accel j * 0.5 s ago, oldest first; before the
    # first step the first value is held
    block = a[:, -spec.size:]
    acc = np.append(np.diff(base) / DT_S, 0.0)
    for step in (0, 3, 12, 100):
        lags = 5 * np.arange(spec.n_samples, 0, -1)
        idx = np.maximum(step - lags, 0)
        np.testing.assert_allclose(block[step, :spec.n_samples], base[idx] / 30.0)
        np.testing.assert_allclose(block[step, spec.n_samples:], acc[idx] / ACCEL_MAX_MPS2)


def test_ring_buffer_matches_a_plain_list():
    spec = HistorySpec(1.0, 0.2)
    hist = LeaderHistory(spec, 1)
    rng = np.random.default_rng(0)
    vals = list(rng.normal(10, 1, 40))
    hist.observe([vals[0]], [0.0], 0)
    for step in range(1, 40):
        hist.observe([vals[step]], [0.0], step)
        hist.observe([vals[step] + 5.0], [0.0], step)  # the same step again: no push
        want = [vals[max(step - lag, 0)] / 30.0 for lag in (10, 8, 6, 4, 2)]
        np.testing.assert_allclose(hist.block()[0, :5], want)


@pytest.mark.parametrize(("h", "s", "msg"), [
    (0.0, 0.5, "history length H must be > 0 s, got 0.0 s"),
    (-2.0, 0.5, "must be > 0 s"),
    (1.0, 0.15, "not a whole number"),
    (1.0, 0.3, "not a multiple"),
    (float("nan"), 0.5, "must be > 0 s"),
])
def test_bad_history_settings_are_named(h, s, msg):
    with pytest.raises(HistoryError, match=msg):
        HistorySpec(h, s)
    with pytest.raises((HistoryError, PresetError), match=msg):
        SCRATCH.override(history_s=h, history_sample_s=s)


def test_training_with_history_and_warm_start_is_deterministic(twin_training):
    leaders = synthetic_profiles(6, 300, seed=3)
    tiny = SCRATCH.override(n_envs=4, n_steps=32, batch_size=64, n_epochs=2, episode_steps=80,
                            policy_warmup_updates=1, history_s=1.0,
                            extra={"bc": {"gains": (0.3, 0.75, 0.3), "steps": 40,
                                          "epochs": 2, "batch_size": 64}})
    card = twin_training(2, tiny, leaders)
    assert card["obs_extra"] == ["leader_history:H=1:s=0.5"]
    assert card["obs_dim"] == 4 * 2 + 1 + 2 + 4  # v2 for k = 2 + 2 speeds + 2 accels
    assert card["action_variant"] == "direct-capped"
    assert card["warm_start"]["samples"] == 4 * 40 and card["warm_start"]["fit_rms_mps2"] < 1.0


def test_resume_with_history_equals_uninterrupted(tmp_path):
    """The leader-history buffers are part of a checkpoint: a run with the history observation
    that is interrupted and resumed ends bit-identical to the uninterrupted run (episodes
    shorter than the horizon would hide a lost buffer, so episodes are long)."""
    from mixedplatoon.train.presets import ANTICIPATION
    from mixedplatoon.train.trainer import TrainingInterrupted

    leaders = synthetic_profiles(6, 300, seed=3)
    tiny = ANTICIPATION.override(n_envs=4, n_steps=32, batch_size=64, n_epochs=2,
                                 episode_steps=200, history_s=2.0)
    budget = 128 * 4
    train_module(1, tmp_path / "full", tiny, leaders=leaders, timesteps=budget, seed=2,
                 progress=False, plot=False)
    with pytest.raises(TrainingInterrupted):
        train_module(1, tmp_path / "cut", tiny, leaders=leaders, timesteps=budget, seed=2,
                     progress=False, plot=False, checkpoint_every=1, stop_after_updates=2)
    train_module(1, tmp_path / "cut", tiny, leaders=leaders, timesteps=budget, seed=2,
                 progress=False, plot=False, resume=True)
    from safetensors.numpy import load_file

    wa, wb = (load_file(str(tmp_path / n / "module.safetensors")) for n in ("full", "cut"))
    for key in wa:
        np.testing.assert_array_equal(wa[key], wb[key], err_msg=key)


def test_history_state_round_trip():
    """LeaderHistory's state restores the same future blocks (saved mid-episode)."""
    spec = HistorySpec(1.0, 0.5)
    a, b = LeaderHistory(spec, 2), LeaderHistory(spec, 2)
    rng = np.random.default_rng(0)
    for step in range(7):
        a.observe(rng.uniform(5, 15, 2), rng.uniform(-1, 1, 2), step)
    b.set_state(a.get_state())
    for step in range(7, 20):
        v, acc = rng.uniform(5, 15, 2), rng.uniform(-1, 1, 2)
        a.observe(v, acc, step)
        b.observe(v, acc, step)
        np.testing.assert_array_equal(a.block(), b.block())
    with pytest.raises(ValueError, match="speed"):
        b.set_state({**a.get_state(), "speed": np.zeros((3, 3))})
