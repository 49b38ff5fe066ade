"""The SUMO scenario of a batch of platoons: one straight single-lane road per platoon
(netconvert, cached per process), vehicle types mapped from the project's models, the routes with
every vehicle inserted at its exact initial state, and SUMO's command-line options."""

from __future__ import annotations

import subprocess
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from mixedplatoon.engines.sumo.discovery import binary_path
from mixedplatoon.physics.idm import IDMParams
from mixedplatoon.physics.rollout_types import SimulationOptions
from mixedplatoon.units import VEHICLE_LENGTH_M

CAR_FOLLOW_MODELS = ("IDM", "Krauss")
LANE_SPEED_MPS = 100.0  # road speed limit: above any desired speed, so it never binds
# HDVs' physical top speed in SUMO: above v0, so an HDV may start faster than its desired speed
SUMO_HDV_MAX_SPEED_MPS = 90.0
ROAD_MARGIN_M = 200.0  # road beyond the leader's last position
REAR_MARGIN_M = 10.0 + VEHICLE_LENGTH_M  # road behind the last follower's initial front bumper
LEADER_REPLAY_TOL_M = 2e-12  # a leader further than this (+ 4 ulp) from its data position after
#                              a step is put back there by moveTo


def xml_float(x: float) -> str:
    """A float as XML text that parses back to the same double."""
    return repr(float(x))


def _write_network(directory: Path, n_platoons: int, length_m: float) -> Path:
    """B parallel, unconnected single-lane straight edges e{b} of ``length_m`` metres."""
    nodes = ["<nodes>"]
    edges = ["<edges>"]
    for b in range(n_platoons):
        y = 20.0 * b
        nodes.append(f'  <node id="a{b}" x="0" y="{y}"/>')
        nodes.append(f'  <node id="z{b}" x="{xml_float(length_m)}" y="{y}"/>')
        edges.append(
            f'  <edge id="e{b}" from="a{b}" to="z{b}" numLanes="1" '
            f'speed="{xml_float(LANE_SPEED_MPS)}"/>'
        )
    (directory / "road.nod.xml").write_text("\n".join(nodes + ["</nodes>"]) + "\n")
    (directory / "road.edg.xml").write_text("\n".join(edges + ["</edges>"]) + "\n")
    net = directory / "road.net.xml"
    cmd = [
        binary_path("netconvert"),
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


def road_network(n_platoons: int, min_length_m: float) -> Path:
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


def vtype_xml(type_id: str, model: str, attrs: dict) -> str:
    text = " ".join(
        f"{k}={quoteattr(v if isinstance(v, str) else xml_float(v))}" for k, v in attrs.items()
    )
    return f'  <vType id="{type_id}" carFollowModel="{model}" {text}/>'


def hdv_vtype_attrs(p: dict, model: str, opts: SimulationOptions) -> dict:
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


def check_hdv_bounds(hdv: IDMParams, model: str, opts: SimulationOptions) -> None:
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


def sumo_options(net: Path, routes: Path, dt_s: float, seed: int,
                 extra: Sequence[str] = ()) -> list[str]:
    """SUMO's command line for the scenario: the ballistic update, collisions only warned,
    no teleports, and ``extra`` options last."""
    return [
        "-n", str(net), "-r", str(routes),
        "--begin", "0",
        "--step-length", xml_float(dt_s),
        "--step-method.ballistic", "true",
        "--collision.action", "warn",
        "--collision.mingap-factor", "0",
        "--time-to-teleport", "-1",
        # an HDV may start above its desired speed (no IDM equilibrium there, see
        # physics.equilibrium): a warning, not a refusal, for that departure speed
        "--ignore-route-errors", "true",
        "--no-step-log", "true",
        "--no-warnings", "true",
        "--seed", str(int(seed)),
        *extra,
    ]
