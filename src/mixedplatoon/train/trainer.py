"""Distributed PPO for control module M_k (paper Sec. 3.2, Table 1) on Stable-Baselines3.

DPPO mapping: the paper's parallel workers are the B sub-environments of the batched VecEnv
(env.vector.ModuleVecEnv), all stepped with the latest global policy; SB3 PPO is the global
learner (clipped objective eq. 20, GAE eq. 21, value loss eq. 23). One process, one core.

Run directory layout (``out``):
  config.json           module, energy weight, preset, seed, budget (checked on --resume)
  episodes.csv          one row per finished episode: episode, timesteps, env, reward, length,
                        collision, wall_s
  sb3/progress.csv      SB3's own training log (TensorBoard too when installed)
  checkpoints/LATEST    name of the newest complete checkpoint (replaced atomically)
  checkpoints/step-N/   model.zip (SB3: policy + optimiser), state.npz (env core, VecNormalize,
                        last observation, RNG states), meta.json
  module.safetensors, module.json   the exported deterministic policy (train.export)
  training_curve.png    Fig. 9 style curve (eq. 25 moving average)
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import random
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mixedplatoon.runner import atomic_write_text
from mixedplatoon.train.presets import TrainPreset, get_preset

CSV_FIELDS = ("episode", "timesteps", "env", "reward", "length", "collision", "wall_s")


class TrainingInterrupted(RuntimeError):
    """Raised by the test hook ``stop_after_updates`` right after a checkpoint is written."""


class ResumeError(ValueError):
    """--resume on a directory without a checkpoint, or with different settings."""


@dataclass
class TrainResult:
    out_dir: Path
    k: int
    energy_weight: float
    preset: str
    seed: int
    timesteps: int
    episodes: int
    final_reward: float  # mean episode reward over the last 20 episodes
    wall_time_s: float
    module_path: Path | None


def _torch():
    import torch

    torch.set_num_threads(1)
    return torch


def build_venv(k: int, energy_weight: float, preset: TrainPreset, leaders,
               guided_leaders=None, guided_episodes_per_env: int = 0):
    """The batched SB3 VecEnv for a preset (VecNormalize on top when the preset asks)."""
    from stable_baselines3.common.vec_env import VecNormalize

    from mixedplatoon.env.module_env import make_core
    from mixedplatoon.env.vector import ModuleVecEnv

    core = make_core(k, preset.n_envs, leaders, energy_weight, preset.reward_variant,
                     preset.obs_variant, preset.episode_steps, preset.stability_check,
                     guided_leaders, guided_episodes_per_env,
                     exponent_scale=preset.reward_exponent_scale, action=preset.action_spec(k),
                     randomization=preset.randomization)
    venv = ModuleVecEnv(core=core)
    if preset.norm_obs or preset.norm_reward:
        venv = VecNormalize(venv, norm_obs=preset.norm_obs, norm_reward=preset.norm_reward,
                            gamma=preset.gamma)
    return venv


def make_model(venv, preset: TrainPreset, seed: int):
    torch = _torch()
    from stable_baselines3 import PPO

    act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[preset.activation]
    arch = list(preset.net_arch)
    return PPO(
        "MlpPolicy", venv, learning_rate=preset.learning_rate, n_steps=preset.n_steps,
        batch_size=preset.batch_size, n_epochs=preset.n_epochs, gamma=preset.gamma,
        gae_lambda=preset.gae_lambda, clip_range=preset.clip_range, ent_coef=preset.ent_coef,
        vf_coef=preset.vf_coef, max_grad_norm=preset.max_grad_norm, seed=seed, device="cpu",
        target_kl=preset.target_kl,
        policy_kwargs={"net_arch": {"pi": arch, "vf": arch}, "activation_fn": act,
                       "log_std_init": preset.log_std_init},
        verbose=0,
    )


def _vecnorm(venv):
    from stable_baselines3.common.vec_env import VecNormalize

    return venv if isinstance(venv, VecNormalize) else None


def _core(venv):
    return (venv.venv if _vecnorm(venv) is not None else venv).core


def _atomic_text(path: Path, text: str) -> None:
    atomic_write_text(path, text)


def save_checkpoint(out_dir: Path, model, venv, meta: dict, keep: int = 2) -> Path:
    """Write a complete checkpoint to a temp dir, rename it, then switch LATEST atomically."""
    torch = _torch()
    root = out_dir / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=".tmp-"))
    model.save(tmp / "model.zip")
    arrays = {f"core.{k}": v for k, v in _core(venv).get_state().items()}
    vn = _vecnorm(venv)
    if vn is not None:
        if vn.norm_obs:
            arrays.update({"vn.obs_mean": vn.obs_rms.mean, "vn.obs_var": vn.obs_rms.var,
                           "vn.obs_count": np.array(vn.obs_rms.count)})
        arrays.update({"vn.ret_mean": vn.ret_rms.mean, "vn.ret_var": vn.ret_rms.var,
                       "vn.ret_count": np.array(vn.ret_rms.count), "vn.returns": vn.returns})
    arrays["last_obs"] = np.asarray(model._last_obs)
    arrays["last_episode_starts"] = np.asarray(model._last_episode_starts)
    arrays["torch_rng"] = torch.get_rng_state().numpy()
    np_state = np.random.get_state()  # noqa: NPY002  (SB3 shuffles minibatches with it)
    arrays["np_rng_keys"] = np_state[1]
    meta = dict(meta)
    meta.update({"num_timesteps": int(model.num_timesteps),
                 "np_rng": [np_state[0], int(np_state[2]), int(np_state[3]), float(np_state[4])],
                 "py_rng": json.loads(json.dumps(random.getstate()))})
    np.savez(tmp / "state.npz", **arrays)
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
    name = f"step-{model.num_timesteps:012d}"
    final = root / name
    if final.exists():
        shutil.rmtree(final)
    os.rename(tmp, final)
    _atomic_text(root / "LATEST", name + "\n")
    old = sorted(p for p in root.glob("step-*") if p.name != name)
    for p in old[: max(0, len(old) - (keep - 1))]:
        shutil.rmtree(p, ignore_errors=True)
    return final


def latest_checkpoint(out_dir: Path) -> Path | None:
    pointer = Path(out_dir) / "checkpoints" / "LATEST"
    if not pointer.exists():
        return None
    path = pointer.parent / pointer.read_text().strip()
    return path if (path / "meta.json").exists() else None


def _restore(path: Path, venv, preset: TrainPreset, seed: int):
    torch = _torch()
    from stable_baselines3 import PPO

    model = PPO.load(path / "model.zip", env=venv, device="cpu")
    state = np.load(path / "state.npz")
    meta = json.loads((path / "meta.json").read_text())
    _core(venv).set_state({k[5:]: state[k] for k in state.files if k.startswith("core.")})
    vn = _vecnorm(venv)
    if vn is not None:
        if vn.norm_obs:
            vn.obs_rms.mean, vn.obs_rms.var = state["vn.obs_mean"], state["vn.obs_var"]
            vn.obs_rms.count = float(state["vn.obs_count"])
        vn.ret_rms.mean, vn.ret_rms.var = state["vn.ret_mean"], state["vn.ret_var"]
        vn.ret_rms.count = float(state["vn.ret_count"])
        vn.returns = state["vn.returns"].copy()
    model._last_obs = state["last_obs"].copy()
    model._last_episode_starts = state["last_episode_starts"].copy()
    torch.set_rng_state(torch.from_numpy(state["torch_rng"].copy()))
    name, pos, has_gauss, cached = meta["np_rng"]
    np.random.set_state((name, state["np_rng_keys"], pos, has_gauss, cached))  # noqa: NPY002
    py = meta["py_rng"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    return model, meta


class _Logger:
    """Episode CSV + tqdm progress with the mean episode reward."""

    def __init__(self, out_dir: Path, budget: int, start_steps: int, csv_rows: int,
                 progress: bool):
        from tqdm.auto import tqdm

        self.path = out_dir / "episodes.csv"
        rows = []
        if csv_rows and self.path.exists():
            with open(self.path, newline="") as fh:
                rows = list(csv.DictReader(fh))[:csv_rows]
        with open(self.path, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
            w.writeheader()
            w.writerows(rows)
        self.fh = open(self.path, "a", newline="")  # noqa: SIM115
        self.writer = csv.DictWriter(self.fh, fieldnames=CSV_FIELDS)
        self.episodes = len(rows)
        self.recent = [float(r["reward"]) for r in rows[-100:]]
        self.bar = tqdm(total=budget, initial=start_steps, disable=not progress, unit="step",
                        dynamic_ncols=True, desc="train")
        self.t0 = time.perf_counter()

    def episode(self, timesteps, env, reward, length, collision):
        self.episodes += 1
        self.writer.writerow({"episode": self.episodes, "timesteps": timesteps, "env": env,
                              "reward": f"{reward:.6g}", "length": length,
                              "collision": int(collision),
                              "wall_s": f"{time.perf_counter() - self.t0:.3f}"})
        self.recent = (self.recent + [reward])[-100:]

    def flush(self):
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self):
        self.flush()
        self.fh.close()
        self.bar.close()


def _callback(run):
    from stable_baselines3.common.callbacks import BaseCallback

    class Callback(BaseCallback):
        def _on_rollout_start(self) -> None:
            it = run["iteration"]
            due = it > run["start_iteration"] and it % run["checkpoint_every"] == 0
            stop = run["stop_after"] is not None and it == run["stop_after"]
            if due or stop:
                run["save"](it)
            if stop:
                raise TrainingInterrupted(f"stopped after {it} updates (test hook)")
            if run["warmup"]:  # critic warm-up: the actor is frozen for the first updates
                pol = self.model.policy
                frozen = it < run["warmup"]
                for prm in (*pol.mlp_extractor.policy_net.parameters(),
                            *pol.action_net.parameters(), pol.log_std):
                    prm.requires_grad_(not frozen)
            run["iteration"] = it + 1

        def _on_step(self) -> bool:
            log = run["log"]
            for i, info in enumerate(self.locals["infos"]):
                ep = info.get("episode")
                if ep is not None:
                    log.episode(self.num_timesteps, i, ep["r"], ep["l"], info.get("collision"))
            log.bar.update(self.training_env.num_envs)
            if run["max_episodes"] is not None and log.episodes >= run["max_episodes"]:
                return False  # the preset counts episodes (paper: 400 for M_1, 230 others)
            if log.recent and log.bar.n % (self.training_env.num_envs * 16) == 0:
                log.bar.set_postfix(ep_rew=f"{np.mean(log.recent):.2f}", eps=log.episodes,
                                    refresh=False)
            return True

    return Callback()


def train_module(k: int, out_dir, preset: str | TrainPreset = "default",
                 energy_weight: float = 2.5, leaders=None, timesteps: int | None = None,
                 seed: int = 0, resume: bool = False, progress: bool = True,
                 guide_policy=None, checkpoint_every: int | None = None,
                 stop_after_updates: int | None = None, export: bool = True,
                 plot: bool = True) -> TrainResult:
    """Train M_k (F = energy_weight) with a preset; write checkpoints, logs, the module, Fig. 9.

    leaders: LeaderProfiles / LeaderPool / FieldPlatoon list; None = the training split. With
    ``resume`` the run continues from the newest checkpoint in ``out_dir`` and reaches the same
    final state as an uninterrupted run with the same seed.
    """
    _torch()
    from stable_baselines3.common.logger import configure

    from mixedplatoon.env.leaders import LeaderPool, training_pool

    p = get_preset(preset) if isinstance(preset, str) else preset
    if not 1 <= int(k) <= 5:
        raise ValueError(f"module size k must be in 1..5, got {k}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    max_episodes = None
    if timesteps is not None:
        budget = int(timesteps)
    elif p.episodes is not None:  # stop at the episode count; steps bound it from above
        max_episodes = int(p.episodes[k])
        budget = (max_episodes + p.n_envs) * p.episode_steps
    else:
        budget = p.budget(k)
    config = {"k": int(k), "energy_weight": float(energy_weight), "preset": p.to_dict(),
              "seed": int(seed), "timesteps": budget, "max_episodes": max_episodes}
    cfg_path = out / "config.json"
    if resume:
        ckpt = latest_checkpoint(out)
        if ckpt is None:
            raise ResumeError(f"--resume: no complete checkpoint under {out / 'checkpoints'}")
        saved = json.loads(cfg_path.read_text())
        if saved != config:
            diff = sorted(key for key in config if saved.get(key) != config[key])
            raise ResumeError(f"--resume: settings differ from {cfg_path} in {diff}")
    else:
        if latest_checkpoint(out) is not None:
            raise ResumeError(f"{out} already holds a run: pass --resume or another --out")
        cfg_path.write_text(json.dumps(config, indent=1))
        ckpt = None
    pool = training_pool(p.episode_steps * 0.1) if leaders is None else LeaderPool.coerce(leaders)

    guided, guided_per_env = None, 0
    if p.guided_start and k >= 2:
        guided = _guided_leaders(pool, p, energy_weight, seed, out, guide_policy, progress)
        guided_per_env = math.ceil(p.guided_episodes / p.n_envs)

    venv = build_venv(k, energy_weight, p, pool, guided, guided_per_env)
    every = checkpoint_every or max(1, 40_000 // (p.n_steps * p.n_envs))
    if ckpt is None:
        model = make_model(venv, p, seed)
        meta0 = {"iteration": 0, "csv_rows": 0, "wall_s": 0.0}
    else:
        model, meta0 = _restore(ckpt, venv, p, seed)
    fmt = ["csv"]
    try:
        import tensorboard  # noqa: F401

        fmt.append("tensorboard")
    except ImportError:
        pass
    model.set_logger(configure(str(out / "sb3"), fmt))
    rollout = p.n_steps * p.n_envs  # SB3 runs whole rollouts: the bar's true total
    log = _Logger(out, -(-budget // rollout) * rollout, model.num_timesteps, meta0["csv_rows"],
                  progress)
    t_start = time.perf_counter()
    run = {"iteration": meta0["iteration"], "start_iteration": meta0["iteration"],
           "checkpoint_every": every, "stop_after": stop_after_updates, "log": log,
           "max_episodes": max_episodes, "warmup": int(p.policy_warmup_updates)}

    def save(iteration):
        log.flush()
        save_checkpoint(out, model, venv, {
            "iteration": iteration, "csv_rows": log.episodes,
            "wall_s": meta0["wall_s"] + time.perf_counter() - t_start})

    run["save"] = save
    try:
        remaining = budget - model.num_timesteps
        if max_episodes is not None and log.episodes >= max_episodes:
            remaining = 0
        if remaining > 0:
            model.learn(remaining, callback=_callback(run),
                        reset_num_timesteps=ckpt is None, progress_bar=False)
        save(run["iteration"])
    finally:
        log.close()
    wall = meta0["wall_s"] + time.perf_counter() - t_start
    rewards = np.loadtxt(log.path, delimiter=",", skiprows=1, usecols=3, ndmin=1)
    final = float(np.mean(rewards[-20:])) if rewards.size else float("nan")
    module_path = None
    if export:
        from mixedplatoon.train.export import save_module

        card = {"module_k": int(k), "energy_weight": float(energy_weight), "preset": p.name,
                "seed": int(seed), "reward_variant": p.reward_variant,
                "obs_variant": p.obs_variant, "timesteps": int(model.num_timesteps),
                "episodes": int(rewards.size), "wall_time_s": round(wall, 2),
                "final_reward": final, "episode_steps": p.episode_steps,
                "model_name": f"M_{k}" + ("^0" if energy_weight == 0 else ""),
                "guided_start": guided is not None, "n_envs": p.n_envs,
                "reward_config": dataclasses.asdict(_core(venv).reward_cfg),
                "training_leaders": int(pool.size), **_core(venv).spec.to_card()}
        module_path = save_module(model, out / "module", card, _vecnorm(venv))[0]
    if plot and rewards.size:
        from mixedplatoon.train.plot import plot_training_curves

        plot_training_curves({f"M_{k} ({p.name}, F={energy_weight:g})": log.path},
                             out / "training_curve.png", title="Training curve (Fig. 9)")
    return TrainResult(out, int(k), float(energy_weight), p.name, int(seed),
                       int(model.num_timesteps), int(rewards.size), final, wall, module_path)


def _guided_leaders(pool, p: TrainPreset, energy_weight, seed, out: Path, guide_policy,
                    progress):
    """Trajectories of an under-trained M_1 (given, or trained here for guide_timesteps)."""
    from mixedplatoon.train.export import load_policy
    from mixedplatoon.train.guided import guided_profiles

    if guide_policy is None:
        guide_dir = out / "guide_m1"
        module = guide_dir / "module.safetensors"
        if not module.exists():
            g = p.override(guided_start=False)
            train_module(1, guide_dir, g, energy_weight, pool, timesteps=p.guide_timesteps,
                         seed=seed, progress=progress, plot=False)
        guide_policy = module
    return guided_profiles(load_policy(guide_policy), pool, seed=seed, stochastic=True)
