"""What a training run records while it learns: one CSV row per finished episode, the progress
bar, and the SB3 callback that checkpoints, stops and freezes the actor during warm-up."""

from __future__ import annotations

import csv
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from mixedplatoon.progress import progress as progress_bar

CSV_FIELDS = ("episode", "timesteps", "env", "reward", "length", "collision", "wall_s")


class TrainingInterrupted(RuntimeError):
    """Raised by the test hook ``stop_after_updates`` right after a checkpoint is written."""


class EpisodeLog:
    """episodes.csv (truncated to the checkpoint's rows on resume) + a progress bar (or log
    lines) with the mean episode reward. ``wall_s`` counts from the run's first start
    (``wall_offset_s`` is the time spent before this process)."""

    def __init__(self, out_dir: Path, budget: int, start_steps: int, csv_rows: int,
                 progress: bool, wall_offset_s: float = 0.0):
        self.path = Path(out_dir) / "episodes.csv"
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
        self.bar = progress_bar(total=budget, desc="train", unit="step",
                                quiet=None if progress else True)
        self.bar.skip(start_steps, "done before the resume")
        self.t0 = time.perf_counter() - wall_offset_s

    def wall_s(self) -> float:
        return time.perf_counter() - self.t0

    def episode(self, timesteps: int, env: int, reward: float, length: int,
                collision: bool) -> None:
        self.episodes += 1
        self.writer.writerow({"episode": self.episodes, "timesteps": timesteps, "env": env,
                              "reward": f"{reward:.6g}", "length": length,
                              "collision": int(collision), "wall_s": f"{self.wall_s():.3f}"})
        self.recent = (self.recent + [reward])[-100:]

    def flush(self) -> None:
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.flush()
        self.fh.close()
        self.bar.close()


def make_callback(run: dict) -> Any:  # an SB3 BaseCallback (SB3 is imported lazily)
    """The SB3 callback of a run; ``run`` holds iteration counters, the log and hooks."""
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
            run["heartbeat"]()
            if run["warmup"]:  # critic warm-up: the actor is frozen for the first updates
                pol: Any = self.model.policy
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
            if log.recent and log.bar.done % (self.training_env.num_envs * 16) == 0:
                log.bar.set_postfix(f"ep_rew={np.mean(log.recent):.2f}, eps={log.episodes}")
            return True

    return Callback()
