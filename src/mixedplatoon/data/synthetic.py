"""Synthetic leader trajectories: 'synthetic:brake', 'synthetic:sine', 'synthetic:stopgo'.

A spec is ``synthetic:<kind>`` with optional parameters in query style,
``synthetic:sine?period=20&amplitude=3``; keyword arguments of ``synthetic_leader`` override the
query. Each profile is a speed series on the 0.1 s grid; acceleration is diff(speed) / dt
(accel[t] takes speed[t] to speed[t+1], the last sample holds 0) and position is the ballistic
integral x[t+1] = x[t] + (v[t] + v[t+1]) dt / 2, exactly as LeaderProfiles.from_speeds builds
them, so a synthetic leader obeys the simulator's kinematics. See docs/simulate.md.
"""

from __future__ import annotations

from typing import Any
from urllib.parse import parse_qsl

import numpy as np

from mixedplatoon.data.model import DataError, FieldPlatoon, VehicleTrack
from mixedplatoon.units import ACCEL_MAX_MPS2, ACCEL_MIN_MPS2, DT_S, VEHICLE_LENGTH_M

PREFIX = "synthetic:"

# kind -> {parameter: default}. Speeds m/s, accelerations m/s^2 (magnitudes), times s.
DEFAULTS: dict[str, dict[str, float]] = {
    # cruise, brake hard at |a_min| down to `low` (0 = stop), hold, recover at `accel`.
    "brake": {"speed": 15.0, "low": 5.0, "decel": -ACCEL_MIN_MPS2, "accel": 1.0,
              "cruise": 10.0, "hold": 5.0, "noise": 0.0},
    # v(t) = speed + amplitude sin(2 pi (t - cruise) / period) after `cruise` s at `speed`.
    "sine": {"speed": 12.0, "amplitude": 3.0, "period": 20.0, "cruise": 5.0, "noise": 0.0},
    # repeated stop-and-go: cruise at `speed`, brake at `decel` to `low`, hold, accelerate back.
    "stopgo": {"speed": 10.0, "low": 0.0, "decel": 2.0, "accel": 1.0, "cruise": 5.0,
               "hold": 3.0, "noise": 0.0},
}
KINDS = tuple(DEFAULTS)
DEFAULT_DURATION_S = 60.0


class SyntheticSpecError(DataError):
    """A synthetic leader spec that cannot be built (names the spec, parameter and value)."""


def is_synthetic(spec: str) -> bool:
    return isinstance(spec, str) and spec.strip().lower().startswith(PREFIX)


def parse_spec(spec: str, **overrides: Any) -> tuple[str, dict[str, float]]:
    """'synthetic:sine?period=20' -> ('sine', {all parameters with defaults filled in})."""
    if not is_synthetic(spec):
        raise SyntheticSpecError(f"{spec!r} is not a synthetic spec (write e.g. 'synthetic:brake')")
    body = spec.strip()[len(PREFIX):]
    kind, _, query = body.partition("?")
    kind = kind.strip().lower()
    if kind not in DEFAULTS:
        raise SyntheticSpecError(
            f"{spec!r}: unknown synthetic leader {kind!r}; use one of {', '.join(KINDS)}"
        )
    params = dict(DEFAULTS[kind])
    given = parse_qsl(query, keep_blank_values=True, strict_parsing=False) if query else []
    for name, value in list(given) + [(k, v) for k, v in overrides.items() if v is not None]:
        if name not in params:
            raise SyntheticSpecError(
                f"{spec!r}: unknown parameter {name!r} for synthetic:{kind}; "
                f"known: {', '.join(sorted(params))}"
            )
        try:
            number = float(value)
        except (TypeError, ValueError) as exc:
            raise SyntheticSpecError(
                f"{spec!r}: parameter {name}={value!r} is not a number"
            ) from exc
        if not np.isfinite(number):
            raise SyntheticSpecError(f"{spec!r}: parameter {name}={value!r} must be finite")
        params[name] = number
    return kind, params


def _check(spec: str, cond: bool, message: str) -> None:
    if not cond:
        raise SyntheticSpecError(f"{spec!r}: {message}")


def _check_speed_drop(spec: str, p: dict) -> None:
    """A drop from ``speed`` to ``low`` at ``decel`` and back at ``accel`` (brake, stopgo)."""
    _check(spec, p["speed"] > 0, f"speed={p['speed']} must be > 0")
    _check(spec, 0 <= p["low"] < p["speed"], f"low={p['low']} must be in [0, speed)")
    for name in ("decel", "accel"):
        _check(spec, 0 < p[name] <= ACCEL_MAX_MPS2 + 1e-12,
               f"{name}={p[name]} must be in (0, {ACCEL_MAX_MPS2:.4f}] m/s^2")


def _piecewise(knots_t: list[float], knots_v: list[float], time_s: np.ndarray) -> np.ndarray:
    return np.interp(time_s, np.asarray(knots_t), np.asarray(knots_v))


def _brake_speed(spec: str, p: dict, time_s: np.ndarray) -> np.ndarray:
    _check_speed_drop(spec, p)
    _check(spec, p["cruise"] >= 0 and p["hold"] >= 0, "cruise and hold must be >= 0 s")
    t0 = p["cruise"]
    t1 = t0 + (p["speed"] - p["low"]) / p["decel"]
    t2 = t1 + p["hold"]
    t3 = t2 + (p["speed"] - p["low"]) / p["accel"]
    end = max(t3, float(time_s[-1])) + 1.0
    return _piecewise([0, t0, t1, t2, t3, end],
                      [p["speed"], p["speed"], p["low"], p["low"], p["speed"], p["speed"]], time_s)


def _sine_speed(spec: str, p: dict, time_s: np.ndarray) -> np.ndarray:
    _check(spec, p["period"] > 0, f"period={p['period']} must be > 0 s")
    _check(spec, 0 <= p["amplitude"] <= p["speed"],
           f"amplitude={p['amplitude']} must be in [0, speed={p['speed']}] (speed stays >= 0)")
    peak = p["amplitude"] * 2 * np.pi / p["period"]
    _check(spec, peak <= ACCEL_MAX_MPS2,
           f"peak acceleration amplitude*2*pi/period = {peak:.3f} m/s^2 exceeds "
           f"{ACCEL_MAX_MPS2:.4f}; lengthen the period or lower the amplitude")
    phase = np.maximum(time_s - p["cruise"], 0.0)
    return p["speed"] + p["amplitude"] * np.sin(2 * np.pi * phase / p["period"])


def _stopgo_speed(spec: str, p: dict, time_s: np.ndarray) -> np.ndarray:
    _check_speed_drop(spec, p)
    _check(spec, p["cruise"] > 0 and p["hold"] >= 0, "cruise must be > 0 s and hold >= 0 s")
    drop = p["speed"] - p["low"]
    knots_t, knots_v = [0.0], [p["speed"]]
    t = 0.0
    while t <= time_s[-1]:
        for dur, v in ((p["cruise"], p["speed"]), (drop / p["decel"], p["low"]),
                       (p["hold"], p["low"]), (drop / p["accel"], p["speed"])):
            t += dur
            knots_t.append(t)
            knots_v.append(v)
    return _piecewise(knots_t, knots_v, time_s)


_BUILDERS = {"brake": _brake_speed, "sine": _sine_speed, "stopgo": _stopgo_speed}


def _add_noise(speed: np.ndarray, std: float, seed: int, dt: float) -> np.ndarray:
    """Integrate seeded Gaussian acceleration jitter, keeping bounds and v >= 0."""
    if std <= 0:
        return speed
    rng = np.random.default_rng(seed)
    base_a = np.diff(speed) / dt
    jitter = rng.normal(0.0, std, size=base_a.shape)
    out = np.empty_like(speed)
    out[0] = speed[0]
    for k in range(len(base_a)):  # one series of a few hundred samples; not a hot path
        a = np.clip(base_a[k] + jitter[k], ACCEL_MIN_MPS2, ACCEL_MAX_MPS2)
        out[k + 1] = max(0.0, out[k] + a * dt)
    return out


def synthetic_leader(
    spec: str,
    duration_s: float = DEFAULT_DURATION_S,
    seed: int = 0,
    dt_s: float = DT_S,
    **params: Any,
) -> list[FieldPlatoon]:
    """One leader-only FieldPlatoon built from a synthetic spec (see the module doc).

    ``params`` override the spec's query parameters (e.g. ``period=20``). ``seed`` drives the
    optional ``noise`` (std of an acceleration jitter, m/s^2); without noise the profile is
    deterministic and the seed has no effect.
    """
    kind, p = parse_spec(spec, **params)
    if not (np.isfinite(duration_s) and duration_s >= dt_s):
        raise SyntheticSpecError(f"{spec!r}: duration_s={duration_s} must be >= {dt_s} s")
    _check(spec, p["noise"] >= 0, f"noise={p['noise']} must be >= 0")
    n = int(round(duration_s / dt_s)) + 1
    time_s = np.arange(n) * dt_s
    speed = _add_noise(_BUILDERS[kind](spec, p, time_s), p["noise"], seed, dt_s)
    accel = np.zeros(n)
    accel[:-1] = np.diff(speed) / dt_s
    position = np.concatenate([[0.0], np.cumsum((speed[1:] + speed[:-1]) * (0.5 * dt_s))])
    query = "&".join(f"{k}={p[k]:g}" for k in sorted(p) if p[k] != DEFAULTS[kind][k])
    ident = f"synthetic:{kind}" + (f"?{query}" if query else "")
    track = VehicleTrack(
        vehicle_id="leader", position_m=position, speed_mps=speed, accel_mps2=accel,
        length_m=VEHICLE_LENGTH_M,
    )
    return [FieldPlatoon(id=ident, source="synthetic", vehicles=(track,), dt_s=dt_s)]
