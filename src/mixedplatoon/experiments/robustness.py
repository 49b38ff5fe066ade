"""Robustness suite: controllers under non-ideal conditions.

Every (controller, condition, topology) is one resumable cell (``runner.run_tasks`` with a
``CellStore`` under ``out_dir/cells``): a batched rollout of all the condition's leaders, scored
by ``metrics.evaluate``. Conditions are declared in ``CONDITIONS`` (see ``Condition``):

- channel conditions (``SimulationOptions``): first-order actuator lag T_a, V2X delay (whole
  steps of 0.1 s), Gaussian sensor noise on observed speeds / positions, packet loss (the CAVs
  keep acting on the last message received); they act on the CAVs only;
- HDV parameter shift: the calibrated IDM parameters of every HDV times a factor
  (``hdv_scale``), e.g. T x 0.8, or a and b x 1.2; the initial state is the shifted model's
  equilibrium;
- leader profiles: a hard brake of the leader at a_min from v_f to a stop, and stop-and-go
  waves (synthetic, with the simulator's kinematics), instead of the held-out NGSIM leaders.

Per cell: collided platoons out of n (a collided platoon is never averaged in: every other
index is over the platoons that did not collide), minimum gap and minimum time gap (worst case
over non-collided platoons), share of CAV steps with a time gap under g_t = 0.6 s, the
cumulative dampening ratio (last vehicle, and the mean over the followers), fuel (mean over
followers, ml/s). See docs/robustness.md.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from mixedplatoon.experiments.common import fnum as _num
from mixedplatoon.fileio import atomic_path, atomic_write_json, atomic_write_text, json_safe
from mixedplatoon.physics.idm import IDM_PRESETS, IDMParams, idm_preset
from mixedplatoon.physics.rollout import LeaderProfiles, SimulationOptions
from mixedplatoon.runner import CellStore, run_tasks
from mixedplatoon.units import ACCEL_MIN_MPS2, DT_S, FREE_FLOW_SPEED_MPS

NAME = "robustness"
TITLE = "Robustness: lag, V2X delay, sensor noise, packet loss, HDV shift, hard braking"

# Default platoons: a mixed one with two CAV runs (an M_5 behind the leader, then two HDVs,
# then an M_3 led by the second HDV) and a pure-CAV platoon of 5 followers (one M_5).
TOPOLOGIES = ("0000011000", "00000")
DEFAULT_CONTROLLERS = ("rl", "rl0", "ctg", "ctg-ff", "acc", "acc-paper", "cacc", "cacc-paper",
                       "mpc")
# quick mode leaves the MPC out of the defaults (one OSQP solve per platoon, subsystem and
# step: ~1-2 s per cell even on one leader); name it in `controllers` to include it.
QUICK_CONTROLLERS = tuple(c for c in DEFAULT_CONTROLLERS if c != "mpc")
RL_CONTROLLERS = ("rl", "rl0")
HDV_REFERENCE = "idm"  # all followers HDV (IDM), on conditions that act on HDVs or the leader
SAFETY_SUFFIX = "+safety"
HELDOUT_MIN_S = 30.0  # held-out NGSIM leaders of at least this duration
QUICK_LEADERS = 4
MPC_LEADERS = {True: 1, False: 6}  # the MPC solves one QP per platoon, subsystem and step
SYNTH_HDV_V0_FACTOR = 1.5  # HDV desired speed v0 = 1.5 v_f behind the synthetic v_f leader


class RobustnessError(ValueError):
    """A robustness setting that cannot be used (names the setting and the value)."""


def delay_steps(delay_s: float, dt_s: float = DT_S) -> int:
    """A V2X delay in seconds as whole simulation steps; refuses delays between steps."""
    steps = round(delay_s / dt_s)
    if delay_s < 0 or abs(steps * dt_s - delay_s) > 1e-9:
        raise RobustnessError(
            f"V2X delay {delay_s} s is not a whole number of {dt_s} s steps (>= 0)")
    return int(steps)


def _pairs(d: Mapping | None) -> tuple[tuple[str, float], ...]:
    return tuple(sorted((str(k), float(v)) for k, v in (d or {}).items()))


_OPTION_FIELDS = {f for f in SimulationOptions.__dataclass_fields__}
_IDM_FIELDS = {f for f in IDMParams.__dataclass_fields__}


@dataclass(frozen=True)
class Condition:
    """One robustness condition.

    name: unique id used on the command line and in tables; family: 'nominal', 'lag', 'delay',
    'speed-noise', 'position-noise', 'loss', 'hdv-T', 'hdv-ab', 'leader' or 'combined';
    level: the family's level in ``unit`` (s, m/s, m, %, relative shift, ...);
    options: SimulationOptions fields to change; hdv_scale: IDM fields multiplied by a factor;
    hdv_set: IDM fields set to a value; leaders: 'heldout' (the held-out NGSIM leaders) or a
    synthetic spec (data.synthetic) with ``leader_params``; duration_s for synthetic leaders;
    quick: part of the quick suite.
    """

    name: str
    family: str
    level: float
    unit: str
    description: str
    options: tuple[tuple[str, float], ...] = ()
    hdv_scale: tuple[tuple[str, float], ...] = ()
    hdv_set: tuple[tuple[str, float], ...] = ()
    leaders: str = "heldout"
    leader_params: tuple[tuple[str, float], ...] = ()
    duration_s: float = 60.0
    quick: bool = False

    def __post_init__(self):
        for k, _ in self.options:
            if k not in _OPTION_FIELDS or k in ("seed", "dt_s"):
                raise RobustnessError(f"condition {self.name}: {k!r} is not a SimulationOptions "
                                      "field a condition may set")
        for k, v in self.hdv_scale + self.hdv_set:
            if k not in _IDM_FIELDS:
                raise RobustnessError(f"condition {self.name}: {k!r} is not an IDM parameter")
            if not (math.isfinite(v) and v > 0):
                raise RobustnessError(f"condition {self.name}: IDM {k} value {v} must be > 0")

    @property
    def affects_hdvs(self) -> bool:
        """Whether an all-HDV platoon behaves differently from nominal under it."""
        return self.family == "nominal" or bool(self.hdv_scale or self.hdv_set) or \
            self.leaders != "heldout"

    @property
    def hdv_only(self) -> bool:
        """Whether it changes only the HDV model (so a platoon without HDVs is unaffected)."""
        return bool(self.hdv_scale or self.hdv_set) and not self.options and \
            self.leaders == "heldout"

    def simulation_options(self, seed: int = 0) -> SimulationOptions:
        opts = dict(self.options)
        if "v2x_delay_steps" in opts:
            opts["v2x_delay_steps"] = int(round(opts["v2x_delay_steps"]))
        return SimulationOptions(seed=int(seed), **opts)

    def hdv_params(self, base: IDMParams) -> IDMParams:
        """The HDV model under this condition: ``base`` with hdv_scale factors and hdv_set."""
        values = {k: np.asarray(getattr(base, k), dtype=float) * f for k, f in self.hdv_scale}
        values.update({k: v for k, v in self.hdv_set})
        return replace(base, **values) if values else base

    def leader_profiles(self, n_leaders: int | None = None) -> LeaderProfiles:
        """The leaders of this condition (the first n_leaders held-out ones, or synthetic)."""
        from mixedplatoon.data import heldout_leaders, leader_profiles

        if self.leaders == "heldout":
            platoons = heldout_leaders(HELDOUT_MIN_S)
            if n_leaders is not None:
                platoons = platoons[: max(int(n_leaders), 1)]
            return leader_profiles(platoons)
        from mixedplatoon.data.synthetic import synthetic_leader

        return leader_profiles(synthetic_leader(self.leaders, duration_s=self.duration_s,
                                                **dict(self.leader_params)))

    def to_dict(self) -> dict:
        return {"name": self.name, "family": self.family, "level": self.level,
                "unit": self.unit, "description": self.description,
                "options": dict(self.options), "hdv_scale": dict(self.hdv_scale),
                "hdv_set": dict(self.hdv_set), "leaders": self.leaders,
                "leader_params": dict(self.leader_params), "duration_s": self.duration_s}

    @classmethod
    def from_dict(cls, d: Mapping) -> Condition:
        return cls(d["name"], d["family"], float(d["level"]), d["unit"], d["description"],
                   _pairs(d.get("options")), _pairs(d.get("hdv_scale")),
                   _pairs(d.get("hdv_set")), d.get("leaders", "heldout"),
                   _pairs(d.get("leader_params")), float(d.get("duration_s", 60.0)))


HARD_BRAKE = {"speed": FREE_FLOW_SPEED_MPS, "low": 0.0, "decel": -ACCEL_MIN_MPS2,
              "accel": 2.0, "cruise": 10.0, "hold": 5.0}
HARD_BRAKE_DURATION_S = 50.0
STOP_AND_GO = {"speed": 10.0, "low": 0.0, "decel": 2.0, "accel": 1.0, "cruise": 5.0,
               "hold": 3.0}
STOP_AND_GO_DURATION_S = 60.0
_SYNTH_HDV = {"desired_speed_mps": SYNTH_HDV_V0_FACTOR * FREE_FLOW_SPEED_MPS}


def _build_conditions() -> tuple[Condition, ...]:
    c = [Condition("nominal", "nominal", 0.0, "-", "no lag, delay, noise or loss; calibrated "
                   "IDM HDVs; held-out NGSIM leaders", quick=True)]
    for lag in (0.1, 0.2, 0.3, 0.5):
        c.append(Condition(f"lag-{lag:g}", "lag", lag, "s",
                           f"first-order actuator lag T_a = {lag:g} s on every CAV",
                           options=_pairs({"actuator_lag_s": lag}), quick=lag == 0.3))
    for d in (0.1, 0.2, 0.3, 0.5):
        c.append(Condition(f"delay-{d:g}", "delay", d, "s",
                           f"V2X delay {d:g} s = {delay_steps(d)} steps: CAVs act on the "
                           "observation that old", options=_pairs({"v2x_delay_steps":
                                                                   delay_steps(d)}),
                           quick=d == 0.3))
    for s in (0.1, 0.3):
        c.append(Condition(f"speed-noise-{s:g}", "speed-noise", s, "m/s",
                           f"Gaussian noise, std {s:g} m/s, on every speed a CAV observes",
                           options=_pairs({"speed_noise_std_mps": s}), quick=s == 0.3))
    c.append(Condition("position-noise-0.5", "position-noise", 0.5, "m",
                       "Gaussian noise, std 0.5 m, on every position a CAV observes",
                       options=_pairs({"position_noise_std_m": 0.5})))
    for p in (10, 30, 50):
        c.append(Condition(f"loss-{p}", "loss", float(p), "%",
                           f"packet loss {p} % per platoon and step (last message held)",
                           options=_pairs({"packet_loss_prob": p / 100}), quick=p == 30))
    for s in (-20, 20):
        f = 1 + s / 100
        c.append(Condition(f"hdv-T{s:+d}", "hdv-T", float(s), "%",
                           f"every HDV's IDM time gap T x {f:g}", hdv_scale=_pairs(
                               {"time_gap_s": f})))
        c.append(Condition(f"hdv-ab{s:+d}", "hdv-ab", float(s), "%",
                           f"every HDV's IDM max acceleration a and comfortable deceleration "
                           f"b x {f:g}", hdv_scale=_pairs({"max_accel_mps2": f,
                                                            "comfort_decel_mps2": f}),
                           quick=s == 20))
    brake = _pairs(HARD_BRAKE)
    c.append(Condition("hard-brake", "leader", FREE_FLOW_SPEED_MPS, "m/s",
                       f"leader cruises at v_f = {FREE_FLOW_SPEED_MPS:.4g} m/s, brakes at a_min = "
                       f"{ACCEL_MIN_MPS2:.4g} m/s^2 to a stop, holds 5 s, accelerates back at "
                       f"2 m/s^2 (HDV v0 = {SYNTH_HDV_V0_FACTOR:g} v_f)",
                       hdv_set=_pairs(_SYNTH_HDV), leaders="synthetic:brake",
                       leader_params=brake, duration_s=HARD_BRAKE_DURATION_S, quick=True))
    c.append(Condition("stop-and-go", "leader", STOP_AND_GO["speed"], "m/s",
                       "stop-and-go waves: 5 s at 10 m/s, brake at 2 m/s^2 to a stop, hold 3 s, "
                       "accelerate at 1 m/s^2, repeated", leaders="synthetic:stopgo",
                       leader_params=_pairs(STOP_AND_GO), duration_s=STOP_AND_GO_DURATION_S,
                       quick=True))
    for key, val, text in (("actuator_lag_s", 0.3, "actuator lag 0.3 s"),
                           ("v2x_delay_steps", delay_steps(0.3), "V2X delay 0.3 s")):
        short = "lag" if key == "actuator_lag_s" else "delay"
        c.append(Condition(f"hard-brake+{short}-0.3", "combined", 0.3, "s",
                           f"the hard brake with {text}", options=_pairs({key: val}),
                           hdv_set=_pairs(_SYNTH_HDV), leaders="synthetic:brake",
                           leader_params=brake, duration_s=HARD_BRAKE_DURATION_S))
    return tuple(c)


CONDITIONS: tuple[Condition, ...] = _build_conditions()
CONDITION_NAMES = tuple(c.name for c in CONDITIONS)
FAMILIES = tuple(dict.fromkeys(c.family for c in CONDITIONS))


def get_condition(name: str) -> Condition:
    for c in CONDITIONS:
        if c.name == name.strip():
            return c
    raise RobustnessError(f"unknown robustness condition {name!r}; use one of "
                          f"{', '.join(CONDITION_NAMES)} or a family ({', '.join(FAMILIES)})")


def select_conditions(names: Sequence[str] | str | None = None, quick: bool = False
                      ) -> tuple[Condition, ...]:
    """Conditions by name or family (comma string or sequence); None: all (quick: the quick
    subset). 'nominal' is always included (the reference of every comparison)."""
    if names is None:
        chosen = [c for c in CONDITIONS if c.quick or not quick]
    else:
        if isinstance(names, str):
            names = [n for n in names.split(",") if n.strip()]
        chosen = []
        for n in names:
            key = n.strip()
            group = [c for c in CONDITIONS if c.family == key] or [get_condition(key)]
            chosen += [c for c in group if c not in chosen]
        if not chosen:
            raise RobustnessError("no robustness condition selected")
    nominal = get_condition("nominal")
    if nominal not in chosen:
        chosen.insert(0, nominal)
    return tuple(sorted(chosen, key=CONDITIONS.index))


# ------------------------------------------------------------------------------ controllers
def _probe(name: str) -> str | None:
    """None if controller ``name`` can be built for every module size, else why not."""
    from mixedplatoon.controllers.registry import make_controller

    try:
        c = make_controller(name)
        for k in range(1, 6):
            c.reset(1, (0,) * k)
    except Exception as exc:  # noqa: BLE001 - recorded in the output, never silent
        return f"{type(exc).__name__}: {exc}"
    return None


def check_controllers(names: Sequence[str] | str | None) -> tuple[str, ...]:
    """Validate names (comma string or sequence; 'x+safety' allowed); unknown names raise."""
    from mixedplatoon.controllers.registry import (
        CONTROLLERS,
        UnknownControllerError,
        controller_names,
    )

    if names is None:
        return DEFAULT_CONTROLLERS
    if isinstance(names, str):
        names = [n for n in names.split(",") if n.strip()]
    out = []
    for n in names:
        key = n.strip().lower()
        if key == "field":
            continue  # recorded followers exist only for the nominal NGSIM leaders: not here
        base = key.removesuffix(SAFETY_SUFFIX)
        if base != HDV_REFERENCE and base not in CONTROLLERS:
            raise UnknownControllerError(
                f"unknown CAV controller {n!r}; available: {', '.join(controller_names())} "
                f"(each also as '<name>{SAFETY_SUFFIX}'), or '{HDV_REFERENCE}'")
        if key not in out:
            out.append(key)
    if not out:
        raise RobustnessError("no controller selected")
    return tuple(out)


def make_controller(label: str):
    """A fresh controller for a table label: 'ctg', 'ctg+safety' (SafetyFilter around it)."""
    from mixedplatoon.controllers.registry import make_controller as make
    from mixedplatoon.controllers.safety import SafetyFilter

    base = label.removesuffix(SAFETY_SUFFIX)
    ctrl = make(base)
    return SafetyFilter(ctrl, name=label) if label.endswith(SAFETY_SUFFIX) else ctrl


# ------------------------------------------------------------------------------ one cell
def cell_metrics(rollout, safety_report=None) -> dict:
    """The robustness indexes of one batched rollout (see the module doc), plus platoon rows."""
    from mixedplatoon.metrics import evaluate

    m = evaluate(rollout)
    plat, veh = m.platoons, m.vehicles
    collided = plat["collided"].to_numpy(bool)
    ok = ~collided
    okp = plat[ok]

    def worst(col):
        v = okp[col].to_numpy(float)
        v = v[np.isfinite(v)]
        return _num(v.min()) if v.size else None

    def mean(col):
        v = okp[col].to_numpy(float)
        v = v[np.isfinite(v)]
        return _num(v.mean()) if v.size else None

    cav = veh[(veh["role"] == "cav") & ~veh["collided"]]
    steps = cav["valid_steps"].to_numpy(float)
    share = cav["share_time_gap_below_0_6"].to_numpy(float)
    good = np.isfinite(share) & (steps > 0)
    cav_share = _num((share[good] * steps[good]).sum() / steps[good].sum()) if good.any() \
        else None
    out = {
        "n_platoons": int(len(plat)),
        "n_collided": int(collided.sum()),
        "collided_leaders": [str(x) for x in plat.loc[collided, "leader_id"]],
        "first_collision_step": (int(plat.loc[collided, "collision_step"].min())
                                 if collided.any() else None),
        "n_averaged": int(ok.sum()),
        "min_gap_m": worst("min_gap_m"),
        "min_time_gap_s": worst("min_time_gap_s"),
        "cav_share_below_0_6": cav_share,
        "last_dampening_ratio": mean("last_dampening_ratio"),
        "max_last_dampening_ratio": _num(okp["last_dampening_ratio"].max())
        if ok.any() else None,
        "dampening_ratio": mean("dampening_ratio"),
        "fuel_ml_per_s": mean("fuel_ml_per_s"),
        "running_cost": mean("running_cost"),
        "mean_speed_mps": mean("mean_speed_mps"),
    }
    keep = ("leader_id", "collided", "collision_step", "valid_steps", "min_gap_m",
            "min_time_gap_s", "share_time_gap_below_0_6", "last_dampening_ratio",
            "dampening_ratio", "fuel_ml_per_s", "running_cost")
    out["platoons"] = [{k: (_num(r[k]) if isinstance(r[k], (float, np.floating)) else
                            (bool(r[k]) if isinstance(r[k], (bool, np.bool_)) else
                             (int(r[k]) if isinstance(r[k], (int, np.integer)) else str(r[k]))))
                        for k in keep} for _, r in plat.iterrows()]
    if safety_report is not None:
        out["safety"] = safety_report.to_dict()
    return out


def run_cell(controller: str, condition: dict, topology: str, engine: str = "internal",
             hdv: str = "calibrated", n_leaders: int | None = None, seed: int = 0,
             experiment: str = NAME) -> dict:
    """One (controller, condition, topology) cell: a batched rollout behind every leader of
    the condition. Module-level so the runner can ship it to workers; returns JSON-able data.
    The keyword arguments are the cell's key in the CellStore (``experiment`` only names it)."""
    from mixedplatoon.controllers.safety import SafetyFilter
    from mixedplatoon.engines import get_engine

    t0 = time.perf_counter()
    cond = Condition.from_dict(condition)
    leaders = cond.leader_profiles(n_leaders)
    params = cond.hdv_params(idm_preset(hdv))
    sim = get_engine(engine)
    if controller == HDV_REFERENCE:
        ctrl, topo = None, "1" * len(topology)
    else:
        ctrl, topo = make_controller(controller), topology
    rollout = sim(leaders, topo, ctrl, params, cond.simulation_options(seed))
    result = cell_metrics(rollout, ctrl.report if isinstance(ctrl, SafetyFilter) else None)
    result["leaders"] = list(leaders.ids)
    result["simulated_topology"] = topo
    result["wall_s"] = round(time.perf_counter() - t0, 3)
    return result


# ------------------------------------------------------------------------------ the suite
@dataclass
class Plan:
    controllers: tuple[str, ...]
    skipped: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def plan_controllers(controllers, safety: bool, skip_missing: bool = False) -> Plan:
    """Labels to run (with '+safety' variants when asked); a controller that cannot be built is
    an error, or with ``skip_missing`` skipped with why."""
    names = check_controllers(controllers)
    plan = Plan(())
    run: list[str] = []
    for n in names:
        base = n.removesuffix(SAFETY_SUFFIX)
        if base != HDV_REFERENCE:
            why = _probe(base)
            if why is not None and not skip_missing:
                raise RobustnessError(f"controller {base}: could not be built ({why}) "
                                      "(--skip-missing skips it with a note)")
            if why is not None:
                msg = (f"{base}: skipped, could not be built ({why})" if base not in
                       RL_CONTROLLERS else f"{base}: shipped RL modules not available, "
                       f"skipped ({why})")
                plan.skipped[base] = msg
                if msg not in plan.notes:
                    plan.notes.append(msg)
                continue
        labels = [n]
        if safety and base != HDV_REFERENCE and not n.endswith(SAFETY_SUFFIX):
            labels.append(n + SAFETY_SUFFIX)
        run += [x for x in labels if x not in run]
    if HDV_REFERENCE not in run:
        run.append(HDV_REFERENCE)
    plan.controllers = tuple(run)
    return plan


def _cell_key(controller, cond: Condition, topology, engine, hdv, n_leaders, seed) -> dict:
    return {"experiment": NAME, "controller": controller, "condition": cond.to_dict(),
            "topology": topology, "engine": engine, "hdv": hdv, "n_leaders": n_leaders,
            "seed": seed}


def build_cells(plan: Plan, conditions, topologies, engine: str, hdv: str, quick: bool,
                n_leaders: int | None, seed: int) -> list[dict]:
    cells = []
    for topo in topologies:
        for cond in conditions:
            for label in plan.controllers:
                if label == HDV_REFERENCE and not cond.affects_hdvs:
                    continue  # an all-HDV platoon is the same as nominal under CAV conditions
                if label != HDV_REFERENCE and cond.hdv_only and "1" not in topo:
                    continue  # an HDV shift does nothing to a platoon without HDVs
                n = n_leaders
                if label.removesuffix(SAFETY_SUFFIX) == "mpc" and cond.leaders == "heldout":
                    n = min(n or 10**9, MPC_LEADERS[quick])
                cells.append(_cell_key(label, cond, topo, engine, hdv, n, seed))
    return cells


TABLE_COLUMNS = ("topology", "condition", "controller", "n_platoons", "n_collided",
                 "min_gap_m", "min_time_gap_s", "cav_share_below_0_6", "last_dampening_ratio",
                 "dampening_ratio", "fuel_ml_per_s")


def _table(cells: list[dict], results: list[dict]) -> list[dict]:
    rows = []
    for key, res in zip(cells, results, strict=True):
        cond = key["condition"]
        row = {"topology": key["topology"], "condition": cond["name"],
               "family": cond["family"], "level": cond["level"], "unit": cond["unit"],
               "controller": key["controller"]}
        row.update({k: v for k, v in res.items() if k not in ("platoons", "leaders",
                                                               "collided_leaders", "safety")})
        row["collided_leaders"] = res["collided_leaders"]
        if "safety" in res:
            s = res["safety"]
            row["safety_interventions"] = s["interventions"]
            row["safety_unsafe_steps"] = s["unsafe_steps"]
        rows.append(row)
    return rows


def run(out_dir, *, quick: bool = False, controllers=None, conditions=None, safety: bool = False,
        topologies: Sequence[str] = TOPOLOGIES, engine: str = "internal", workers: int = 1,
        ray_address: str | None = None, max_leaders: int | None = None, seed: int = 0,
        hdv: str = "calibrated", figures: bool = True, progress: bool = False,
        skip_missing: bool = False) -> dict:
    """Run the robustness suite into ``out_dir``; returns the result dict (also metrics.json).

    Writes out_dir/metrics.json, robustness_table.csv (one row per topology, condition and
    controller), robustness_platoons.csv (one row per platoon), figures/*.png and resumable
    cells under out_dir/cells. quick: the quick conditions, QUICK_LEADERS held-out leaders.
    """
    from mixedplatoon.engines import check_engine
    from mixedplatoon.topology import parse_topology

    t0 = time.perf_counter()
    check_engine(engine)
    if hdv not in IDM_PRESETS:
        raise RobustnessError(f"unknown HDV preset {hdv!r}: use one of {', '.join(IDM_PRESETS)}")
    topologies = tuple("".join(map(str, parse_topology(t))) for t in topologies)
    if max_leaders is not None and int(max_leaders) < 1:
        raise RobustnessError(f"max_leaders must be >= 1, got {max_leaders}")
    n_leaders = int(max_leaders) if max_leaders is not None else (QUICK_LEADERS if quick
                                                                  else None)
    conds = select_conditions(conditions, quick)
    plan = plan_controllers(QUICK_CONTROLLERS if quick and controllers is None
                            else controllers, safety, skip_missing)
    if quick and controllers is None:
        plan.notes.append("quick run: mpc is left out of the default controllers (slow); "
                          "pass controllers=... / --controllers to include it")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cells = build_cells(plan, conds, topologies, engine, hdv, quick, n_leaders, seed)
    store = CellStore(out / "cells")
    results = run_tasks(run_cell, cells, workers=workers, ray_address=ray_address, store=store,
                        desc="robustness cells", progress=progress)
    rows = _table(cells, results)
    platoon_rows = [{"topology": k["topology"], "condition": k["condition"]["name"],
                     "controller": k["controller"], **p}
                    for k, r in zip(cells, results, strict=True) for p in r["platoons"]]
    notes = list(plan.notes)
    n_held = len(next((r["leaders"] for k, r in zip(cells, results, strict=True)
                       if k["condition"]["leaders"] == "heldout"
                       and k["controller"].removesuffix(SAFETY_SUFFIX) != "mpc"), []))
    notes.append(f"held-out NGSIM leaders of >= {HELDOUT_MIN_S:g} s: {n_held} per data-based "
                 "cell; the synthetic conditions have one leader each (n = 1)")
    if any(c.removesuffix(SAFETY_SUFFIX) == "mpc" for c in plan.controllers):
        notes.append(f"mpc runs on the first {MPC_LEADERS[quick]} held-out leader(s) only "
                     "(one OSQP solve per platoon, subsystem and step)")
    notes.append("collided platoons are counted (n_collided of n_platoons) and left out of "
                 "every other index; min gap / min time gap are the worst case over the "
                 "platoons that did not collide")
    if any(c.hdv_only for c in conds) and any("1" not in t for t in topologies):
        notes.append("HDV-shift conditions are not run for CAV controllers on platoons "
                     "without HDVs (they would equal nominal); the all-HDV reference is")
    notes.append(f"'{HDV_REFERENCE}': the same platoon with every follower an IDM HDV, run on "
                 "the conditions that act on HDVs or the leader")
    notes.append(f"hard-brake conditions: the HDVs' desired speed v0 is set to "
                 f"{SYNTH_HDV_V0_FACTOR:g} v_f = {SYNTH_HDV_V0_FACTOR * FREE_FLOW_SPEED_MPS:.1f} "
                 "m/s (the calibrated v0 is below v_f, so no IDM equilibrium at v_f exists); "
                 "other IDM parameters calibrated")
    if safety:
        notes.append("'+safety': the controller wrapped in controllers.safety.SafetyFilter "
                     "(margin 0.5 m); its no-collision guarantee assumes no lag, delay, noise "
                     "or loss, so those conditions test it outside its assumptions")
    result = {
        "title": TITLE, "experiment": NAME, "table": rows, "table_columns": list(TABLE_COLUMNS),
        "conditions": [c.to_dict() for c in conds], "topologies": list(topologies),
        "controllers": list(plan.controllers), "skipped": plan.skipped, "notes": notes,
        "engine": engine, "hdv": hdv, "quick": quick, "safety": safety, "seed": seed,
        "n_cells": len(cells), "figures": [], "comparisons": [],
    }
    atomic_write_text(out / "robustness_table.csv",
                      pd.DataFrame(rows).drop(columns=["collided_leaders"]).to_csv(index=False))
    atomic_write_text(out / "robustness_platoons.csv",
                      pd.DataFrame(platoon_rows).to_csv(index=False))
    result["files"] = {"table_csv": "robustness_table.csv",
                       "platoons_csv": "robustness_platoons.csv"}
    if figures:
        result["figures"] = make_figures(result, out / "figures")
    result["wall_s"] = round(time.perf_counter() - t0, 2)
    atomic_write_json(out / "metrics.json", json_safe(result))
    return result


# ------------------------------------------------------------------------------ figures
LINE_FAMILIES = (("lag", "actuator lag T_a (s)"), ("delay", "V2X delay (s)"),
                 ("loss", "packet loss (%)"), ("speed-noise", "speed noise std (m/s)"))


def _rows_of(result: Mapping, topology: str) -> list[dict]:
    return [r for r in result["table"] if r["topology"] == topology]


def _save(fig, path: Path) -> str:
    import matplotlib.pyplot as plt


    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path.name


def plot_heatmap(result: Mapping, topology: str, path: Path) -> str:
    """Controllers x conditions: colour = min time gap (non-collided platoons); text = min
    time gap and collided/n; a red frame marks any collision."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    rows = _rows_of(result, topology)
    conds = list(dict.fromkeys(r["condition"] for r in rows))
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    by = {(r["controller"], r["condition"]): r for r in rows}
    val = np.full((len(ctrls), len(conds)), np.nan)
    for (ci, c) in enumerate(ctrls):
        for (ki, k) in enumerate(conds):
            r = by.get((c, k))
            if r is not None and r["min_time_gap_s"] is not None:
                val[ci, ki] = r["min_time_gap_s"]
            elif r is not None and r["n_collided"] == r["n_platoons"]:
                val[ci, ki] = 0.0  # every platoon collided: the worst colour
    fig, ax = plt.subplots(figsize=(1.0 + 0.62 * len(conds), 1.4 + 0.42 * len(ctrls)),
                           constrained_layout=True)
    cmap = plt.get_cmap("RdYlGn").with_extremes(bad="#dddddd")
    im = ax.imshow(np.ma.masked_invalid(val), cmap=cmap, vmin=0.0, vmax=1.2, aspect="auto")
    for ci, c in enumerate(ctrls):
        for ki, k in enumerate(conds):
            r = by.get((c, k))
            if r is None:
                continue
            tg = "-" if r["min_time_gap_s"] is None else f"{r['min_time_gap_s']:.2f}"
            ax.text(ki, ci, f"{tg}\n{r['n_collided']}/{r['n_platoons']}", ha="center",
                    va="center", fontsize=6)
            if r["n_collided"]:
                ax.add_patch(Rectangle((ki - 0.5, ci - 0.5), 1, 1, fill=False, ec="red", lw=1.5))
    ax.set_xticks(range(len(conds)), conds, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(ctrls)), ctrls, fontsize=7)
    fig.colorbar(im, ax=ax, label="min time gap (s), non-collided platoons", shrink=0.8)
    ax.set_title(f"topology {topology}: min time gap (s) / collided of n (red frame: "
                 "collision)", fontsize=9)
    return _save(fig, path)


def plot_family_lines(result: Mapping, topology: str, path: Path) -> str:
    """DR of the last vehicle vs the level of lag, delay, loss and speed noise (level 0 =
    nominal); x marks a level where some platoon collided (the DR is then over the others)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = _rows_of(result, topology)
    nominal = {r["controller"]: r for r in rows if r["condition"] == "nominal"}
    fams = [(f, lab) for f, lab in LINE_FAMILIES if any(r["family"] == f for r in rows)]
    fig, axes = plt.subplots(1, max(len(fams), 1), figsize=(3.6 * max(len(fams), 1), 3.4),
                             constrained_layout=True, squeeze=False)
    ctrls = [c for c in dict.fromkeys(r["controller"] for r in rows) if c != HDV_REFERENCE]
    colours = plt.get_cmap("tab20")  # base controller: dark shade; its '+safety': light
    bases = list(dict.fromkeys(c.removesuffix(SAFETY_SUFFIX) for c in ctrls))
    for ax, (fam, lab) in zip(axes[0], fams, strict=False):
        for c in ctrls:
            pts = [(0.0, nominal[c])] if c in nominal else []
            pts += sorted(((r["level"], r) for r in rows
                           if r["family"] == fam and r["controller"] == c), key=lambda p: p[0])
            xs = [x for x, r in pts if r["last_dampening_ratio"] is not None]
            ys = [r["last_dampening_ratio"] for _, r in pts if r["last_dampening_ratio"]
                  is not None]
            style = "--" if c.endswith(SAFETY_SUFFIX) else "-"
            colour = colours((2 * bases.index(c.removesuffix(SAFETY_SUFFIX))
                              + c.endswith(SAFETY_SUFFIX)) % 20)
            ax.plot(xs, ys, style, marker="o", ms=3, color=colour, label=c)
            bad = [(x, r["last_dampening_ratio"] if r["last_dampening_ratio"] is not None
                    else 0.0) for x, r in pts if r["n_collided"]]
            if bad:
                ax.plot([p[0] for p in bad], [p[1] for p in bad], "x", color="red", ms=8, mew=2)
        ax.axhline(1.0, color="grey", lw=0.8, ls=":")
        ax.set_xlabel(lab)
        ax.set_ylabel("dampening ratio, last vehicle")
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.suptitle(f"topology {topology}: DR of the last vehicle (red x: some platoon collided)",
                 fontsize=9)
    return _save(fig, path)


def make_figures(result: Mapping, fig_dir: Path) -> list[str]:
    out = []
    for topo in result["topologies"]:
        out.append("figures/" + plot_heatmap(result, topo, fig_dir / f"heatmap_{topo}.png"))
        if any(r["family"] in dict(LINE_FAMILIES) for r in _rows_of(result, topo)):
            out.append("figures/" + plot_family_lines(result, topo,
                                                      fig_dir / f"dr_lines_{topo}.png"))
    return out


# ------------------------------------------------------------------------------ text output
def _f(x, fmt: str = ".3f") -> str:
    return "-" if x is None else format(x, fmt)


def table_rows_text(result: Mapping) -> list[list[str]]:
    head = ["topology", "condition", "controller", "collided", "min gap m", "min TG s",
            "CAV<0.6s", "DR last", "DR mean", "fuel ml/s"]
    body = [head]
    for r in result["table"]:
        body.append([r["topology"], r["condition"], r["controller"],
                     f"{r['n_collided']}/{r['n_platoons']}", _f(r["min_gap_m"], ".2f"),
                     _f(r["min_time_gap_s"], ".2f"),
                     "-" if r["cav_share_below_0_6"] is None
                     else f"{100 * r['cav_share_below_0_6']:.1f}%",
                     _f(r["last_dampening_ratio"]), _f(r["dampening_ratio"]),
                     _f(r["fuel_ml_per_s"])])
    return body


def format_table(result: Mapping) -> str:
    """The whole table as aligned plain text (what the CLI prints)."""
    body = table_rows_text(result)
    widths = [max(len(row[i]) for row in body) for i in range(len(body[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip()
                     for row in body)


def summary_markdown(result: Mapping, full: bool = True) -> str:
    """Markdown for the report: notes, then per topology a pivot (controller x condition:
    collided/n and min time gap), and with ``full`` the long table."""
    lines = [f"## {result.get('title', TITLE)}", ""]
    for n in result.get("notes", []):
        lines.append(f"- {n}")
    lines.append("")
    for topo in result["topologies"]:
        rows = _rows_of(result, topo)
        conds = list(dict.fromkeys(r["condition"] for r in rows))
        ctrls = list(dict.fromkeys(r["controller"] for r in rows))
        by = {(r["controller"], r["condition"]): r for r in rows}
        lines += [f"### Topology {topo}: collided/n, min time gap (s), DR last vehicle", "",
                  "| controller | " + " | ".join(conds) + " |",
                  "|---|" + "---|" * len(conds)]
        for c in ctrls:
            cells = []
            for k in conds:
                r = by.get((c, k))
                cells.append("" if r is None else
                             f"{r['n_collided']}/{r['n_platoons']} {_f(r['min_time_gap_s'], '.2f')}"
                             f" {_f(r['last_dampening_ratio'], '.2f')}")
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
        lines.append("")
    if full:
        body = table_rows_text(result)
        lines += ["### Full table", "", "| " + " | ".join(body[0]) + " |",
                  "|" + "---|" * len(body[0])]
        lines += ["| " + " | ".join(row) + " |" for row in body[1:]]
        lines.append("")
    figs = result.get("figures", [])
    if figs:
        lines += [f"![{Path(f).stem}]({f})" for f in figs] + [""]
    return "\n".join(lines)
