"""`mixedplatoon train`: PPO training of control module M_k (paper Sec. 3.2-3.3)."""

from __future__ import annotations

from pathlib import Path
from typing import cast

import click

from mixedplatoon import api
from mixedplatoon.commands.errors import Command
from mixedplatoon.commands.options import (
    MODULE_RANGE,
    SEED,
    SEED_RANGE,
    bounded_int,
    finite,
    out_option,
    ray_address_option,
)


@click.command(name="train", cls=Command)
@click.option("--module", "-k", "k", type=click.IntRange(1, 5), default=None,
              help="Module size k: M_k drives k CAVs behind one leader.")
@click.option("--modules", "modules", type=MODULE_RANGE, default=None,
              help="Several module sizes, e.g. 1-5 or 1,3: one training each (scale-out).")
@click.option("--train-seeds", "--seeds", "seeds", type=SEED_RANGE, default=None,
              help="Several training seeds, e.g. 0-9: one training each (scale-out).")
@click.option("--workers", type=bounded_int("workers"), default=1, show_default=True,
              help="Scale-out: local processes running trainings at once.")
@ray_address_option("Scale-out: run the trainings as Ray tasks on this cluster ('auto', "
                    "'ray://host:port', or 'local' to start one here); needs the `ray` extra.")
@click.option("--energy-weight", "-F", type=finite(0.0, 1000.0), default=2.5, show_default=True,
              help="F in the reward, a finite weight >= 0: 2.5 for models M_k, 0 for M_k^0.")
@click.option("--preset", default="default",
              show_default=True,
              help="'paper' = the paper's reward, state and action with the listed deviations "
                   "that learn; 'paper-table1' = Table 1 exactly; 'default' = project's own; "
                   "'scratch', 'anticipation', 'default-dr' (docs/training.md).")
@out_option("Run directory (checkpoints, episodes.csv, module.safetensors, plot).")
@click.option("--timesteps", type=bounded_int("timesteps"), default=None,
              help="Environment steps (default: the preset's budget).")
@click.option("--train-seed", "--seed", "seed", type=SEED, default=0, show_default=True,
              help="Seed of the training run (policy initialisation, PPO sampling, leader "
                   "draws); --train-seeds gives several.")
@click.option("--resume", is_flag=True, help="Continue the run in --out from its checkpoint.")
@click.option("--n-envs", type=bounded_int("n_envs"), default=None,
              help="Parallel workers = sub-environments of the batched env (preset's default).")
@click.option("--guided/--no-guided", default=None,
              help="Guided start (first 80 episodes behind an under-trained M_1), k >= 2.")
@click.option("--guide-policy", type=click.Path(dir_okay=False), default=None,
              help="Exported M_1 (module.safetensors) for the guided start.")
@click.option("--leaders", "leader_src", type=click.Choice(["train", "synthetic"]),
              default="train", show_default=True,
              help="Training split of the shipped data, or synthetic profiles (smoke tests).")
@click.option("--checkpoint-every", type=click.IntRange(1, 10**6), default=None,
              help="Checkpoint every N PPO updates (default: about every 40k steps).")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar / lines [default: on, unless `mixedplatoon --quiet`].")
def command(k: int | None, modules: list[int] | None, seeds: list[int] | None, workers: int,
            ray_address: str | None, energy_weight: float, preset: str, out_dir: Path,
            timesteps: int | None, seed: int, resume: bool, n_envs: int | None,
            guided: bool | None, guide_policy: str | None, leader_src: str,
            checkpoint_every: int | None, progress: bool | None) -> None:
    """Train M_k with distributed PPO (SB3 over the batched module environment).

    One training with --module K; a grid of trainings with --modules 1-5 and/or --train-seeds 0-9
    (process pool with --workers, or Ray tasks with --ray-address), resumable: rerunning the
    same command skips finished trainings and continues unfinished ones from their checkpoints.
    """
    from mixedplatoon.progress import is_quiet

    if k is not None and modules is not None:
        raise click.UsageError(f"--module {k} and --modules {','.join(map(str, modules))} "
                               "both name module sizes: give one of them")
    if progress is None:
        progress = not is_quiet()
    leaders = cast(api.TrainingLeaders, leader_src)
    if modules is not None or seeds is not None:
        ks = modules if modules is not None else [k] if k else []
        runs = api.train_grid(ks, seeds if seeds is not None else [seed], out_dir,
                              energy_weight=energy_weight, preset=preset, timesteps=timesteps,
                              n_envs=n_envs, leaders=leaders, workers=workers,
                              ray_address=ray_address, progress=progress)
        for r in runs:
            click.echo(f"M_{r.k} seed {r.seed}: {r.timesteps} steps, "
                       f"{_reward_text(r.final_reward)}, {r.wall_time_s:.1f} s -> "
                       f"{r.module_path}")
        return
    if k is None:
        raise click.UsageError("give --module K (one training) or --modules/--train-seeds (a grid)")
    res = api.train(k, out_dir, energy_weight=energy_weight, preset=preset, timesteps=timesteps,
                    seed=seed, resume=resume, n_envs=n_envs, guided=guided,
                    guide_policy=guide_policy, leaders=leaders,
                    checkpoint_every=checkpoint_every, progress=progress)
    click.echo(
        f"M_{k} (F={energy_weight:g}, preset {res.preset}, seed {seed}): {res.timesteps} steps, "
        f"{res.episodes} episodes, {_reward_text(res.final_reward)}, "
        f"{res.wall_time_s:.1f} s; module -> {res.module_path}"
    )


def _reward_text(final_reward: float | None) -> str:
    if final_reward is None:
        return "no finished episode (no final reward)"
    return f"final mean episode reward {final_reward:.3f}"
