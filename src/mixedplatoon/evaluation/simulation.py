"""One mixed platoon behind one leader, scored: what `mixedplatoon simulate` and
``mixedplatoon.simulate`` compute, without files or printing.

``simulation`` resolves the leader (a synthetic spec, a shipped id or a trajectory file), the
HDV model (the calibrated IDM falls back to a named preset, with a note), the V2X delay in
whole steps and the memory the rollout needs, runs the engine and returns the metrics.json
payload with the rollout. Bad input raises :class:`SimulationError` (a ValueError) whose
``option`` names the command-line option it concerns ('--leader', '--delay', ...), so the
command can point at the option and the API can say the same line.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

from mixedplatoon.budget import check_memory

if TYPE_CHECKING:  # pandas loads when a run builds its table
    import pandas as pd

    from mixedplatoon.data import FieldPlatoon
    from mixedplatoon.physics.idm import IDMParams
    from mixedplatoon.physics.rollout import Rollout

FALLBACK_IDM = "seta-lane2-quickfit"
SIM_ARRAYS = 12  # float64 arrays per vehicle and step of a rollout and its table (estimate)
# A V2X delay beyond this is far outside what the paper's robustness range (0-0.5 s) covers.
LONG_DELAY_S = 2.0


class SimulationError(ValueError):
    """Input a simulation cannot use. ``option``: the command-line option it concerns (None
    when it concerns the run as a whole)."""

    def __init__(self, message: str, option: str | None = None) -> None:
        super().__init__(message)
        self.option = option


def resolve_leader(spec: str, duration_s: float | None, seed: int, units: str = "m"
                   ) -> list[FieldPlatoon]:
    """Leader spec -> list of FieldPlatoon: synthetic specs, shipped ids or trajectory files
    (any supported format, ``units`` of a plain pair CSV)."""
    from mixedplatoon.data import (
        DEFAULT_DURATION_S,
        DataError,
        is_synthetic,
        resolve_leaders,
        synthetic_leader,
    )

    if is_synthetic(spec):
        try:
            return synthetic_leader(spec, duration_s=duration_s or DEFAULT_DURATION_S, seed=seed)
        except DataError as exc:
            raise SimulationError(str(exc), "--leader") from exc
    try:
        platoons = list(resolve_leaders(spec, units=units))
    except (DataError, FileNotFoundError, KeyError, ValueError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        raise SimulationError(f"{spec!r}: {msg}", "--leader") from exc
    if not platoons:
        raise SimulationError(f"{spec!r} gives no leader trajectory", "--leader")
    return platoons


def truncate_leader(platoon: FieldPlatoon, duration_s: float) -> FieldPlatoon:
    """The first duration_s seconds of a field platoon (leader kept, followers dropped)."""
    from dataclasses import replace

    from mixedplatoon.data import VehicleTrack

    n = min(platoon.n_samples, int(round(duration_s / platoon.dt_s)) + 1)
    lead = platoon.leader
    track = VehicleTrack(lead.vehicle_id, lead.position_m[:n], lead.speed_mps[:n],
                         lead.accel_mps2[:n], lead.length_m)
    return replace(platoon, vehicles=(track,))


def _stderr(text: str) -> None:
    import sys

    print(text, file=sys.stderr)


def delay_in_steps(delay_s: float, dt_s: float, duration_s: float,
                   note_out: Callable[[str], None] = _stderr) -> int:
    """A V2X delay in seconds -> whole simulation steps; a delay that is not a whole number of
    steps or not shorter than the run is an error, a long one gets a note."""
    steps = round(delay_s / dt_s)
    if abs(steps * dt_s - delay_s) > 1e-6:
        raise SimulationError(f"{delay_s:g} s is not a whole number of {dt_s:g} s steps",
                              "--delay")
    if delay_s >= duration_s:
        raise SimulationError(
            f"{delay_s:g} s is not shorter than the {duration_s:.1f} s simulated: the CAVs "
            "would never see a fresh observation", "--delay")
    if delay_s > LONG_DELAY_S:
        note_out(f"note: --delay {delay_s:g} s is a very long V2X delay (the robustness study "
                 "goes to 0.5 s); the CAVs act on observations that old")
    return steps


def _idm(preset: str) -> tuple[IDMParams, str, str | None]:
    """The IDM preset, and where the calibrated file is missing the fallback preset with a
    note saying so."""
    from mixedplatoon.physics.idm import idm_preset

    try:
        return idm_preset(preset), preset, None
    except FileNotFoundError as exc:
        if preset.strip().lower() not in ("calibrated", "default"):
            raise
        note = (f"note: {exc}; falling back to the '{FALLBACK_IDM}' IDM preset "
                "(docs/spec.md §11 pooled fit on set A lane 2)")
        return idm_preset(FALLBACK_IDM), FALLBACK_IDM, note


def trajectories_frame(rollout: Rollout, platoon: int = 0) -> pd.DataFrame:
    """Long table of one platoon: time_s, vehicle, role, position_m, speed_mps, accel_mps2,
    gap_m (leader gap empty; accel at the last sample is the leader's data value / 0)."""
    import numpy as np
    import pandas as pd

    from mixedplatoon.topology import vehicle_roles as roles

    n = int(rollout.n_samples[platoon])
    v_count = rollout.speed.shape[2]
    role = np.array(roles(rollout.topology))
    return pd.DataFrame({
        "time_s": np.repeat(np.round(rollout.time_s[:n], 6), v_count),
        "vehicle": np.tile(np.arange(v_count), n),
        "role": np.tile(role, n),
        "position_m": rollout.position[platoon, :n].reshape(-1),
        "speed_mps": rollout.speed[platoon, :n].reshape(-1),
        "accel_mps2": rollout.accel[platoon, :n].reshape(-1),
        "gap_m": rollout.gap[platoon, :n].reshape(-1),
    })


class Simulation(NamedTuple):
    """One scored run: the metrics.json payload, the rollout, the leader's platoon, the HDV
    parameter set used and the topology."""

    payload: dict[str, Any]
    rollout: Rollout
    platoon: FieldPlatoon
    hdv_used: str
    topology: tuple[int, ...]


def simulation(topology: tuple[int, ...], leader_spec: str, controller: str,
               hdv_model: str | None = None, hdv_params: str = "calibrated", seed: int = 0,
               duration_s: float | None = None, lag_s: float = 0.0, delay_s: float = 0.0,
               noise_mps: float = 0.0, position_noise_m: float = 0.0,
               engine: str = "internal", units: str = "m",
               note_out: Callable[[str], None] = _stderr) -> Simulation:
    """One platoon of ``topology`` (followers head first, 0 = CAV, 1 = HDV) behind the leader
    of ``leader_spec``, CAVs driven by the registered controller ``controller``, HDVs by
    ``hdv_model`` with the parameter set ``hdv_params`` (default: the validated default model;
    'idm' falls back to a named preset when the calibrated file is missing). ``duration_s``
    (s): a synthetic profile's length, or the first seconds of a recorded leader; ``lag_s``:
    CAV actuator lag (s); ``delay_s``: V2X delay (s, whole 0.1 s steps); ``noise_mps`` /
    ``position_noise_m``: sensor noise std (m/s, m). Notes go to ``note_out``; bad input
    raises SimulationError naming the option."""
    from mixedplatoon.controllers.registry import UnknownControllerError, make_controller
    from mixedplatoon.data import is_synthetic, leader_profiles
    from mixedplatoon.engines import get_engine
    from mixedplatoon.metrics import evaluate
    from mixedplatoon.physics.hdv import DEFAULT_MODEL, hdv_preset, model_of
    from mixedplatoon.physics.hdv.base import params_to_dict
    from mixedplatoon.physics.rollout import SimulationOptions

    topo = tuple(topology)
    try:
        cav = make_controller(controller)
    except UnknownControllerError as exc:
        raise SimulationError(str(exc), "--controllers") from exc

    if duration_s is not None:  # the rollout's arrays: ~12 per vehicle and step (float64)
        check_memory(f"--duration {duration_s:g} s with {len(topo)} followers",
                     (duration_s / 0.1 + 1) * (len(topo) + 1) * SIM_ARRAYS,
                     "shorten --duration or the topology")
    platoons = resolve_leader(leader_spec, duration_s, seed, units)
    if len(platoons) != 1:
        ids = ", ".join(p.id for p in platoons[:5]) + (", ..." if len(platoons) > 5 else "")
        raise SimulationError(
            f"{leader_spec!r} gives {len(platoons)} leaders ({ids}); simulate takes one: "
            "pass a single id", "--leader")
    platoon = platoons[0]
    if duration_s is not None and not is_synthetic(leader_spec):
        if duration_s > platoon.duration_s + 1e-9:
            note_out(f"note: leader {platoon.id} lasts {platoon.duration_s:.1f} s < "
                     f"--duration {duration_s:g} s; using all of it")
        platoon = truncate_leader(platoon, duration_s)
    if platoon.n_samples < 2:
        raise SimulationError(f"leader {platoon.id} has fewer than 2 samples", "--leader")

    delay_steps = delay_in_steps(delay_s, platoon.dt_s, platoon.duration_s, note_out)
    note = None
    model = (hdv_model or DEFAULT_MODEL).strip().lower()
    hdv: Any  # IDMParams or another model's parameters (physics.hdv)
    if model == "idm":
        hdv, idm_used, note = _idm(hdv_params)
        hdv_used: str = idm_used
    else:
        hdv, hdv_used, idm_used = hdv_preset(model, hdv_params), hdv_params, None
    if note:
        note_out(note)
    options = SimulationOptions(actuator_lag_s=lag_s, v2x_delay_steps=delay_steps,
                                speed_noise_std_mps=noise_mps,
                                position_noise_std_m=position_noise_m, seed=seed)
    leaders = leader_profiles([platoon])
    try:
        rollout = get_engine(engine)(leaders, topo, cav, hdv, options)
    except ValueError as exc:  # e.g. no IDM equilibrium at the leader's initial speed
        raise SimulationError(f"cannot simulate behind {platoon.id}: {exc}") from exc

    metrics = evaluate(rollout)
    records = metrics.vehicle_records(0)
    plat = metrics.platoon_record(0)
    collided = bool(plat["collided"])
    payload = {
        "topology": "".join(map(str, topo)),
        "leader": platoon.id,
        "leader_spec": leader_spec,
        "controller": controller.strip().lower(),
        "hdv_model": model_of(hdv).name,
        "hdv_preset": hdv_used,
        "hdv_params": params_to_dict(hdv),
        "idm_preset": idm_used,
        "idm_params": hdv.to_dict() if idm_used else None,
        "seed": seed,
        "engine": engine.lower(),
        "dt_s": float(leaders.dt_s),
        "n_steps": int(rollout.n_samples[0]) - 1,
        "valid_steps": int(rollout.valid_steps[0]),
        "collided": collided,
        "collision_time_s": (float(rollout.time_s[int(rollout.collision_step[0])])
                             if collided else None),
        "options": {"actuator_lag_s": lag_s, "v2x_delay_s": delay_s,
                    "v2x_delay_steps": delay_steps,
                    "speed_noise_std_mps": noise_mps, "position_noise_std_m": position_noise_m},
        "dampening_reference": "platoon leader (vehicle 0)",
        "vehicles": records,
        "platoon": plat,
    }
    return Simulation(payload, rollout, platoon, hdv_used, topo)
