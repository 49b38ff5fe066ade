"""Training presets of control modules M_k (dataclasses).

``paper``: the paper exactly (Table 1, Sec. 3.3): reward and observation as written, lr 1e-5
for actor and critic, minibatch 512, clip 0.2, gamma 0.99, GAE lambda 0.95 (SPEC 3), 4
parallel workers (= 4 sub-environments of the batched VecEnv, stepped by one process with the
latest global policy; one global learner, SB3 PPO), 400 episodes of 218 steps for M_1 and
230 for M_2..M_5, guided start for k >= 2 (first 80 episodes behind an under-trained M_1).

``default``: the project's own. Reward variant ``v2`` (excess fuel, SPEC 6) and observation
variant ``v2`` (+ module leader's acceleration + previous action), 64 sub-environments, lr 3e-4,
bigger batches, reward normalisation, smaller initial action noise. A starting point taken from
the SPEC 6 probe, not a tuned optimum (see docs/training.md).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

PAPER_EPISODES = {1: 400, 2: 230, 3: 230, 4: 230, 5: 230}


class PresetError(ValueError):
    """An unknown preset or an invalid override."""


@dataclass(frozen=True)
class TrainPreset:
    name: str
    reward_variant: str = "paper"
    obs_variant: str = "paper"
    stability_check: str = "window"
    reward_exponent_scale: float = 1.0  # RewardConfig.exponent_scale (1 = the paper's reward)
    n_envs: int = 4  # the paper's parallel workers = sub-environments of the batched VecEnv
    episode_steps: int = 218
    episodes: dict[int, int] | None = None  # per module size; budget = episodes * episode_steps
    timesteps: int | None = None  # budget when episodes is None
    learning_rate: float = 1e-5
    n_steps: int = 512  # per sub-environment per rollout
    batch_size: int = 512  # minibatch T
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    log_std_init: float = 0.0
    norm_reward: bool = False
    norm_obs: bool = False
    guided_start: bool = False  # only applies to k >= 2
    guided_episodes: int = 80
    guide_timesteps: int = 20_000  # budget of the under-trained M_1 when none is given
    notes: str = ""
    extra: dict = field(default_factory=dict)

    def budget(self, k: int) -> int:
        """Total environment steps of a run for module size k."""
        if self.episodes is not None:
            return int(self.episodes[k]) * self.episode_steps
        if self.timesteps is None:
            raise PresetError(f"preset {self.name}: give episodes or timesteps")
        return int(self.timesteps)

    def override(self, **changes) -> TrainPreset:
        changes = {k: v for k, v in changes.items() if v is not None}
        names = {f.name for f in dataclasses.fields(self)}
        bad = sorted(set(changes) - names)
        if bad:
            raise PresetError(f"unknown preset fields {bad}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["net_arch"] = list(self.net_arch)
        if self.episodes is not None:
            d["episodes"] = {str(k): v for k, v in self.episodes.items()}
        return d


PAPER = TrainPreset(
    name="paper",
    episodes=PAPER_EPISODES,
    guided_start=True,
    notes="Shi et al. Table 1 + Sec. 3.3; GAE lambda 0.95 (SPEC 3); network size not given "
    "by the paper: 64x64 tanh",
)

DEFAULT = TrainPreset(
    name="default",
    reward_variant="v2",
    obs_variant="v2",
    n_envs=64,
    episode_steps=300,
    timesteps=3_000_000,
    learning_rate=3e-4,
    n_steps=64,  # 64 x 64 = 4096 transitions per rollout
    batch_size=1024,
    n_epochs=5,
    log_std_init=-1.0,
    norm_reward=True,
    guided_start=False,
    notes="project default: SPEC 6 variant V2 (excess-fuel reward, leader accel + previous "
    "action in the observation)",
)

PRESETS = {"paper": PAPER, "default": DEFAULT}


def get_preset(name: str) -> TrainPreset:
    try:
        return PRESETS[name]
    except KeyError:
        raise PresetError(f"unknown preset {name!r}: use one of {', '.join(PRESETS)}") from None
