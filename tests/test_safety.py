"""Safety filter: the discrete bound against brute-force braking scenarios, and closed-loop
rollouts behind adversarial leaders with deliberately aggressive inner controllers."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mixedplatoon.controllers.linear import ConstantTimeGap, MilanesACC
from mixedplatoon.controllers.safety import (
    SafetyFilter,
    UnsafeStateError,
    braking_distance,
    safe_acceleration_bound,
    safety_value,
)
from mixedplatoon.engines.internal import simulate
from mixedplatoon.physics.idm import SETA_LANE2_QUICKFIT, IDMParams
from mixedplatoon.physics.kinematics import ballistic_step, bound_acceleration
from mixedplatoon.physics.rollout import LeaderProfiles, Observation
from mixedplatoon.units import ACCEL_MAX_MPS2, ACCEL_MIN_MPS2, DT_S

B_DEC = -ACCEL_MIN_MPS2
# HDVs: the set-A fit with a desired speed above every test leader (an equilibrium must exist)
HDV = IDMParams(45.0, *list(SETA_LANE2_QUICKFIT.__dict__.values())[1:])
H = DT_S


# ---------------------------------------------------------------- independent scalar reference
def _brake_scalar(x, v, decel, accel=None):
    """One simulator step of a scalar vehicle with kinematics.py (bounds + ballistic update)."""
    a = -decel if accel is None else accel
    a = bound_acceleration(np.array(v), a, H, a_min=-decel)
    x2, v2, _ = ballistic_step(np.array(x), np.array(v), a, H)
    return float(x2), float(v2)


def _scenario_min_gap(gap, v, vp, first_accel, decel_pred=B_DEC):
    """Smallest sampled gap when the CAV applies first_accel for one step, then brakes at a_min,
    while the vehicle ahead brakes at decel_pred from now on (stepped with kinematics.py)."""
    xf, xp = 0.0, gap
    gaps = []
    xf, v = _brake_scalar(xf, v, B_DEC, first_accel)
    xp, vp = _brake_scalar(xp, vp, decel_pred)
    gaps.append(xp - xf)
    for _ in range(5000):
        if v == 0.0 and vp == 0.0:
            break
        xf, v = _brake_scalar(xf, v, B_DEC)
        xp, vp = _brake_scalar(xp, vp, decel_pred)
        gaps.append(xp - xf)
    return min(gaps)


def _brute_braking_distance(v, decel=B_DEC):
    x = 0.0
    while v > 0.0:
        x, v = _brake_scalar(x, v, decel)
    return x


@pytest.mark.parametrize("v", [0.0, 0.05, B_DEC * H, 0.4, 1.0, 7.77, 33.0])
def test_braking_distance_matches_stepping(v):
    assert braking_distance(v) == pytest.approx(_brute_braking_distance(v), abs=1e-9)
    # between the continuous distance and that plus b h^2 / 8
    assert v * v / (2 * B_DEC) - 1e-12 <= braking_distance(v) <= v * v / (2 * B_DEC) + (
        B_DEC * H * H / 8 + 1e-12
    )


def test_braking_distance_by_hand():
    # 1 m/s at b = 3.9624: two full steps (1 -> 0.60376 -> 0.20752), then 0.20752 -> 0
    full = (1.0 + 0.60376) * 0.05 + (0.60376 + 0.20752) * 0.05
    assert braking_distance(1.0) == pytest.approx(full + 0.20752 * 0.05, abs=1e-12)


speeds = st.floats(0.0, 40.0)
gaps = st.floats(0.0, 80.0)


@settings(max_examples=300, deadline=None)
@given(gap=gaps, v=speeds, vp=speeds, m=st.floats(0.05, 3.0), extra=st.floats(0.0, 4.0))
def test_bound_is_safe_and_tight(gap, v, vp, m, extra):
    """Inside the safe set, a* keeps every future worst-case gap >= m, and is exactly tight:
    when it binds, the worst-case minimum gap equals m (so a larger command would break it)."""
    bp = B_DEC + extra
    val = float(safety_value(gap, v, vp, B_DEC, bp))
    # the closed-form safety value is the brute-force minimum gap under full braking
    assert val == pytest.approx(min(gap, _scenario_min_gap(gap, v, vp, -B_DEC, bp)), abs=1e-9)
    if val < m:
        return
    a_star = float(safe_acceleration_bound(gap, v, vp, m, B_DEC, bp))
    strongest = max(ACCEL_MIN_MPS2, -v / H)
    assert a_star >= strongest - 1e-9  # a_min is always admissible inside the safe set
    a_cmd = min(a_star, ACCEL_MAX_MPS2)
    assert _scenario_min_gap(gap, v, vp, a_cmd, bp) >= m - 1e-6
    if strongest + 1e-6 < a_star < ACCEL_MAX_MPS2:
        assert _scenario_min_gap(gap, v, vp, a_star, bp) == pytest.approx(m, abs=1e-6)
        assert _scenario_min_gap(gap, v, vp, a_star + 1e-3, bp) < m


def test_safety_value_is_brute_force_minimum():
    rng = np.random.default_rng(3)
    for _ in range(200):
        g, v, vp = rng.uniform(0, 50), rng.uniform(0, 35), rng.uniform(0, 35)
        brute = min(g, _scenario_min_gap(g, v, vp, -B_DEC))
        assert float(safety_value(g, v, vp)) == pytest.approx(brute, abs=1e-9)


# ------------------------------------------------------------------------- adversarial leaders
def _leaders(rng, kind: str, n: int, steps: int) -> LeaderProfiles:
    """n leader speed profiles whose per-step acceleration stays in [a_min, a_max]."""
    a = np.empty((n, steps - 1))
    v0 = rng.uniform(0.0, 38.0, n)
    if kind == "piecewise":
        for b in range(n):
            t = 0
            while t < steps - 1:
                seg = int(rng.integers(1, 40))
                if rng.random() < 0.5:
                    val = rng.choice([ACCEL_MIN_MPS2, ACCEL_MAX_MPS2])
                else:
                    val = rng.uniform(ACCEL_MIN_MPS2, ACCEL_MAX_MPS2)
                a[b, t : t + seg] = val
                t += seg
    elif kind == "hardstop":
        v0 = rng.uniform(20.0, 38.0, n)
        a[:] = 0.0
        start = rng.integers(0, steps // 3, n)
        for b in range(n):
            a[b, start[b] :] = ACCEL_MIN_MPS2
    elif kind == "stopgo":
        for b in range(n):
            t = 0
            while t < steps - 1:
                go = int(rng.integers(10, 60))
                a[b, t : t + go] = ACCEL_MAX_MPS2 * rng.uniform(0.3, 1.0)
                t += go
                stop = int(rng.integers(10, 80))
                a[b, t : t + stop] = ACCEL_MIN_MPS2
                t += stop
    else:
        raise ValueError(kind)
    speed = np.empty((n, steps))
    speed[:, 0] = v0
    for t in range(steps - 1):
        speed[:, t + 1] = np.clip(speed[:, t] + a[:, t] * H, 0.0, 40.0)
    return LeaderProfiles.from_speeds(list(speed))


class FullThrottle:
    """A deliberately bad controller: always a_max."""

    name = "full-throttle"

    def reset(self, n_platoons, topology):
        return None

    def __call__(self, obs):
        return np.full_like(obs.speed, ACCEL_MAX_MPS2)


class RandomAccel:
    """Uniform random commands in [a_min, a_max] (seeded), occasionally NaN-free extremes."""

    name = "random"

    def __init__(self, seed=0):
        self.seed = seed

    def reset(self, n_platoons, topology):
        self.rng = np.random.default_rng(self.seed)

    def __call__(self, obs):
        return self.rng.uniform(ACCEL_MIN_MPS2, ACCEL_MAX_MPS2, obs.speed.shape)


def _aggressive_ctg():
    """Stiff on spacing, almost undamped on relative speed: overshoots and closes in fast."""
    return ConstantTimeGap(spacing_gain=1.0, speed_gain=0.05, name="ctg-aggressive")


INNER = {
    "full-throttle": FullThrottle,
    "random": RandomAccel,
    "ctg-aggressive": _aggressive_ctg,
    "ctg": ConstantTimeGap,
    "acc": MilanesACC,
}
TOPOLOGIES = ["0", "00000", "010", "1001", "00100", "0000000"]


def _cav_gaps(rollout):
    cav = np.array([t == 0 for t in rollout.topology])
    return rollout.gap[:, :, 1:][:, :, cav]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    kind=st.sampled_from(["piecewise", "hardstop", "stopgo"]),
    topology=st.sampled_from(TOPOLOGIES),
    inner=st.sampled_from(sorted(INNER)),
    margin=st.sampled_from([0.05, 0.5, 1.5]),  # < the 1.83 m standstill gap
)
def test_no_collision_with_filter(seed, kind, topology, inner, margin):
    rng = np.random.default_rng(seed)
    leaders = _leaders(rng, kind, 24, 300)
    filt = SafetyFilter(INNER[inner](), min_gap_m=margin, on_unsafe="raise")
    out = simulate(leaders, topology, filt, HDV)
    gaps = _cav_gaps(out)
    assert gaps.min() >= margin - 1e-6, (inner, kind, topology, gaps.min())
    if "1" not in topology:
        assert np.all(out.collision_step < 0)
    rep = filt.report
    assert rep.n_unsafe == 0 and rep.steps == 299
    assert rep.min_value_m[:, 1:][:, np.array([t == "0" for t in topology])].min() >= margin - 1e-6


@pytest.mark.parametrize(
    ("inner", "kind"),
    [
        ("full-throttle", "stopgo"),
        ("random", "stopgo"),
        ("ctg-aggressive", "stopgo"),
        ("ctg-aggressive", "piecewise"),
        ("ctg", "hardstop"),  # even the default ctg cannot follow an a_min stop at 1 s gap
    ],
)
def test_collisions_happen_without_filter(inner, kind):
    """The same scenarios without the filter do collide (so the test above can fail)."""
    rng = np.random.default_rng(11)
    leaders = _leaders(rng, kind, 24, 300)
    raw = simulate(leaders, "00000", INNER[inner](), HDV)
    assert np.sum(raw.collision_step >= 0) >= 3
    filt = SafetyFilter(INNER[inner]())
    safe = simulate(leaders, "00000", filt, HDV)
    assert np.all(safe.collision_step < 0) and filt.report.n_interventions > 0
    assert safe.gap[:, :, 1:].min() >= filt.min_gap_m - 1e-6


def test_filter_is_transparent_when_far_from_the_boundary():
    """Behind a smooth leader at equilibrium, ctg is never limited: same trajectory."""
    t = np.arange(600) * H
    leaders = LeaderProfiles.from_speeds([12 + 1.5 * np.sin(0.3 * t)])
    plain = simulate(leaders, "00000", ConstantTimeGap(), HDV)
    filt = SafetyFilter(ConstantTimeGap())
    safe = simulate(leaders, "00000", filt, HDV)
    np.testing.assert_array_equal(plain.position, safe.position)
    assert filt.report.n_interventions == 0


def test_leader_braking_harder_than_assumed():
    """A data leader braking at -8 m/s^2 breaks the default assumption (b_p = 3.96): the filter
    finds unsafe states only once the leader brakes, and commands a_min. Told the capacity, the
    initial equilibrium is outside the (larger) safe set: it reports that at step 0, drops back
    at a_min until safe, and then keeps the margin through the stop."""
    v = np.maximum(30.0 - 8.0 * H * np.maximum(np.arange(500) - 300, 0), 0.0)
    leaders = LeaderProfiles.from_speeds([v])
    filt = SafetyFilter(FullThrottle(), min_gap_m=0.5)
    out = simulate(leaders, "00", filt, HDV)
    rep = filt.report
    assert rep.unsafe[0, 1] > 0 and rep.first_unsafe_step[0, 1] > 300
    assert rep.unsafe[0, 2] == 0  # vehicle 2 follows a simulated CAV: the assumption holds
    informed = SafetyFilter(FullThrottle(), min_gap_m=0.5, leader_decel_mps2=8.0)
    out = simulate(leaders, "00", informed, HDV)
    rep = informed.report
    n_bad = int(rep.unsafe[0, 1])
    assert rep.first_unsafe_step[0, 1] == 0 and 0 < n_bad < 300
    assert rep.unsafe[0, 2] == 0 and np.all(out.collision_step < 0)
    assert out.gap[0, n_bad:, 1:].min() >= 0.5 - 1e-6


def _obs(gap, speed, pred_speed):
    b = len(gap)
    pos = np.stack([np.asarray(gap) + 4.572, np.zeros(b)], 1)
    spd = np.stack([pred_speed, speed], 1).astype(float)
    nan = np.full(b, np.nan)
    g = np.stack([nan, gap], 1)
    sp = np.stack([nan, np.asarray(gap) + 4.572], 1)
    dv = np.stack([nan, spd[:, 0] - spd[:, 1]], 1)
    dd = np.stack([nan, sp[:, 1] - (spd[:, 1] + 6.4008)], 1)
    return Observation(7, pos, spd, np.zeros((b, 2)), sp, g, dv, dd)


def test_unsafe_initial_state_commands_a_min_and_reports():
    filt = SafetyFilter(FullThrottle())
    filt.reset(3, (0,))
    # row 0: 2 m behind a stopped car at 20 m/s (unsafe); row 1: far away; row 2: HDV-free
    cmd = filt(_obs([2.0, 200.0, 30.0], [20.0, 20.0, 10.0], [0.0, 20.0, 10.0]))
    assert cmd[0, 1] == ACCEL_MIN_MPS2
    assert cmd[1, 1] == ACCEL_MAX_MPS2 and cmd[2, 1] == ACCEL_MAX_MPS2
    rep = filt.report
    assert rep.unsafe[:, 1].tolist() == [1, 0, 0] and rep.first_unsafe_step[0, 1] == 7
    with pytest.raises(UnsafeStateError, match="platoon 0, vehicle 1"):
        strict = SafetyFilter(FullThrottle(), on_unsafe="raise")
        strict.reset(3, (0,))
        strict(_obs([2.0, 200.0, 30.0], [20.0, 20.0, 10.0], [0.0, 20.0, 10.0]))
    with pytest.warns(RuntimeWarning, match="outside the safe set"):
        loud = SafetyFilter(FullThrottle(), on_unsafe="warn")
        loud.reset(3, (0,))
        loud(_obs([2.0, 200.0, 30.0], [20.0, 20.0, 10.0], [0.0, 20.0, 10.0]))


def test_nonfinite_inner_command_becomes_a_min():
    class Broken(FullThrottle):
        def __call__(self, obs):
            a = super().__call__(obs)
            a[0, 1] = np.nan
            return a

    filt = SafetyFilter(Broken())
    filt.reset(2, (0,))
    cmd = filt(_obs([50.0, 50.0], [10.0, 10.0], [10.0, 10.0]))
    assert cmd[0, 1] == ACCEL_MIN_MPS2 and np.isfinite(cmd).all()
    assert filt.report.nonfinite[0, 1] == 1 and filt.report.to_dict()["nonfinite_commands"] == 1


def test_hdv_columns_are_untouched():
    filt = SafetyFilter(FullThrottle())
    filt.reset(1, (1,))
    cmd = filt(_obs([1.0], [20.0], [0.0]))
    assert cmd[0, 1] == ACCEL_MAX_MPS2 and filt.report.n_unsafe == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"min_gap_m": 0.0}, "min_gap_m must be > 0"),
        ({"min_gap_m": float("nan")}, "min_gap_m"),
        ({"a_min_mps2": 1.0}, "a_min_mps2 must be < 0"),
        ({"a_max_mps2": 0.0}, "a_max_mps2 must be > 0"),
        ({"dt_s": 0.0}, "dt_s must be > 0"),
        ({"leader_decel_mps2": 2.0}, "leader_decel_mps2 = 2.0 must be >= -a_min"),
        ({"on_unsafe": "ignore"}, "on_unsafe"),
    ],
)
def test_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SafetyFilter(ConstantTimeGap(), **kwargs)


def test_bad_inner_and_shapes():
    with pytest.raises(TypeError, match="needs a Controller"):
        SafetyFilter(object())
    filt = SafetyFilter(FullThrottle())
    with pytest.raises(RuntimeError, match="reset"):
        _ = filt.report
    filt.reset(2, (0, 0))
    with pytest.raises(ValueError, match="reset\\(\\) was called for"):
        filt(_obs([5.0], [1.0], [1.0]))
