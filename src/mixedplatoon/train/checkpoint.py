"""Training checkpoints that hold only tensors and JSON, so resuming one never runs code.

A checkpoint ``checkpoints/step-N/`` holds
  policy.safetensors     the SB3 policy's state_dict (actor, critic, log_std)
  optimizer.safetensors  Adam's per-parameter tensors, named ``state.<param>.<name>``
  state.safetensors      env core state, VecNormalize statistics, last observation, RNG keys
  meta.json              counters, RNG positions, the optimiser's param_groups, and the size
                         and SHA-256 of each file above (written last)
Schedules and hyper-parameters are not stored: the learner is rebuilt from the preset
(train.build.make_model) and the tensors are loaded into it. Nothing is unpickled; SB3's
``model.zip`` (whose ``data`` part is a pickle) is neither written nor read.

``checkpoints/LATEST`` names the newest checkpoint (replaced atomically). On resume a
checkpoint whose files do not match meta.json (truncated, tampered) is skipped with a note and
the newest intact one is used, also when LATEST names a checkpoint that does not exist.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import tempfile
from pathlib import Path
from typing import Any, cast

import numpy as np

from mixedplatoon.fileio import atomic_write_text
from mixedplatoon.train.build import core_of, torch_single_thread, vecnorm

CHECKPOINT_FORMAT = 2
TENSOR_FILES = ("policy.safetensors", "optimizer.safetensors", "state.safetensors")


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded: damaged, tampered, or written by an old version."""


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _env_arrays(model: Any, venv: Any) -> dict[str, np.ndarray]:
    torch = torch_single_thread()
    arrays = {f"core.{k}": v for k, v in core_of(venv).get_state().items()}
    vn = vecnorm(venv)
    if vn is not None:
        if vn.norm_obs:
            arrays.update({"vn.obs_mean": vn.obs_rms.mean, "vn.obs_var": vn.obs_rms.var,
                           "vn.obs_count": np.array(vn.obs_rms.count)})
        arrays.update({"vn.ret_mean": vn.ret_rms.mean, "vn.ret_var": vn.ret_rms.var,
                       "vn.ret_count": np.array(vn.ret_rms.count), "vn.returns": vn.returns})
    arrays["last_obs"] = np.asarray(model._last_obs)
    arrays["last_episode_starts"] = np.asarray(model._last_episode_starts)
    arrays["torch_rng"] = torch.get_rng_state().numpy()
    # SB3 shuffles with the legacy global generator: its state is part of the checkpoint
    arrays["np_rng_keys"] = cast(tuple[Any, ...], np.random.get_state())[1]  # noqa: NPY002
    return {k: np.ascontiguousarray(v) for k, v in arrays.items()}


def save_checkpoint(out_dir: Path, model: Any, venv: Any, meta: dict, keep: int = 2) -> Path:
    """Write a complete checkpoint to a temp dir, rename it, then switch LATEST atomically;
    keep the newest ``keep`` intact checkpoints."""
    from safetensors.numpy import save_file as save_np
    from safetensors.torch import save_file as save_torch

    root = Path(out_dir) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=".tmp-"))
    policy = {k: v.detach().contiguous() for k, v in model.policy.state_dict().items()}
    save_torch(policy, str(tmp / "policy.safetensors"))
    opt = model.policy.optimizer.state_dict()
    save_torch({f"state.{pid}.{name}": t.detach().contiguous()
                for pid, per in opt["state"].items() for name, t in per.items()},
               str(tmp / "optimizer.safetensors"))
    save_np(_env_arrays(model, venv), str(tmp / "state.safetensors"))
    np_state = cast(tuple[Any, ...], np.random.get_state())  # noqa: NPY002
    meta = dict(meta)
    meta.update({
        "format": CHECKPOINT_FORMAT, "num_timesteps": int(model.num_timesteps),
        "n_updates": int(model._n_updates),
        "np_rng": [np_state[0], int(np_state[2]), int(np_state[3]), float(np_state[4])],
        "py_rng": json.loads(json.dumps(random.getstate())),
        "optimizer_param_groups": json.loads(json.dumps(opt["param_groups"])),
        "ep_info_buffer": [{k: float(v) for k, v in e.items()}
                           for e in (model.ep_info_buffer or [])],
        "files": {n: {"bytes": (tmp / n).stat().st_size, "sha256": _digest(tmp / n)}
                  for n in TENSOR_FILES},
    })
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
    name = f"step-{model.num_timesteps:012d}"
    final = root / name
    if final.exists():
        shutil.rmtree(final)
    os.rename(tmp, final)
    atomic_write_text(root / "LATEST", name + "\n")
    older = [p for p in sorted(root.glob("step-*"), reverse=True) if p.name != name]
    intact = [p for p in older if checkpoint_problem(p) is None][: max(0, keep - 1)]
    for p in older:
        if p not in intact:
            shutil.rmtree(p, ignore_errors=True)
    return final


def checkpoint_problem(path: Path) -> str | None:
    """Why the checkpoint at ``path`` cannot be loaded, or None when it is intact."""
    path = Path(path)
    if not path.is_dir():
        return "does not exist"
    if (path / "model.zip").exists() and not (path / "policy.safetensors").exists():
        return ("written by an older version (SB3 model.zip, which holds pickles and is never "
                "loaded)")
    try:
        meta = json.loads((path / "meta.json").read_text())
    except FileNotFoundError:
        return "has no meta.json (incomplete)"
    except (ValueError, UnicodeDecodeError) as exc:
        return f"meta.json is not valid JSON ({exc})"
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        return f"meta.json is not a checkpoint of format {CHECKPOINT_FORMAT}"
    files = meta.get("files") or {}
    for name in TENSOR_FILES:
        f = path / name
        want = files.get(name) or {}
        if not f.is_file():
            return f"{name} is missing"
        if f.stat().st_size != want.get("bytes"):
            return f"{name} has {f.stat().st_size} bytes, meta.json says {want.get('bytes')}"
        if _digest(f) != want.get("sha256"):
            return f"{name} does not match its SHA-256 in meta.json"
    return None


def latest_checkpoint(out_dir: Path, notes: list[str] | None = None) -> Path | None:
    """The checkpoint to resume from: the one LATEST names if it is intact, else the newest
    intact ``step-*`` (each skipped one is explained in ``notes``); None when there is none."""
    root = Path(out_dir) / "checkpoints"
    pointer = root / "LATEST"
    if not pointer.exists():
        return None
    notes = [] if notes is None else notes
    named = pointer.read_text(errors="replace").strip()
    first = root / named if named and "/" not in named and named not in (".", "..") else None
    if first is None:
        notes.append(f"LATEST names {named[:80]!r}, which is not a checkpoint name")
    candidates = ([first] if first is not None else []) + [
        p for p in sorted(root.glob("step-*"), reverse=True) if p != first]
    for i, path in enumerate(candidates):
        problem = checkpoint_problem(path)
        if problem is None:
            if i or first is None:
                notes.append(f"resuming from {path.name}, the newest intact checkpoint")
            return path
        notes.append(f"checkpoint {root.name}/{path.name} skipped: {problem}"
                     if path != first or path.exists()
                     else f"LATEST names {named!r}, which does not exist")
    return None


def has_checkpoints(out_dir: Path) -> bool:
    """Whether a run directory ever wrote a checkpoint (intact or not)."""
    return (Path(out_dir) / "checkpoints" / "LATEST").exists()


def restore_checkpoint(path: Path, model: Any, venv: Any) -> dict:
    """Load the checkpoint at ``path`` into a freshly built ``model`` and its ``venv``;
    return its meta. Raises CheckpointError when the tensors do not fit the model."""
    from safetensors import SafetensorError
    from safetensors.numpy import load_file as load_np
    from safetensors.torch import load_file as load_torch

    torch = torch_single_thread()
    path = Path(path)
    problem = checkpoint_problem(path)
    if problem is not None:
        raise CheckpointError(f"checkpoint {path}: {problem}")
    meta = json.loads((path / "meta.json").read_text())
    try:
        policy = load_torch(str(path / "policy.safetensors"))
        bad = [k for k, t in policy.items() if not bool(torch.isfinite(t).all())]
        if bad:
            raise CheckpointError(f"checkpoint {path}: non-finite policy weights in {bad}")
        model.policy.load_state_dict(policy, strict=True)
        per: dict[int, dict] = {}
        for name, t in load_torch(str(path / "optimizer.safetensors")).items():
            _, pid, key = name.split(".", 2)
            per.setdefault(int(pid), {})[key] = t
        groups = [dict(g, betas=tuple(g["betas"])) if "betas" in g else g
                  for g in meta["optimizer_param_groups"]]
        model.policy.optimizer.load_state_dict({"state": per, "param_groups": groups})
        state = load_np(str(path / "state.safetensors"))
        core_of(venv).set_state({k[5:]: v for k, v in state.items() if k.startswith("core.")})
    except (RuntimeError, ValueError, KeyError, SafetensorError) as exc:
        if isinstance(exc, CheckpointError):
            raise
        raise CheckpointError(f"checkpoint {path} does not fit this run: {exc}") from exc
    vn = vecnorm(venv)
    if vn is not None:
        if vn.norm_obs:
            vn.obs_rms.mean, vn.obs_rms.var = state["vn.obs_mean"], state["vn.obs_var"]
            vn.obs_rms.count = float(state["vn.obs_count"].reshape(-1)[0])
        vn.ret_rms.mean, vn.ret_rms.var = state["vn.ret_mean"], state["vn.ret_var"]
        vn.ret_rms.count = float(state["vn.ret_count"].reshape(-1)[0])
        vn.returns = state["vn.returns"].copy()
    model._last_obs = state["last_obs"].copy()
    model._last_episode_starts = state["last_episode_starts"].copy()
    model.num_timesteps = int(meta["num_timesteps"])
    model._n_updates = int(meta["n_updates"])
    from collections import deque

    model.ep_info_buffer = deque(meta["ep_info_buffer"], maxlen=model._stats_window_size)
    model.ep_success_buffer = deque(maxlen=model._stats_window_size)  # no success signal here
    torch.set_rng_state(torch.from_numpy(state["torch_rng"].copy()))
    name, pos, has_gauss, cached = meta["np_rng"]
    np.random.set_state((name, state["np_rng_keys"], pos, has_gauss, cached))  # noqa: NPY002
    py = meta["py_rng"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    return meta
