"""`mixedplatoon train`: PPO training of control module M_k (paper Sec. 3.2-3.3)."""

from __future__ import annotations

import click


@click.command(name="train")
@click.option("--module", "-k", "k", type=click.IntRange(1, 5), required=True,
              help="Module size k: M_k drives k CAVs behind one leader.")
@click.option("--energy-weight", "-F", type=float, default=2.5, show_default=True,
              help="F in the reward: 2.5 for models M_k, 0 for M_k^0.")
@click.option("--preset", type=click.Choice(["default", "paper"]), default="default",
              show_default=True, help="'paper' = Table 1 exactly; 'default' = project's own.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Run directory (checkpoints, episodes.csv, module.safetensors, plot).")
@click.option("--timesteps", type=click.IntRange(1), default=None,
              help="Environment steps (default: the preset's budget).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--resume", is_flag=True, help="Continue the run in --out from its checkpoint.")
@click.option("--n-envs", type=click.IntRange(1), default=None,
              help="Parallel workers = sub-environments of the batched env (preset's default).")
@click.option("--guided/--no-guided", default=None,
              help="Guided start (first 80 episodes behind an under-trained M_1), k >= 2.")
@click.option("--guide-policy", type=click.Path(dir_okay=False), default=None,
              help="Exported M_1 (module.safetensors) for the guided start.")
@click.option("--leaders", "leader_src", type=click.Choice(["train", "synthetic"]),
              default="train", show_default=True,
              help="Training split of the shipped data, or synthetic profiles (smoke tests).")
@click.option("--checkpoint-every", type=click.IntRange(1), default=None,
              help="Checkpoint every N PPO updates (default: about every 40k steps).")
@click.option("--progress/--no-progress", default=True, show_default=True)
def command(k, energy_weight, preset, out_dir, timesteps, seed, resume, n_envs, guided,
            guide_policy, leader_src, checkpoint_every, progress):
    """Train M_k with distributed PPO (SB3 over the batched module environment)."""
    from mixedplatoon.train.presets import get_preset
    from mixedplatoon.train.trainer import ResumeError, train_module

    p = get_preset(preset).override(n_envs=n_envs, guided_start=guided)
    leaders = None
    if leader_src == "synthetic":
        from mixedplatoon.env.leaders import synthetic_profiles

        leaders = synthetic_profiles(32, max(400, p.episode_steps + 1), seed=seed)
    try:
        res = train_module(k, out_dir, p, energy_weight, leaders=leaders, timesteps=timesteps,
                           seed=seed, resume=resume, progress=progress,
                           guide_policy=guide_policy, checkpoint_every=checkpoint_every)
    except ResumeError as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(
        f"M_{k} (F={energy_weight:g}, preset {p.name}, seed {seed}): {res.timesteps} steps, "
        f"{res.episodes} episodes, final mean episode reward {res.final_reward:.3f}, "
        f"{res.wall_time_s:.1f} s; module -> {res.module_path}"
    )
