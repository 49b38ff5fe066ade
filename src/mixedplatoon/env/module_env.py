"""Gymnasium environment of control module M_k (docs/spec.md §6): a batch of one of ModuleCore.

Observation: ``env.observation.module_observation`` (4k numbers for obs variant 'paper',
4k + 1 + k for 'v2'), float32. Action: k accelerations in m/s^2, Box[a_min, a_max]
(commands outside are clipped, and further bounded so speed stays >= 0). Reward: the sum over
the k CAVs of ``env.reward.module_reward`` (variant 'paper' or 'v2'; F = energy_weight).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from mixedplatoon.env.action import ActionSpec
from mixedplatoon.env.core import PAPER_EPISODE_STEPS, ModuleCore
from mixedplatoon.env.reward import RewardConfig
from mixedplatoon.units import ENERGY_WEIGHT_F


def make_core(k: int, num_envs: int, leaders=None, energy_weight: float = ENERGY_WEIGHT_F,
              reward_variant: str = "paper", obs_variant: str = "paper",
              episode_steps: int | None = PAPER_EPISODE_STEPS, stability_check: str = "window",
              guided_leaders=None, guided_episodes: int = 0, reward: RewardConfig | None = None,
              exponent_scale: float = 1.0, action=None, randomization=None, history=None):
    """Build the shared core; ``leaders=None`` loads the training split (never held-out data)."""
    if leaders is None:
        from mixedplatoon.env.leaders import training_pool

        leaders = training_pool(min_duration_s=(episode_steps or 1) * 0.1)
    cfg = reward or RewardConfig(variant=reward_variant, energy_weight=float(energy_weight),
                                 stability_check=stability_check,
                                 exponent_scale=float(exponent_scale))
    return ModuleCore(k, leaders, num_envs=num_envs, reward=cfg, obs_variant=obs_variant,
                      episode_steps=episode_steps, guided_leaders=guided_leaders,
                      guided_episodes=guided_episodes, action=action,
                      randomization=randomization, history=history)


def spaces_for(core: ModuleCore):
    obs = gym.spaces.Box(-np.inf, np.inf, shape=(core.obs_size,), dtype=np.float32)
    lo, hi = core.action_spec.bounds()
    act = gym.spaces.Box(lo, hi, shape=(core.k,), dtype=np.float32)
    return obs, act


class ModuleEnv(gym.Env):
    """Module M_k behind a recorded leader; registered as ``mixedplatoon/Module-v0``.

    kwargs: k (1..5), energy_weight (F: 2.5 for M_k, 0 for M_k^0), reward_variant ('paper',
    'v2'), obs_variant ('paper', 'v2'), episode_steps (218; None = whole leader), leaders
    (LeaderProfiles / LeaderPool / FieldPlatoon list; None = the training split),
    stability_check ('window' | 'trailing'), guided_leaders + guided_episodes (guided start),
    action_variant ('direct' | 'residual-ctgff', env.action; default gains), randomization
    (env.randomization: None = off, a DomainRandomization or a name such as 'robustness').
    """

    metadata = {"render_modes": []}

    def __init__(self, k: int = 1, energy_weight: float = ENERGY_WEIGHT_F, leaders=None,
                 reward_variant: str = "paper", obs_variant: str = "paper",
                 episode_steps: int | None = PAPER_EPISODE_STEPS,
                 stability_check: str = "window", guided_leaders=None, guided_episodes: int = 0,
                 render_mode=None, action_variant: str = "direct", randomization=None):
        self.core = make_core(k, 1, leaders, energy_weight, reward_variant, obs_variant,
                              episode_steps, stability_check, guided_leaders, guided_episodes,
                              action=ActionSpec(variant=action_variant),
                              randomization=randomization)
        self.observation_space, self.action_space = spaces_for(self.core)
        self.k = self.core.k
        self.render_mode = render_mode
        self._seeded = False

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is None and not self._seeded:
            seed = int(self.np_random.integers(0, 2**62))
        if seed is not None:
            self._seeded = True
            obs = self.core.reset(seeds=[seed])
        else:
            obs = self.core.reset()
        return obs[0], self._info()

    def _info(self):
        c = self.core
        return {"leader": c.pool.ids[c.leader[0]] if c.pool.ids else int(c.leader[0]),
                "offset": int(c.offset[0]), "episode": int(c.episode[0])}

    def step(self, action):
        obs, reward, term, trunc, info = self.core.step(np.asarray(action, dtype=float)[None])
        out = {"accel": info["accel"][0], "collision": bool(info["collision"][0]),
               "reward_per_cav": info["reward_per_cav"][0]}
        if term[0] or trunc[0]:
            out["episode"] = {"r": float(info["episode_return"][0]),
                              "l": int(info["episode_length"][0])}
        return obs[0], float(reward[0]), bool(term[0]), bool(trunc[0]), out
