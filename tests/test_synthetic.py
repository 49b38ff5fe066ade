"""Synthetic leaders: shapes, kinematic consistency, parameters and errors."""

from __future__ import annotations

import numpy as np
import pytest

from mixedplatoon.data.model import DataError, leader_profiles
from mixedplatoon.data.synthetic import SyntheticSpecError, parse_spec, synthetic_leader
from mixedplatoon.physics.rollout import LeaderProfiles
from mixedplatoon.units import ACCEL_MIN_MPS2, DT_S


def _check_kinematics(track):
    v, a, x = track.speed_mps, track.accel_mps2, track.position_m
    assert np.all(v >= 0)
    np.testing.assert_allclose(a[:-1], np.diff(v) / DT_S, atol=1e-12)
    assert a[-1] == 0.0
    np.testing.assert_allclose(np.diff(x), (v[1:] + v[:-1]) * DT_S / 2, atol=1e-12)


@pytest.mark.parametrize("spec", ["synthetic:brake", "synthetic:sine", "synthetic:stopgo",
                                  "synthetic:brake?low=0", "synthetic:sine?noise=0.3"])
def test_profiles_are_kinematically_consistent(spec):
    (p,) = synthetic_leader(spec, duration_s=40.0)
    assert p.n_samples == 401 and p.duration_s == pytest.approx(40.0)
    assert p.followers == () and p.source == "synthetic"
    _check_kinematics(p.leader)
    # The simulator's own builder gives the same arrays from the speeds.
    lp = leader_profiles([p])
    ref = LeaderProfiles.from_speeds([p.leader.speed_mps])
    np.testing.assert_allclose(lp.accel_mps2, ref.accel_mps2, atol=1e-12)
    np.testing.assert_allclose(lp.position_m, ref.position_m, atol=1e-9)


def test_brake_shape():
    (p,) = synthetic_leader("synthetic:brake", duration_s=60.0)
    v, a = p.leader.speed_mps, p.leader.accel_mps2
    assert v[0] == 15.0 and v.min() == pytest.approx(5.0) and v[-1] == pytest.approx(15.0)
    # hard brake at a_min = -13 ft/s^2 from t = 10 s: 10 / 3.9624 = 2.52 s of braking
    assert a.min() == pytest.approx(ACCEL_MIN_MPS2)
    assert np.all(a >= ACCEL_MIN_MPS2 - 1e-12)
    assert np.all(a[:100] == 0.0)
    assert np.count_nonzero(a < -1.0) in (25, 26)
    # recovery at 1 m/s^2 after a 5 s hold
    assert a.max() == pytest.approx(1.0)
    (stop,) = synthetic_leader("synthetic:brake?low=0&hold=3", duration_s=60.0)
    assert stop.leader.speed_mps.min() == 0.0
    assert stop.id == "synthetic:brake?hold=3&low=0"


def test_sine_parameters_by_query_and_keyword():
    (p,) = synthetic_leader("synthetic:sine?period=20&amplitude=3&speed=10&cruise=0",
                            duration_s=40.0)
    v = p.leader.speed_mps
    t = np.arange(401) * DT_S
    np.testing.assert_allclose(v, 10 + 3 * np.sin(2 * np.pi * t / 20), atol=1e-12)
    (q,) = synthetic_leader("synthetic:sine?period=20", duration_s=40.0, period=10.0, cruise=0)
    np.testing.assert_allclose(q.leader.speed_mps[:101],
                               12 + 3 * np.sin(2 * np.pi * t[:101] / 10), atol=1e-12)
    kind, params = parse_spec("synthetic:sine?amplitude=2")
    assert kind == "sine" and params["amplitude"] == 2.0 and params["period"] == 20.0


def test_stopgo_repeats_stops():
    (p,) = synthetic_leader("synthetic:stopgo", duration_s=90.0)
    v = p.leader.speed_mps
    stopped = v == 0.0
    starts = np.flatnonzero(stopped[1:] & ~stopped[:-1])
    # cycle = 5 s cruise + 5 s brake + 3 s hold + 10 s accelerate = 23 s -> stops at 10, 33, 56, 79
    assert len(starts) == 4
    assert (starts[1] - starts[0]) * DT_S == pytest.approx(23.0, abs=0.11)


def test_noise_is_seeded():
    a = synthetic_leader("synthetic:sine?noise=0.5", seed=3)[0].leader.speed_mps
    b = synthetic_leader("synthetic:sine?noise=0.5", seed=3)[0].leader.speed_mps
    c = synthetic_leader("synthetic:sine?noise=0.5", seed=4)[0].leader.speed_mps
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize(
    "spec, match",
    [
        ("synthetic:wobble", "unknown synthetic leader 'wobble'"),
        ("synthetic:sine?periode=3", "unknown parameter 'periode'"),
        ("synthetic:sine?period=abc", "period='abc' is not a number"),
        ("synthetic:sine?amplitude=20", "amplitude=20"),
        ("synthetic:sine?period=2&amplitude=3", "peak acceleration"),
        ("synthetic:brake?decel=9", "decel=9"),
        ("synthetic:brake?low=20", "low=20"),
        ("synthetic:stopgo?noise=-1", "noise=-1"),
        ("brake", "not a synthetic spec"),
    ],
)
def test_bad_specs_raise_clear_errors(spec, match):
    with pytest.raises(SyntheticSpecError, match=match) as info:
        synthetic_leader(spec)
    assert isinstance(info.value, DataError)


def test_bad_duration():
    with pytest.raises(SyntheticSpecError, match="duration_s"):
        synthetic_leader("synthetic:brake", duration_s=0.0)
