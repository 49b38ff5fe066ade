"""Eclipse SUMO as a second simulation engine (reference for the project's physics).

`simulate_sumo` has the semantics and output of `physics.rollout.simulate`: the same initial
equilibrium, the leader replayed from its profile, HDVs driven by SUMO's own car-following model
(IDM by default), CAVs driven every step by the given mixedplatoon Controller, and the same
(B, T, V) arrays in a `Rollout`. SUMO runs through libsumo (one simulation per process) with the
ballistic update, so with IDM it reproduces the internal engine to rounding (see docs/sumo.md).

Mapping (docs/spec.md §4, §11):
- road: B separate single-lane straight edges (one per platoon) written by netconvert into a
  temporary directory, long enough for the longest trajectory; platoons never interact, so one
  SUMO step advances all B platoons and the controller sees the same batched Observation;
- SUMO options: --step-length dt, --step-method.ballistic, --collision.action warn,
  --collision.mingap-factor 0, --time-to-teleport -1;
- insertion at the exact initial state: departPos (front bumper), departSpeed,
  insertionChecks="none"; every vehicle exists after the first simulationStep();
- IDM vType: minGap = s0, tau = T, accel = a, decel = b, delta, maxSpeed = v0, stepping = dt
  (one IDM sub-step), sigma 0, speedFactor 1, speedDev 0, emergencyDecel = max(-a_min, b)
  (SUMO's clamp of the braking = the internal engine's a_min clip whenever b <= -a_min);
- leader and CAVs: speedMode 0 and setSpeed(v') every step, v' = the leader's next speed, or
  max(0, v + a dt) with the CAV's bounded command a (kinematics.bound_acceleration), so SUMO's
  ballistic update x' = x + (v + v') dt / 2 equals the internal one. A leader that ends a step
  off its profile's position (rounding drift, or positions that are not the ballistic integral
  of the speeds) is put back by moveTo.
- HDVs of the other models of physics.hdv (Gipps, HDM, FVD): SUMO's models are not the same
  equations (Krauss is Gipps-like but not Gipps 1981 with its delay line), so these HDVs are
  moved like the CAVs: speedMode 0 and setSpeed(v') every step, with the command of the
  project's batched stepper on the platoon state SUMO reports (``car_follow_model`` is then
  "project" in ``rollout.extras``).
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from mixedplatoon.physics.equilibrium import predecessor_lengths_m
from mixedplatoon.physics.hdv.registry import make_stepper
from mixedplatoon.physics.idm import IDMParams
from mixedplatoon.physics.rollout import (
    CavChannel,
    Controller,
    LeaderProfiles,
    Rollout,
    SimulationOptions,
    _observe,
    _params_for,
    _Workspace,
    finish_rollout,
    initial_spacings,
    mark_collisions,
)
from mixedplatoon.units import VEHICLE_LENGTH_M

CAR_FOLLOW_MODELS = ("IDM", "Krauss")
LANE_SPEED_MPS = 100.0  # road speed limit: above any desired speed, so it never binds
# HDVs' physical top speed in SUMO: above v0, so an HDV may start faster than its desired speed
SUMO_HDV_MAX_SPEED_MPS = 90.0
ROAD_MARGIN_M = 200.0  # road beyond the leader's last position
REAR_MARGIN_M = 10.0 + VEHICLE_LENGTH_M  # road behind the last follower's initial front bumper
LEADER_REPLAY_TOL_M = 2e-12  # a leader further than this (+ 4 ulp) from its data position after
#                              a step is put back there by moveTo


class SumoNotAvailableError(ImportError):
    """eclipse-sumo / libsumo are not installed (optional extra `sumo`)."""


def _import_libsumo():
    try:
        # libsumo prints a pyarrow version warning on import; it does not concern us.
        with contextlib.redirect_stdout(io.StringIO()):
            import libsumo
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise SumoNotAvailableError(
            "the SUMO engine needs eclipse-sumo and libsumo: pip install 'mixedplatoon[sumo]' "
            f"(import failed: {exc})"
        ) from exc
    return libsumo


def sumo_available() -> bool:
    """True if libsumo imports and the netconvert binary is found."""
    try:
        _import_libsumo()
        _binary("netconvert")
    except ImportError:
        return False
    return True


def require_sumo() -> None:
    """Raise SumoNotAvailableError (one line, naming the extra) unless libsumo imports and
    netconvert is found: called before any work is done or any folder is made."""
    _import_libsumo()
    _binary("netconvert")


def _binary(name: str) -> str:
    """Path of a SUMO binary: $SUMO_HOME/bin, the eclipse-sumo wheel, the venv, then PATH."""
    candidates = []
    if os.environ.get("SUMO_HOME"):
        candidates.append(Path(os.environ["SUMO_HOME"]) / "bin" / name)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            import sumo as sumo_wheel  # the eclipse-sumo wheel

        candidates.append(Path(sumo_wheel.SUMO_HOME) / "bin" / name)
    except ImportError:
        pass
    candidates.append(Path(sys.executable).parent / name)
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return str(c)
    found = shutil.which(name)
    if found:
        return found
    raise SumoNotAvailableError(
        f"SUMO binary {name!r} not found (looked in {', '.join(map(str, candidates))} and PATH): "
        "pip install 'mixedplatoon[sumo]' or set SUMO_HOME"
    )


def _f(x: float) -> str:
    """A float as XML text that parses back to the same double."""
    return repr(float(x))


def _write_network(directory: Path, n_platoons: int, length_m: float) -> Path:
    """B parallel, unconnected single-lane straight edges e{b} of ``length_m`` metres."""
    nodes = ["<nodes>"]
    edges = ["<edges>"]
    for b in range(n_platoons):
        y = 20.0 * b
        nodes.append(f'  <node id="a{b}" x="0" y="{y}"/>')
        nodes.append(f'  <node id="z{b}" x="{_f(length_m)}" y="{y}"/>')
        edges.append(
            f'  <edge id="e{b}" from="a{b}" to="z{b}" numLanes="1" speed="{_f(LANE_SPEED_MPS)}"/>'
        )
    (directory / "road.nod.xml").write_text("\n".join(nodes + ["</nodes>"]) + "\n")
    (directory / "road.edg.xml").write_text("\n".join(edges + ["</edges>"]) + "\n")
    net = directory / "road.net.xml"
    cmd = [
        _binary("netconvert"),
        "-n", str(directory / "road.nod.xml"),
        "-e", str(directory / "road.edg.xml"),
        "-o", str(net),
        "--no-turnarounds", "true",
        "--no-internal-links", "true",
        "--offset.disable-normalization", "true",
        "--no-warnings", "true",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"netconvert failed ({proc.returncode}): {proc.stderr.strip()}")
    return net


_NET_CACHE: dict[tuple[int, float], Path] = {}
_NET_DIR: tempfile.TemporaryDirectory | None = None


def _network(n_platoons: int, min_length_m: float) -> Path:
    """A cached road network (per process) with at least ``min_length_m`` metres per edge.

    Lengths are rounded up to whole kilometres so that repeated runs reuse one netconvert call.
    """
    global _NET_DIR
    length = float(np.ceil(min_length_m / 1000.0) * 1000.0)
    key = (n_platoons, length)
    if key not in _NET_CACHE or not _NET_CACHE[key].is_file():
        if _NET_DIR is None:
            _NET_DIR = tempfile.TemporaryDirectory(prefix="mixedplatoon-sumo-net-")
        directory = Path(_NET_DIR.name) / f"b{n_platoons}_l{int(length)}"
        directory.mkdir(exist_ok=True)
        _NET_CACHE[key] = _write_network(directory, n_platoons, length)
    return _NET_CACHE[key]


def _vtype_xml(type_id: str, model: str, attrs: dict) -> str:
    text = " ".join(
        f"{k}={quoteattr(v if isinstance(v, str) else _f(v))}" for k, v in attrs.items()
    )
    return f'  <vType id="{type_id}" carFollowModel="{model}" {text}/>'


def _hdv_attrs(p: dict, model: str, opts: SimulationOptions) -> dict:
    attrs = {
        "length": VEHICLE_LENGTH_M,
        "minGap": p["min_gap_m"],
        "tau": p["time_gap_s"],
        "accel": p["max_accel_mps2"],
        "decel": p["comfort_decel_mps2"],
        "emergencyDecel": max(-opts.a_min_mps2, p["comfort_decel_mps2"]),
        "apparentDecel": p["comfort_decel_mps2"],
        "maxSpeed": SUMO_HDV_MAX_SPEED_MPS,  # physical; IDM v0 is desiredMaxSpeed
        "desiredMaxSpeed": p["desired_speed_mps"],
        "sigma": 0.0,
        "speedFactor": 1.0,
        "speedDev": 0.0,
    }
    if model == "IDM":
        attrs["delta"] = p["delta"]
        attrs["stepping"] = opts.dt_s  # one IDM sub-step per simulation step
    return attrs


def _check_bounds(hdv: IDMParams, model: str, opts: SimulationOptions) -> None:
    """Warn where SUMO's own bounds on HDVs cannot equal the internal engine's."""
    a = np.max(np.asarray(hdv.max_accel_mps2))
    b = np.max(np.asarray(hdv.comfort_decel_mps2))
    v0 = np.max(np.asarray(hdv.desired_speed_mps))
    if model == "IDM" and (a > opts.a_max_mps2 or b > -opts.a_min_mps2 or v0 > opts.max_speed_mps):
        warnings.warn(
            "SUMO bounds HDVs by their own accel/decel/maxSpeed, the internal engine by "
            f"[{opts.a_min_mps2}, {opts.a_max_mps2}] m/s^2 and {opts.max_speed_mps} m/s; with "
            f"a = {a}, b = {b}, v0 = {v0} the two engines can differ",
            stacklevel=3,
        )
    if v0 >= LANE_SPEED_MPS:
        raise ValueError(f"IDM desired speed {v0} m/s >= the SUMO road limit {LANE_SPEED_MPS} m/s")


def simulate_sumo(
    leaders: LeaderProfiles,
    topology: Sequence[int] | str,
    cav_controller: Controller | None,
    hdv_params: IDMParams,
    options: SimulationOptions | None = None,
    car_follow_model: str = "IDM",
    record: bool = True,
    sumo_args: Sequence[str] = (),
) -> Rollout:
    """Run B platoons in Eclipse SUMO; same arguments and output as `physics.rollout.simulate`.

    ``car_follow_model``: SUMO's model for the HDVs, "IDM" (mapped from ``hdv_params``, the
    reference case) or "Krauss" (accel = a, decel = b, tau = T, minGap = s0, maxSpeed = v0,
    sigma 0; no internal counterpart). The initial state is the internal engine's (IDM
    equilibrium for HDVs) either way. ``sumo_args``: extra SUMO command-line options.
    libsumo holds one simulation per process: a running libsumo simulation is replaced, and
    the simulation is closed on return. ``rollout.extras["engine"] == "sumo"``.
    """
    from mixedplatoon.topology import parse_topology

    if car_follow_model not in CAR_FOLLOW_MODELS:
        raise ValueError(
            f"unknown SUMO car-following model {car_follow_model!r}: use one of "
            f"{', '.join(CAR_FOLLOW_MODELS)}"
        )
    libsumo = _import_libsumo()
    opts = options or SimulationOptions()
    if hasattr(hdv_params, "draw"):  # heterogeneous drivers (physics.hdv.population)
        hdv_params = hdv_params.draw(leaders.speed_mps.shape[0], len(parse_topology(topology)))
    project_hdv = not isinstance(hdv_params, IDMParams)  # moved by physics.hdv via libsumo
    if project_hdv:
        car_follow_model = "project"
    topo = parse_topology(topology)
    n_f = len(topo)
    b, horizon = leaders.speed_mps.shape
    v_count = n_f + 1
    is_cav = np.array([False] + [t == 0 for t in topo])
    is_hdv = np.array([False] + [t == 1 for t in topo])
    if is_cav.any() and cav_controller is None:
        raise ValueError(f"topology {''.join(map(str, topo))} has CAVs but no CAV controller")
    if horizon < 1:
        raise ValueError("leader profiles have no samples")
    dt = opts.dt_s
    if not (dt > 0 and abs(dt * 1000.0 - round(dt * 1000.0)) < 1e-9):
        raise ValueError(f"SUMO needs a step length in whole milliseconds, got dt = {dt} s")
    lengths = predecessor_lengths_m(leaders.length_m, n_f)  # lengths[:, i + 1]: vehicle i's
    if not project_hdv:
        _check_bounds(hdv_params, car_follow_model, opts)

    # Initial equilibrium, exactly as the internal engine.
    v0 = leaders.speed_mps[:, 0]
    notes: list[str] = []
    spacing0 = initial_spacings(v0, topo, hdv_params, leaders.length_m, cav_controller, notes)
    position0 = np.empty((b, v_count))
    position0[:, 0] = leaders.position_m[:, 0]
    position0[:, 1:] = position0[:, :1] - np.cumsum(spacing0, axis=1)

    # SUMO lane coordinate = x - offset (per platoon); the road covers every trajectory.
    offset = position0[:, -1] - REAR_MARGIN_M
    road_length = float(np.max(leaders.position_m.max(axis=1) - offset)) + ROAD_MARGIN_M

    full = None if project_hdv else _params_for(hdv_params, b, v_count, slice(None))
    per_vehicle = not project_hdv and any(np.ndim(getattr(full, f.name))
                                          for f in fields(IDMParams))
    hdv_step = make_stepper(hdv_params, b, n_f, dt, (opts.seed, 0x48)) if project_hdv else None

    def hdv_values(pb: int, i: int) -> dict:
        return {
            f.name: float(np.asarray(getattr(full, f.name))[pb, i])
            if np.ndim(getattr(full, f.name))
            else float(getattr(full, f.name))
            for f in fields(IDMParams)
        }

    ids = [[f"p{pb}v{i}" for i in range(v_count)] for pb in range(b)]
    flat_ids = [vid for row in ids for vid in row]
    leader_ids = [row[0] for row in ids]
    cav_ids = [row[i] for row in ids for i in np.flatnonzero(is_cav)]
    cav_cols = np.flatnonzero(is_cav)
    hdv_cols = np.flatnonzero(is_hdv) if project_hdv else np.zeros(0, dtype=np.int64)
    hdv_ids = [row[i] for row in ids for i in hdv_cols]

    with tempfile.TemporaryDirectory(prefix="mixedplatoon-sumo-") as tmp:
        directory = Path(tmp)
        net = _network(b, road_length)
        lines = ["<routes>"]
        top = max(opts.max_speed_mps, float(np.max(leaders.speed_mps)) + 1.0)
        common = {"sigma": 0.0, "speedFactor": 1.0, "speedDev": 0.0, "minGap": 0.0,
                  "maxSpeed": top, "desiredMaxSpeed": top, "accel": 100.0, "decel": 100.0,
                  "emergencyDecel": 100.0, "apparentDecel": 100.0}
        for pb in range(b):
            lines.append(_vtype_xml(f"lead{pb}", "Krauss",
                                    {"length": float(leaders.length_m[pb]), **common}))
            lines.append(f'  <route id="r{pb}" edges="e{pb}"/>')
        lines.append(_vtype_xml("cav", "Krauss", {"length": VEHICLE_LENGTH_M, **common}))
        if not per_vehicle and is_hdv.any() and not project_hdv:
            lines.append(_vtype_xml("hdv", car_follow_model,
                                    _hdv_attrs(hdv_values(0, 1), car_follow_model, opts)))
        for pb in range(b):
            for i in range(v_count):
                if i == 0:
                    vtype = f"lead{pb}"
                elif is_cav[i] or project_hdv:
                    vtype = "cav"  # moved by setSpeed every step
                elif per_vehicle:
                    vtype = f"hdv{pb}_{i}"
                    lines.append(_vtype_xml(vtype, car_follow_model,
                                            _hdv_attrs(hdv_values(pb, i), car_follow_model, opts)))
                else:
                    vtype = "hdv"
                lines.append(
                    f'  <vehicle id="{ids[pb][i]}" type="{vtype}" route="r{pb}" depart="0" '
                    f'departLane="0" departPos="{_f(position0[pb, i] - offset[pb])}" '
                    f'departSpeed="{_f(v0[pb])}" insertionChecks="none"/>'
                )
        lines.append("</routes>")
        routes = directory / "platoons.rou.xml"
        routes.write_text("\n".join(lines) + "\n")
        args = [
            "-n", str(net), "-r", str(routes),
            "--begin", "0",
            "--step-length", _f(dt),
            "--step-method.ballistic", "true",
            "--collision.action", "warn",
            "--collision.mingap-factor", "0",
            "--time-to-teleport", "-1",
            # an HDV may start above its desired speed (no IDM equilibrium there, see
            # physics.equilibrium): a warning, not a refusal, for that departure speed
            "--ignore-route-errors", "true",
            "--no-step-log", "true",
            "--no-warnings", "true",
            "--seed", str(int(opts.seed)),
            *sumo_args,
        ]
        if libsumo.simulation.isLoaded():
            libsumo.load(args)
        else:
            libsumo.start([_binary("sumo"), *args])
        try:
            rollout = _run(libsumo, leaders, topo, cav_controller, opts, record, lengths,
                           offset, flat_ids, leader_ids, cav_ids, cav_cols, b,
                           v_count, horizon, car_follow_model, (hdv_step, hdv_ids, hdv_cols))
        finally:
            libsumo.close()
    rollout.extras["notes"] = notes
    return rollout


def _bounded_next_speed(speed, cmd, opts: SimulationOptions):
    """v' = max(0, v + a dt) with a the command bounded as in docs/spec.md §4 (kinematics.
    bound_acceleration), in the internal engine's order of floating-point operations."""
    dt = opts.dt_s
    a = np.clip(cmd, opts.a_min_mps2, opts.a_max_mps2)
    a = np.maximum(a, speed * (-1.0 / dt))
    a = np.minimum(a, (opts.max_speed_mps - speed) * (1.0 / dt))
    return np.maximum(a * dt + speed, 0.0)


def _run(libsumo, leaders, topo, cav_controller, opts, record, lengths, offset,
         flat_ids, leader_ids, cav_ids, cav_cols, b, v_count, horizon, model,
         project_hdvs=(None, (), ())) -> Rollout:
    hdv_step, hdv_ids, hdv_cols = project_hdvs
    veh = libsumo.vehicle
    dt = opts.dt_s
    n = len(flat_ids)
    libsumo.simulationStep()  # inserts every vehicle at its departPos / departSpeed
    present = set(veh.getIDList())
    missing = [vid for vid in flat_ids if vid not in present]
    if missing:
        raise RuntimeError(f"SUMO did not insert vehicles {missing[:5]} at their initial state")
    for vid in leader_ids + cav_ids + list(hdv_ids):
        veh.setSpeedMode(vid, 0)
        veh.setLaneChangeMode(vid, 0)
    get_pos, get_speed, set_speed = veh.getLanePosition, veh.getSpeed, veh.setSpeed
    lanes = [f"e{pb}_0" for pb in range(b)]

    def read():
        x = np.fromiter(map(get_pos, flat_ids), float, n).reshape(b, v_count) + offset[:, None]
        v = np.fromiter(map(get_speed, flat_ids), float, n).reshape(b, v_count)
        return x, v

    position, speed = read()
    accel = np.zeros((b, v_count))
    accel[:, 0] = leaders.accel_mps2[:, 0]
    new_accel = np.empty((b, v_count))
    if cav_controller is not None:
        cav_controller.reset(b, topo)
    # the internal engine's observation buffers and CAV channel (noise, delay, loss, lag):
    # controllers see exactly what they see internally
    ws = _Workspace(b, v_count, lengths)
    channel = CavChannel(opts, b, v_count, lengths)

    shape = (b, horizon, v_count) if record else (b, 1, v_count)
    rec_x, rec_v, rec_a, rec_g = (np.zeros(shape) for _ in range(4))
    collision = np.full(b, -1, dtype=np.int64)
    last_valid = leaders.n_samples - 1
    lane_x = leaders.position_m - offset[:, None]  # the leaders' data positions on their lanes
    replay_tol = LEADER_REPLAY_TOL_M + 4.0 * np.spacing(np.abs(lane_x).max(axis=1))
    moves = 0
    leader_next = [row.tolist() for row in leaders.speed_mps[:, 1:].T]  # per step, per platoon

    for t in range(horizon):
        obs = ws.observe(position, speed, accel, t)
        gap_now = obs.gap
        mark_collisions(collision, gap_now, t, last_valid)
        if record:
            rec_x[:, t], rec_v[:, t], rec_g[:, t] = position, speed, gap_now
        if t == horizon - 1 or (opts.stop_on_collision and np.all(collision >= 0)):
            if record:
                rec_a[:, t] = accel
            break
        if cav_cols.size:
            cav_cmd = channel.command(cav_controller, obs, position, speed, accel, t)
            v_next = _bounded_next_speed(speed[:, cav_cols], cav_cmd[:, cav_cols], opts)
            for vid, vn in zip(cav_ids, v_next.ravel().tolist(), strict=True):
                set_speed(vid, vn)
        if hdv_step is not None and len(hdv_ids):
            hdv_cmd = hdv_step(speed, gap_now, obs.dv, accel, t)[:, hdv_cols - 1]
            v_next = _bounded_next_speed(speed[:, hdv_cols], hdv_cmd, opts)
            for vid, vn in zip(hdv_ids, v_next.ravel().tolist(), strict=True):
                set_speed(vid, vn)
        for vid, vn in zip(leader_ids, leader_next[t], strict=True):
            set_speed(vid, vn)
        libsumo.simulationStep()
        new_position, new_speed = read()
        off = np.abs(new_position[:, 0] - offset - lane_x[:, t + 1]) > replay_tol
        if off.any():  # rounding drift, or positions that are not the integral of the speeds
            for pb in np.flatnonzero(off):
                veh.moveTo(leader_ids[pb], lanes[pb], float(lane_x[pb, t + 1]))
                new_position[pb, 0] = get_pos(leader_ids[pb]) + offset[pb]
            moves += int(off.sum())
        np.subtract(new_speed[:, 1:], speed[:, 1:], out=new_accel[:, 1:])
        new_accel[:, 1:] *= 1.0 / dt  # the effective acceleration, as the internal engine
        new_accel[:, 0] = leaders.accel_mps2[:, t]
        if record:
            rec_a[:, t] = new_accel
        position, speed = new_position, new_speed
        accel[:] = new_accel
        accel[:, 0] = leaders.accel_mps2[:, t + 1]

    final_gap = None if record else _observe(position, speed, accel, lengths).gap
    return finish_rollout((rec_x, rec_v, rec_a, rec_g), (position, speed, accel, final_gap),
                          leaders, collision, topo, record, dt,
                          {"engine": "sumo", "car_follow_model": model, "leader_moves": moves})
