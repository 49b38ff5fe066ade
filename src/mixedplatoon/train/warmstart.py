"""Behaviour-cloning warm start of a PPO policy from a classical law (issue 11 item 3).

The teacher is the ctg-ff / CACC law of env.action (``a = k_s dd + k_v dv + k_a a_pred`` on the
modules' spacing policy), bounded to [a_min, a_max]. States are collected in the TRAINING
environment itself (env.core.ModuleCore, the preset's leaders and episodes) with the teacher
driving plus Gaussian exploration noise (so the student also sees the states its own errors
lead to, DART-style); the policy's mean action is then fitted to the teacher's by least squares
(Adam, minibatches). Only the actor is fitted; the critic is left to PPO (the preset's
``policy_warmup_updates`` train it first with the actor frozen). After training the module
contains no teacher: the run-time command is the policy's output, only capped by the safety
bound when the action variant says so.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from mixedplatoon.module.ops import ctgff_prior
from mixedplatoon.module.spec import ActionSpec
from mixedplatoon.units import ACCEL_MAX_MPS2, ACCEL_MIN_MPS2

if TYPE_CHECKING:
    from mixedplatoon.env.core import ModuleCore


class WarmStartError(ValueError):
    """Warm-start settings that cannot be used."""


def teacher_accel(core: ModuleCore, gains: Sequence[float]) -> np.ndarray:
    """The teacher's bounded command (B, k) for the core's current (seen) state."""
    ks, kv, ka = gains
    x, v, a = core.seen_state()
    _, dv, dd = core.relative_state(x, v)
    spec = ActionSpec("residual-ctgff", ks, kv, ka)
    return np.clip(ctgff_prior(dd, dv, a[:, :-1], spec), ACCEL_MIN_MPS2, ACCEL_MAX_MPS2)


def collect(core: ModuleCore, gains: Sequence[float], steps: int, noise_std: float, seed: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """(observations, teacher actions) of ``steps`` transitions of every sub-environment."""
    if steps < 1:
        raise WarmStartError(f"behaviour cloning needs >= 1 step per environment, got {steps}")
    rng = np.random.default_rng(seed)
    core.reset(seeds=np.arange(core.num_envs) + 10_000 * (seed + 1))
    obs, act = [], []
    for _ in range(steps):
        o = core.observe()
        target = teacher_accel(core, gains)
        obs.append(o.copy())
        act.append(target)
        noisy = np.clip(target + rng.normal(0.0, noise_std, target.shape), ACCEL_MIN_MPS2,
                        ACCEL_MAX_MPS2)
        core.step(noisy)
        if core.finished.any():
            core.reset(mask=core.finished)
    return np.concatenate(obs).astype(np.float32), np.concatenate(act).astype(np.float32)


def clone_into(model: Any, obs: np.ndarray, target: np.ndarray, epochs: int, batch_size: int,
               lr: float, seed: int,
               obs_normalizer: Callable[[np.ndarray], Any] | None = None) -> float:
    """Fit the SB3 policy's mean action to ``target``; return the final RMS error (m/s^2).
    ``obs_normalizer``: VecNormalize.normalize_obs (an array for the array observations here)."""
    import torch

    pol = model.policy
    gen = torch.Generator().manual_seed(seed)
    x = obs if obs_normalizer is None else obs_normalizer(obs)
    xt = torch.as_tensor(x, dtype=torch.float32)
    yt = torch.as_tensor(target, dtype=torch.float32)
    params = [*pol.features_extractor.parameters(), *pol.mlp_extractor.policy_net.parameters(),
              *pol.action_net.parameters()]
    opt = torch.optim.Adam(params, lr=lr)
    n = xt.shape[0]

    def mean_action(batch):
        feats = pol.extract_features(batch, pol.pi_features_extractor)
        return pol.action_net(pol.mlp_extractor.forward_actor(feats))

    for _ in range(int(epochs)):
        perm = torch.randperm(n, generator=gen)
        for i in range(0, n, batch_size):
            idx = perm[i:i + batch_size]
            loss = torch.mean((mean_action(xt[idx]) - yt[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        return float(torch.sqrt(torch.mean((mean_action(xt) - yt) ** 2)))


def warm_start(model: Any, venv: Any, k: int, settings: dict, seed: int) -> dict:
    """Behaviour-clone the model's actor from the teacher in ``settings`` (preset.extra['bc']).

    settings: gains {k: (k_s, k_v, k_a)} or one triple, steps per environment, noise_std
    (m/s^2), epochs, batch_size, lr. Returns what was done (for the card).
    """
    from stable_baselines3.common.vec_env import VecNormalize

    g = settings["gains"]
    gains = tuple(g[int(k)] if isinstance(g, dict) else g)
    inner: Any = venv.venv if isinstance(venv, VecNormalize) else venv
    core = inner.core
    saved = core.get_state()
    obs, target = collect(core, gains, int(settings.get("steps", 300)),
                          float(settings.get("noise_std", 0.3)), seed)
    core.set_state(saved)  # PPO starts from the state it would have had without the warm start
    norm = None
    if isinstance(venv, VecNormalize) and venv.norm_obs:
        venv.obs_rms.update(obs)
        norm = venv.normalize_obs
    rms = clone_into(model, obs, target, int(settings.get("epochs", 20)),
                     int(settings.get("batch_size", 1024)), float(settings.get("lr", 1e-3)),
                     seed, norm)
    return {"teacher": "ctg-ff", "teacher_gains": list(gains), "samples": int(obs.shape[0]),
            "noise_std": float(settings.get("noise_std", 0.3)), "fit_rms_mps2": round(rms, 5)}
