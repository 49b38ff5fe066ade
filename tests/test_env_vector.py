"""Batched vector environments: identical transitions to the single env for the same seeds."""

import gymnasium as gym
import numpy as np
import pytest

import mixedplatoon.env  # noqa: F401
from mixedplatoon.env.leaders import synthetic_profiles
from mixedplatoon.env.module_env import ModuleEnv
from mixedplatoon.env.vector import ModuleVecEnv, ModuleVectorEnv

LEADERS = synthetic_profiles(6, 320, seed=7)
KW = dict(k=3, leaders=LEADERS, reward_variant="v2", obs_variant="v2", episode_steps=60)


def _actions(steps, b, k, seed=0):
    rng = np.random.default_rng(seed)
    # mostly gentle, sometimes full throttle: produces collisions as well as segment ends
    a = rng.normal(0.0, 0.6, (steps, b, k))
    a[rng.random((steps, b)) < 0.05] = 3.9
    return a.astype(np.float32)


def _single_runs(seeds, acts):
    out = []
    for b, seed in enumerate(seeds):
        env = ModuleEnv(**KW)
        obs, _ = env.reset(seed=seed)
        rows = []
        for t in range(acts.shape[0]):
            nxt, r, term, trunc, info = env.step(acts[t, b])
            rows.append((obs, r, term, trunc, nxt))
            obs = nxt
            if term or trunc:
                obs, _ = env.reset()
        out.append(rows)
    return out


def test_vector_env_matches_single_envs_exactly():
    seeds = [11, 12, 13, 14]
    acts = _actions(200, len(seeds), 3)
    single = _single_runs(seeds, acts)
    venv = ModuleVectorEnv(num_envs=len(seeds), **KW)
    obs, _ = venv.reset(seed=seeds)
    n_done = {"term": 0, "trunc": 0}
    for t in range(acts.shape[0]):
        nxt, r, term, trunc, infos = venv.step(acts[t])
        for b in range(len(seeds)):
            o, rs, te, tr, nx = single[b][t]
            np.testing.assert_array_equal(obs[b], o)
            assert r[b] == rs and term[b] == te and trunc[b] == tr
            final = infos["final_obs"][b] if (te or tr) else nxt[b]
            np.testing.assert_array_equal(final, nx)
        n_done["term"] += int(term.sum())
        n_done["trunc"] += int(trunc.sum())
        obs = nxt
    assert n_done["term"] > 0 and n_done["trunc"] > 0  # both episode ends were exercised


def test_sb3_vecenv_matches_gymnasium_vector_env():
    seeds = [3, 4, 5]
    acts = _actions(150, 3, 3, seed=1)
    gvec = ModuleVectorEnv(num_envs=3, **KW)
    svec = ModuleVecEnv(num_envs=3, **KW)
    go, _ = gvec.reset(seed=seeds)
    svec.seed(3)  # SB3 convention: seed + i
    so = svec.reset()
    np.testing.assert_array_equal(go, so)
    for t in range(acts.shape[0]):
        go, gr, gterm, gtrunc, ginfo = gvec.step(acts[t])
        so, sr, sdone, sinfo = svec.step(acts[t])
        np.testing.assert_array_equal(go, so)
        np.testing.assert_allclose(sr, gr.astype(np.float32))
        np.testing.assert_array_equal(sdone, gterm | gtrunc)
        for b in np.flatnonzero(sdone):
            np.testing.assert_array_equal(sinfo[b]["terminal_observation"], ginfo["final_obs"][b])
            assert sinfo[b]["TimeLimit.truncated"] == bool(gtrunc[b])
            assert "r" in sinfo[b]["episode"]


def test_make_vec_and_episode_draws_independent_of_batch_size():
    v = gym.make_vec("mixedplatoon/Module-v0", num_envs=5, vectorization_mode="vector_entry_point",
                     **KW)
    assert isinstance(v.unwrapped if hasattr(v, "unwrapped") else v, ModuleVectorEnv)
    big = ModuleVectorEnv(num_envs=5, **KW)
    big.reset(seed=[20, 21, 22, 23, 24])
    small = ModuleVectorEnv(num_envs=1, **KW)
    small.reset(seed=[22])
    assert big.core.leader[2] == small.core.leader[0]
    assert big.core.offset[2] == small.core.offset[0]
    # different seeds draw different segments (6 leaders x 260 offsets)
    draws = set(zip(big.core.leader.tolist(), big.core.offset.tolist(), strict=True))
    assert len(draws) > 1


def test_sb3_env_checker_and_seed_errors():
    from stable_baselines3.common.env_checker import check_env as sb3_check

    sb3_check(ModuleEnv(**KW), warn=False)
    venv = ModuleVectorEnv(num_envs=2, **KW)
    with pytest.raises(ValueError, match="one int seed per sub-environment"):
        venv.reset(seed=[1, 2, 3])
