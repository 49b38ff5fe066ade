"""Domain randomisation of the training env (env.randomization, ModuleCore(randomization=)).

The randomised env is checked against physics.rollout.simulate (CavChannel), an independent
implementation of lag, delay, noise and loss, with the options the env reports it drew.
"""

import dataclasses

import numpy as np
import pytest

from mixedplatoon.engines.internal import simulate
from mixedplatoon.env.action import ActionSpec, command_from_platoon
from mixedplatoon.env.core import ModuleCore
from mixedplatoon.env.leaders import synthetic_profiles
from mixedplatoon.env.observation import observation_from_platoon
from mixedplatoon.env.randomization import (
    NAMED,
    DomainRandomization,
    RandomizationError,
    get_randomization,
)
from mixedplatoon.env.reward import RewardConfig
from mixedplatoon.physics.idm import IDMParams
from mixedplatoon.physics.rollout import LeaderProfiles
from mixedplatoon.topology import decompose
from mixedplatoon.train.presets import get_preset

SPEC = ActionSpec("residual-ctgff", 0.15, 0.6, 0.4, 0.5, True)


def _policy(k):
    """A fixed float64 policy that depends on every observation entry (obs_variant v2)."""
    w = np.random.default_rng(3).normal(0.0, 0.4, (5 * k + 1, k))
    return lambda obs: 0.5 * np.tanh(np.asarray(obs, dtype=float) @ w)


class _Ctrl:
    """The same policy as a physics.rollout controller (what controllers/rl.py does)."""

    def __init__(self, k):
        self.k, self.pi = k, _policy(k)

    def reset(self, n, topology):
        self.sub = decompose(topology)[0]

    def __call__(self, obs):
        a = np.zeros_like(obs.speed)
        x = observation_from_platoon(obs, self.sub, "v2")
        a[:, list(self.sub.cavs)] = command_from_platoon(self.pi(x), obs, self.sub, SPEC)
        return a


def _core(k, leaders, dr, n=1, steps=None):
    return ModuleCore(k, leaders, num_envs=n, reward=RewardConfig(variant="v3"),
                      obs_variant="v2", episode_steps=steps, action=SPEC, randomization=dr)


def _run_env(core, pi):
    obs = core.reset(seeds=[0])
    xs, vs = [core.x[0].copy()], [core.v[0].copy()]
    done = False
    while not done:
        obs, _, term, trunc, _ = core.step(pi(obs))
        xs.append(core.x[0].copy())
        vs.append(core.v[0].copy())
        done = bool(term[0] or trunc[0])
    return np.array(xs), np.array(vs)


CASES = {
    "all": dict(lag_s=(0.3, 0.3), delay_steps=(3, 3), speed_noise_std=(0.2, 0.2),
                position_noise_std=(0.4, 0.4), packet_loss=(0.3, 0.3)),
    "lag": dict(lag_s=(0.45, 0.45)),
    "delay": dict(delay_steps=(5, 5)),
    "noise": dict(speed_noise_std=(0.3, 0.3), position_noise_std=(0.5, 0.5)),
    "loss": dict(packet_loss=(0.5, 0.5)),
    "drawn": NAMED["robustness-joint"].to_dict(),
    "noise-at-standstill": dict(speed_noise_std=(0.3, 0.3)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_randomised_episode_equals_simulate_with_the_drawn_options(case):
    k = 3
    leader = synthetic_profiles(1, 260, seed=11)
    if case == "noise-at-standstill":  # noisy speeds below 0 are floored (CavChannel)
        leader = LeaderProfiles.from_speeds([np.r_[np.linspace(4.0, 0.0, 60), np.zeros(200)]])
    dr = get_randomization(CASES[case])
    core = _core(k, leader, dr)
    env_x, env_v = _run_env(core, _policy(k))
    opts = core.episode_options(0)
    lo = {n: tuple(getattr(dr, n)) for n in ("lag_s", "speed_noise_std", "packet_loss")}
    assert lo["lag_s"][0] <= opts.actuator_lag_s <= lo["lag_s"][1]
    assert dr.delay_steps[0] <= opts.v2x_delay_steps <= dr.delay_steps[1]
    if case == "all":
        assert (opts.actuator_lag_s, opts.v2x_delay_steps, opts.packet_loss_prob) == (0.3, 3, 0.3)
    roll = simulate(leader, "0" * k, _Ctrl(k), IDMParams(), opts)
    n = env_x.shape[0]
    assert roll.collision_step[0] < 0 and n == roll.position.shape[1] == 260
    # same float64 operations up to summation order (initial positions: cumsum vs multiple,
    # lag factor exp on an array vs a scalar): agreement to 1e-9 m and m/s over 259 steps
    np.testing.assert_allclose(roll.position[0], env_x, atol=1e-9, rtol=0)
    np.testing.assert_allclose(roll.speed[0], env_v, atol=1e-9, rtol=0)
    # and the condition matters: without it the trajectory is a different one
    plain_x, _ = _run_env(_core(k, leader, None), _policy(k))
    assert np.abs(plain_x - env_x).max() > 1e-3


def test_off_and_all_zero_draws_are_bit_identical_to_no_randomisation():
    leaders = synthetic_profiles(5, 400, seed=2)
    dr = DomainRandomization(packet_loss=(0.0, 0.5), lag_s=(0.0, 0.5),
                             nominal_prob=1.0 - 1e-12)  # active, but every draw nominal
    assert dr.active and get_randomization(None) is None
    a, b = _core(5, leaders, None, n=8, steps=120), _core(5, leaders, dr, n=8, steps=120)
    assert a.randomization is None and b.randomization is dr
    rng = np.random.default_rng(0)
    oa, ob = a.reset(seeds=range(8)), b.reset(seeds=range(8))
    done_any = False
    for _ in range(300):  # through segment ends and collisions (large random actions)
        assert np.array_equal(oa, ob)
        act = rng.normal(0.0, 0.6, (8, 5))
        ra, rb = a.step(act), b.step(act)
        for x, y in zip(ra[:4], rb[:4], strict=True):
            assert np.array_equal(x, y)
        oa, ob = ra[0], rb[0]
        done = ra[2] | ra[3]
        if done.any():
            done_any = True
            oa, ob = a.reset(mask=done), b.reset(mask=done)
            assert not np.any(b.dr_lag) and not np.any(b.dr_loss)
    assert done_any
    assert a.episode.tolist() == b.episode.tolist()


def test_draws_are_seeded_batch_independent_and_within_ranges():
    leaders = synthetic_profiles(4, 400, seed=1)
    dr = NAMED["robustness"]

    def options(core, rows, episodes):
        out = []
        for _ in range(episodes):
            out.append([core.episode_options(r) for r in rows])
            core.reset()
        return out

    one = _core(2, leaders, dr, n=1, steps=100)
    one.reset(seeds=[7])
    many = _core(2, leaders, dr, n=4, steps=100)
    many.reset(seeds=[3, 7, 9, 11])
    assert options(one, [0], 6) == [[row[1]] for row in options(many, [0, 1, 2, 3], 6)]
    again = _core(2, leaders, dr, n=1, steps=100)
    again.reset(seeds=[7])
    first = options(again, [0], 3)
    again.reset(seeds=[7])
    assert options(again, [0], 3) == first
    again.reset(seeds=[8])
    assert options(again, [0], 3) != first

    # distribution of the 'one' mode over many episode hashes
    from mixedplatoon.env.core import splitmix64

    d = dr.draw(splitmix64(np.arange(20000, dtype=np.uint64)))
    fams = ("lag_s", "delay_steps", "speed_noise_std", "position_noise_std", "packet_loss")
    on = np.stack([d[f] > 0 for f in fams])
    assert on.sum(axis=0).max() == 1  # at most one family per episode
    nominal = ~on.any(axis=0)
    # 20 % nominal + the 1/6 of delay draws that are 0 among the 16 % delay episodes
    expect = 0.2 + 0.8 / 5 / 6
    assert abs(nominal.mean() - expect) < 4 * np.sqrt(expect * (1 - expect) / 20000)
    assert set(np.unique(d["delay_steps"])) == set(range(6))
    assert d["lag_s"].max() <= 0.5 and d["packet_loss"].max() <= 0.5
    assert d["speed_noise_std"].max() <= 0.3 and d["position_noise_std"].max() <= 0.5
    j = NAMED["robustness-joint"].draw(splitmix64(np.arange(2000, dtype=np.uint64)))
    assert (j["lag_s"] > 0).all() and (j["packet_loss"] > 0).all()


def test_checkpoint_state_resumes_a_randomised_core_exactly():
    leaders = synthetic_profiles(3, 400, seed=4)
    a = _core(4, leaders, "robustness-joint", n=4, steps=80)
    rng = np.random.default_rng(1)
    acts = rng.normal(0.0, 0.3, (200, 4, 4))

    def run(core, actions):
        out = []
        for act in actions:
            obs, r, te, tr, _ = core.step(act)
            done = te | tr
            if done.any():
                obs = core.reset(mask=done)
            out.append((obs, r))
        return out

    a.reset(seeds=[0, 1, 2, 3])
    run(a, acts[:50])
    state = a.get_state()
    assert "seen_x" in state and "actual" in state and "noise_v" in state
    tail = run(a, acts[50:])
    b = _core(4, leaders, "robustness-joint", n=4, steps=80)
    b.reset(seeds=[5, 5, 5, 5])
    b.set_state(state)
    for (o1, r1), (o2, r2) in zip(tail, run(b, acts[50:]), strict=True):
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2)


def test_default_dr_preset_and_bad_configs():
    p = get_preset("default-dr")
    base = get_preset("default")
    assert p.randomization == "robustness" and base.randomization is None
    assert p.override(randomization=None, name="default").to_dict()["timesteps"] == \
        base.to_dict()["timesteps"]
    assert get_randomization(p.randomization) is NAMED["robustness"]
    with pytest.raises(RandomizationError, match="unknown domain randomisation 'nope'"):
        get_randomization("nope")
    with pytest.raises(RandomizationError, match="lag_s range"):
        DomainRandomization(lag_s=(0.5, 0.1))
    with pytest.raises(RandomizationError, match="delay_steps must be whole steps"):
        DomainRandomization(delay_steps=(0, 2.5))
    with pytest.raises(RandomizationError, match="packet_loss must stay below 1"):
        DomainRandomization(packet_loss=(0.0, 1.0))
    with pytest.raises(RandomizationError, match="mode"):
        DomainRandomization(mode="sometimes")
    with pytest.raises(RandomizationError, match="unknown domain-randomisation fields"):
        DomainRandomization.from_dict({"lag": [0, 1]})
    cfg = NAMED["robustness"]
    assert DomainRandomization.from_dict(cfg.to_dict()) == cfg


def test_default_dr_training_resumes_bit_identically(tmp_path):
    """train_module(preset=default-dr): the randomised env state survives a checkpoint."""
    import json

    from safetensors.numpy import load_file

    from mixedplatoon.train.trainer import TrainingInterrupted, train_module

    tiny = get_preset("default-dr").override(n_envs=4, n_steps=32, batch_size=64, n_epochs=2,
                                             episode_steps=80)
    leaders = synthetic_profiles(6, 300, seed=3)
    kw = dict(leaders=leaders, timesteps=128 * 3, seed=4, progress=False, plot=False)
    train_module(2, tmp_path / "full", tiny, checkpoint_every=1, **kw)
    with pytest.raises(TrainingInterrupted):
        train_module(2, tmp_path / "cut", tiny, checkpoint_every=100, stop_after_updates=2,
                     **kw)
    train_module(2, tmp_path / "cut", tiny, resume=True, **kw)
    a, b = load_file(str(tmp_path / "full/module.safetensors")), \
        load_file(str(tmp_path / "cut/module.safetensors"))
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    cfg = json.loads((tmp_path / "full/config.json").read_text())
    assert cfg["preset"]["randomization"] == "robustness"
    # and the randomisation changed the run: same everything without it gives other weights
    train_module(2, tmp_path / "plain", dataclasses.replace(tiny, randomization=None), **kw)
    c = load_file(str(tmp_path / "plain/module.safetensors"))
    assert any(not np.array_equal(a[n], c[n]) for n in a)
