"""Learning: train control modules M_k, export one as ONNX, fit and validate the HDV models
(`mixedplatoon train`, `export`, `calibrate-idm` and `calibrate ...` call these functions)."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal, cast

from mixedplatoon.api.base import ApiError

__all__ = ["ONNX_CHECK_TOLERANCE_MPS2", "HdvFit", "HdvSensitivity", "HdvValidation",
           "IdmCalibration", "OnnxExport", "TrainingLeaders", "TrainingRun", "calibrate_idm",
           "export_module", "fit_hdv_models", "hdv_sensitivity", "screen_hdv_populations",
           "train", "train_grid", "validate_hdv_models"]

TrainingLeaders = Literal["train", "synthetic"]
Log = Callable[[str], None]
ONNX_CHECK_TOLERANCE_MPS2 = 1e-5  # onnxruntime vs the numpy policy, max |difference|
ONNX_CHECK_OBSERVATIONS = 1000


def _quiet(text: str) -> None:
    """A log that drops its lines."""


# ------------------------------------------------------------------------------------ training
@dataclass(frozen=True)
class TrainingRun:
    """One training of M_k: its run directory, the steps and episodes it took, the mean
    reward of its last 20 episodes (None: no finished episode), wall time (s) and the module
    file it exported."""

    k: int
    seed: int
    energy_weight: float
    preset: str
    out_dir: Path
    timesteps: int
    episodes: int | None
    final_reward: float | None
    wall_time_s: float
    module_path: Path | None
    notes: tuple[str, ...] = ()


def _train_preset(preset: str, n_envs: int | None, guided: bool | None) -> Any:
    from mixedplatoon.train.presets import PresetError, get_preset

    try:
        return get_preset(preset).override(n_envs=n_envs, guided_start=guided)
    except PresetError as exc:
        raise ApiError(str(exc), "--preset") from exc


def train(k: int, out_dir: str | Path, *, energy_weight: float = 2.5, preset: str = "default",
          timesteps: int | None = None, seed: int = 0, resume: bool = False,
          n_envs: int | None = None, guided: bool | None = None,
          guide_policy: str | Path | None = None, leaders: TrainingLeaders = "train",
          checkpoint_every: int | None = None, progress: bool = True) -> TrainingRun:
    """Train M_k (reward weight F = ``energy_weight``) with PPO from ``preset`` into
    ``out_dir`` (checkpoints, episodes.csv, module.safetensors, plot); ``resume``: continue
    the run there from its newest checkpoint; ``leaders``: the training split or synthetic
    profiles (smoke tests); ``guided``: the guided start (k >= 2) behind ``guide_policy``.
    Needs the `rl` extra. `mixedplatoon train --module K` calls this function."""
    from mixedplatoon.extras import require

    require("torch", "stable_baselines3", what="train")
    p = _train_preset(preset, n_envs, guided)
    from mixedplatoon.train.trainer import ResumeError, train_module

    profiles = None
    if leaders == "synthetic":
        from mixedplatoon.env.leaders import synthetic_profiles

        profiles = synthetic_profiles(32, max(400, p.episode_steps + 1), seed=seed)
    try:
        res = train_module(k, out_dir, p, energy_weight, leaders=profiles, timesteps=timesteps,
                           seed=seed, resume=resume, progress=progress,
                           guide_policy=guide_policy, checkpoint_every=checkpoint_every,
                           leaders_source=leaders)
    except ResumeError as exc:
        raise ApiError(str(exc)) from exc
    return TrainingRun(res.k, res.seed, res.energy_weight, res.preset, Path(res.out_dir),
                       res.timesteps, res.episodes, res.final_reward, res.wall_time_s,
                       None if res.module_path is None else Path(res.module_path),
                       tuple(res.notes))


def train_grid(ks: Sequence[int], seeds: Sequence[int], out_dir: str | Path, *,
               energy_weight: float = 2.5, preset: str = "default",
               timesteps: int | None = None, n_envs: int | None = None,
               leaders: TrainingLeaders = "train", workers: int = 1,
               ray_address: str | None = None, progress: bool = True
               ) -> tuple[TrainingRun, ...]:
    """One training per (k, seed) under ``out_dir`` (a process pool of ``workers``, or Ray
    tasks at ``ray_address``), resumable: a rerun skips finished trainings and continues the
    others from their checkpoints. `mixedplatoon train --modules ... --train-seeds ...` calls
    this function."""
    from mixedplatoon.extras import require

    require("torch", "stable_baselines3", *(("ray",) if ray_address else ()), what="train")
    _train_preset(preset, n_envs, None)
    if not ks:
        raise ApiError("--train-seeds needs --module K or --modules", "--modules")
    from mixedplatoon.train.scaleout import train_grid as grid

    rows = grid(list(ks), list(seeds), out_dir, energy_weight=energy_weight, preset=preset,
                timesteps=timesteps, n_envs=n_envs, leaders=leaders, workers=workers,
                ray_address=ray_address, progress=progress)
    return tuple(TrainingRun(
        int(r["k"]), int(r["seed"]), float(r["energy_weight"]), str(r["preset"]),
        Path(r["run_dir"]), int(r["timesteps"]),
        None if r.get("episodes") is None else int(r["episodes"]),
        None if r["final_reward"] is None else float(r["final_reward"]),
        float(r["wall_time_s"]),
        None if r["module_path"] is None else Path(r["module_path"])) for r in rows)


# -------------------------------------------------------------------------------------- export
@dataclass(frozen=True)
class OnnxExport:
    """A module's actor written as ONNX: the file, the module size, the observation size, the
    outputs, the action variant, where the ctg-ff prior is, the opset, and (when checked) the
    largest |onnxruntime - numpy policy| (m/s^2) over random observations."""

    path: Path
    k: int
    obs_dim: int
    outputs: tuple[str, ...]
    action_variant: str
    prior: str
    opset: int
    max_abs_difference: float | None = None
    check_observations: int = ONNX_CHECK_OBSERVATIONS

    @property
    def check_passed(self) -> bool:
        """The graph acts as the module (within ONNX_CHECK_TOLERANCE_MPS2), or unchecked."""
        d = self.max_abs_difference
        return d is None or d <= ONNX_CHECK_TOLERANCE_MPS2


def export_module(out_file: str | Path, *, k: int | str | None = None,
                  energy_weight: float = 2.5, preset: str = "default",
                  module_file: str | Path | None = None, include_prior: bool = True,
                  check: bool = True) -> OnnxExport:
    """Write the actor of a module (the shipped M_k of ``preset`` and ``energy_weight``, or
    ``module_file``) as ONNX at ``out_file``, with its observation normalisation;
    ``include_prior``: for residual modules on the v2 observation also the 'command' output;
    ``check``: compare onnxruntime with the numpy policy. Needs the `onnx` extra.
    `mixedplatoon export` calls this function."""
    if module_file is None and k is None:
        raise ApiError("give a module size k (shipped module) or a module file")
    from mixedplatoon.extras import require

    require("torch", "onnx", "onnxruntime", what="export")
    from mixedplatoon.controllers.rl import ModuleError, load_numpy_policy, module_path
    from mixedplatoon.evaluation import parse_module_size
    from mixedplatoon.train.onnx_export import export_onnx, max_abs_difference

    try:
        size = parse_module_size(k) if k is not None else None
        if module_file is not None:
            path: str | Path = module_file
        else:
            assert size is not None  # k given (checked above)
            path = module_path(size, energy_weight, preset)
        ref = load_numpy_policy(path, expect_k=size)  # clear errors: missing, corrupt, other k
    except ModuleError as exc:  # a module file that cannot control: bad input
        raise ApiError(f"module: {exc}") from exc
    info = export_onnx(path, out_file, include_prior=include_prior)
    diff = (max_abs_difference(out_file, ref, n_obs=ONNX_CHECK_OBSERVATIONS) if check
            else None)
    return OnnxExport(Path(info["path"]), int(info["k"]), int(info["obs_dim"]),
                      tuple(info["outputs"]), str(info["action_variant"]), str(info["prior"]),
                      int(info["opset"]), diff)


# --------------------------------------------------------------------------------- calibration
@dataclass(frozen=True)
class IdmCalibration:
    """The pooled IDM fit on the training pairs: the parameters, train / held-out gap RMSE
    (m) beside the named presets, and the file it was written to (None: not written)."""

    source: str
    seed: int
    params: Mapping[str, float]
    train_rmse_m: float
    heldout_rmse_m: float
    path: Path | None
    data: Mapping[str, object] = field(repr=False, compare=False)

    def to_dict(self) -> dict[str, object]:
        """The JSON written (idm_calibrated.json)."""
        return dict(self.data)

    def summary(self) -> str:
        """The lines `mixedplatoon calibrate-idm` prints."""
        data = cast(dict[str, Any], dict(self.data))
        p, fit = data["params"], data
        lines = [f"IDM pooled fit on {fit['n_pairs']} training pairs (source {self.source}), "
                 f"seed {self.seed}, {fit['seconds']:.1f} s, "
                 f"{data['optimizer']['evaluations']} objective evaluations",
                 "  v0 {desired_speed_mps:.2f} m/s  T {time_gap_s:.3f} s  s0 {min_gap_m:.3f} m  "
                 "a {max_accel_mps2:.3f} m/s^2  b {comfort_decel_mps2:.3f} m/s^2  "
                 "delta {delta:g}".format(**p),
                 f"{'parameter set':<22}{'train RMSE (m)':>16}{'held-out RMSE (m)':>20}",
                 f"{'calibrated (this fit)':<22}{self.train_rmse_m:>16.3f}"
                 f"{self.heldout_rmse_m:>20.3f}"]
        for name, c in data["presets_compared"].items():
            lines.append(f"{name:<22}{c['train_rmse_m']:>16.3f}{c['heldout_rmse_m']:>20.3f}")
        lines.append(f"held-out pairs: {data['n_heldout_pairs']}")
        if self.path is not None:
            lines.append(f"wrote {self.path}")
        return "\n".join(lines)


def calibrate_idm(source: Literal["A", "B", "all"] = "A", *, seed: int = 42, maxiter: int = 60,
                  popsize: int = 10, tol: float = 1e-6, polish: bool = True,
                  out: str | Path | None = None, write: bool = True) -> IdmCalibration:
    """Fit IDM (delta = 4) to the recorded followers of the training split (gap RMSE, seeded
    differential evolution of ``maxiter`` generations, ``popsize`` per parameter), report the
    held-out error beside the named presets; ``write``: to ``out`` (default: the user's data
    directory, never the package's resources). `mixedplatoon calibrate-idm` calls this."""
    from mixedplatoon.calibration import calibrate, evaluate, result_json, write_calibrated
    from mixedplatoon.data import shipped_platoons
    from mixedplatoon.physics.idm import idm_preset
    from mixedplatoon.runlock import run_lock

    train_set = shipped_platoons("train", source)
    held = shipped_platoons("heldout", source)
    res = calibrate(train_set, seed=seed, maxiter=maxiter, popsize=popsize, tol=tol,
                    polish=polish)
    held_rmse = evaluate(held, res.params)
    compare = {}
    for name in ("treiber2000", "seta-lane2-quickfit"):
        p = idm_preset(name)
        compare[name] = {"train_rmse_m": evaluate(train_set, p),
                         "heldout_rmse_m": evaluate(held, p)}
    data = result_json(res, held_rmse, {
        "source": source, "n_heldout_pairs": len(held),
        "split": "resources/split.json (train for the fit, heldout only for the report)",
        "presets_compared": compare,
    })
    path = None
    if write:
        from mixedplatoon.calibration.paths import user_idm_file

        target = Path(out) if out is not None else user_idm_file()
        with run_lock(target.parent, "calibration"):
            path = Path(write_calibrated(data, target))
    return IdmCalibration(source, seed, MappingProxyType(dict(data["params"])),
                          float(res.train_rmse_m), float(held_rmse), path,
                          MappingProxyType(data))


@dataclass(frozen=True)
class HdvFit:
    """One HDV model's fit on the training pairs: the reaction-time rule's choice, the train
    gap RMSE (m) and the file written."""

    model: str
    chosen: str
    train_rmse_m: float
    path: Path
    data: Mapping[str, object] = field(repr=False, compare=False)


def fit_hdv_models(models: Sequence[str] = (), *, generations: int = 120, members: int = 24,
                   seed: int = 42, drivers: bool = True, spectrum_weight_m: float = 0.0,
                   out_dir: str | Path | None = None, log: Log | None = None
                   ) -> tuple[HdvFit, ...]:
    """Global and per-driver fits of each HDV model (default: every registered one) on the
    training pairs (set A), the reaction time chosen by the training rule; writes
    <model>.json to ``out_dir`` (default: the user's data directory). ``log``: progress and
    one line per fitted model. `mixedplatoon calibrate fit` calls this function."""
    from mixedplatoon.calibration.rule import calibrate_model
    from mixedplatoon.fileio import atomic_write_json

    say = log or _quiet
    out = _calibration_dir(out_dir)
    fits = []
    for model, train_set in _each_model(out, models):
        data = calibrate_model(model, train_set, generations, members, seed, drivers,
                               log=say, spectrum_weight_m=spectrum_weight_m)
        path = atomic_write_json(out / f"{model}.json", data)
        say(f"{model}: chosen {data['rule']['chosen']}, train RMSE "
            f"{data['train_rmse_m']:.3f} m; wrote {path}")
        fits.append(HdvFit(model, str(data["rule"]["chosen"]), float(data["train_rmse_m"]),
                           Path(path), MappingProxyType(dict(data))))
    return tuple(fits)


def _calibration_dir(folder: str | Path | None) -> Path:
    """The folder given, else the user's data directory (never the installed package)."""
    from mixedplatoon.calibration.paths import user_hdv_dir

    return Path(folder) if folder else user_hdv_dir()


def _each_model(folder: Path, models: Sequence[str]) -> Iterator[tuple[str, Any]]:
    """(model, the training split) for each model asked (default: every registered one),
    under the folder's calibration lock."""
    from mixedplatoon.calibration.rule import split_data
    from mixedplatoon.physics.hdv.registry import hdv_model_names
    from mixedplatoon.runlock import run_lock

    with run_lock(folder, "calibration"):
        train_set = split_data("train")
        for model in models or hdv_model_names():
            yield model, train_set


def screen_hdv_populations(models: Sequence[str] = (), in_dir: str | Path | None = None, *,
                           log: Log | None = None) -> tuple[Path, ...]:
    """Redo the training-data safety screen of each fitted per-driver population (default:
    every model) and rewrite <model>.json in ``in_dir`` (default: the user's data directory,
    which starts from the package's own fit when it holds none). `mixedplatoon calibrate
    screen` calls this function."""
    from mixedplatoon.calibration.paths import package_resources
    from mixedplatoon.calibration.rule import screen_population
    from mixedplatoon.fileio import atomic_write_json
    from mixedplatoon.physics.hdv.base import HDVModelError

    say = log or _quiet
    folder = _calibration_dir(in_dir)
    written = []
    for model, train_set in _each_model(folder, models):
        path = folder / f"{model}.json"
        source = (path if in_dir or path.is_file()
                  else package_resources() / "hdv" / path.name)
        try:
            data = json.loads(source.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise HDVModelError(f"{source}: cannot read a fitted model ({exc})") from None
        if not isinstance(data, dict) or "population" not in data:
            raise HDVModelError(f"{source}: no per-driver population to screen")
        data["population"]["safety_screen"] = screen_population(data, train_set, log=say)
        out = atomic_write_json(path, data)
        say(f"wrote {out}")
        written.append(Path(out))
    return tuple(written)


@dataclass(frozen=True)
class HdvValidation:
    """The HDV models on the held-out pairs and chains (one row per model), and the files
    written (validation.json, dr_by_position.png) when a folder was given."""

    result: Mapping[str, object] = field(repr=False, compare=False)
    files: tuple[Path, ...] = ()

    def to_dict(self) -> dict[str, object]:
        return dict(self.result)

    def summary(self) -> str:
        """The table `mixedplatoon calibrate validate` prints."""
        from mixedplatoon.calibration.validate import table_lines

        r = cast(dict[str, Any], dict(self.result))
        return "\n".join([f"held-out set A: {r['n_pairs']} pairs, {r['n_chains']} chains, "
                          f"{r['n_leaders_long_platoon']} leaders >= 30 s for the 15-HDV "
                          "platoon", *table_lines(r)])


def validate_hdv_models(specs: Sequence[str] = (), out_dir: str | Path | None = None
                        ) -> HdvValidation:
    """Held-out pairs and chains (set A), one row per HDV spec ('model[:preset]'; default:
    every model's calibrated set): per-link DR, cumulative DR by chain position beside the
    field, stop-and-go band power, gap/speed RMSE and 15-HDV platoons behind every held-out
    leader; with ``out_dir`` also validation.json and dr_by_position.png there.
    `mixedplatoon calibrate validate` calls this function."""
    from mixedplatoon.calibration.validate import plot_dr_by_position, validate
    from mixedplatoon.fileio import atomic_write_json

    result = validate(list(specs) or None)
    files: tuple[Path, ...] = ()
    if out_dir:
        d = Path(out_dir)
        atomic_write_json(d / "validation.json", result)
        plot_dr_by_position(result, d / "dr_by_position.png")
        files = (d / "validation.json", d / "dr_by_position.png")
    return HdvValidation(MappingProxyType(dict(result)), files)


@dataclass(frozen=True)
class HdvSensitivity:
    """The long-platoon, penetration and orders headline numbers under each HDV spec."""

    data: Mapping[str, object] = field(repr=False, compare=False)

    def to_dict(self) -> dict[str, object]:
        return dict(self.data)

    def summary(self) -> str:
        """The table and notes `mixedplatoon calibrate sensitivity` prints."""
        from mixedplatoon.experiments.hdv_sensitivity import table_lines

        data = cast(dict[str, Any], dict(self.data))
        return "\n".join([*table_lines(data), *(f"note: {n}" for n in data["notes"])])


def hdv_sensitivity(out_dir: str | Path, specs: Sequence[str] = (), *, quick: bool = False,
                    workers: int = 1, log: Log | None = None) -> HdvSensitivity:
    """The long-platoon, penetration and orders headline numbers (each at its quick size)
    under each HDV spec (default: experiments.hdv_sensitivity's FULL_SPECS, QUICK_SPECS with
    ``quick``), into ``out_dir``. `mixedplatoon calibrate sensitivity` calls this."""
    from mixedplatoon.experiments.hdv_sensitivity import run
    from mixedplatoon.runlock import run_lock

    with run_lock(Path(out_dir), "sensitivity study"):
        data = run(str(out_dir), specs=list(specs) or None, quick=quick, workers=workers,
                   log=log or _quiet)
    return HdvSensitivity(MappingProxyType(dict(data)))
