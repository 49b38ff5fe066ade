"""Vehicle lengths from the data to the gaps and the initial equilibrium.

Expected values are computed by hand from the definitions: positions are front bumpers, the
bumper gap is x_pred - l_pred - x, the paper's policy keeps a 6 ft (21 ft - 15 ft) standstill
bumper gap, IDM's equilibrium gap is (s0 + v T) / sqrt(1 - (v / v0)^4).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
import pytest

from mixedplatoon.controllers.linear import ConstantTimeGap, MilanesACC
from mixedplatoon.controllers.milanes import SumoACC, SumoCACC, sumo_dynamic_margin
from mixedplatoon.data import load_any, resolve_leaders
from mixedplatoon.data.model import leader_profiles
from mixedplatoon.engines import get_engine
from mixedplatoon.engines.internal import simulate
from mixedplatoon.physics.equilibrium import InitialStateNote, idm_initial_gap_m
from mixedplatoon.physics.idm import SETA_LANE2_QUICKFIT as IDM
from mixedplatoon.physics.rollout import LeaderProfiles

FT = 0.3048
L_V = 15 * FT
STANDSTILL_GAP = 6 * FT  # l_i - l_v
SPEED = 12.0


def idm_gap(v: float) -> float:
    return (0.5 + v * 1.49) / math.sqrt(1 - (v / 17.1) ** 4)


def _engines():
    out = ["internal"]
    try:
        import libsumo  # noqa: F401
        out.append("sumo")
    except ImportError:
        pass
    return out


@pytest.mark.parametrize("engine", _engines())
@pytest.mark.parametrize("leader_length", [2.5, L_V, 23.0])
def test_leader_length_gives_a_collision_free_start_at_equilibrium(engine, leader_length):
    leaders = LeaderProfiles.from_speeds([np.full(300, SPEED)], lengths_m=[leader_length])
    r = get_engine(engine)(leaders, "0110", ConstantTimeGap(), IDM)
    # step 0: CAV 1 at the policy gap behind the leader whatever its length, HDVs at IDM's
    gap0 = r.gap[0, 0, 1:]
    expected = [SPEED + STANDSTILL_GAP, idm_gap(SPEED), idm_gap(SPEED), SPEED + STANDSTILL_GAP]
    np.testing.assert_allclose(gap0, expected, rtol=0, atol=1e-6)
    assert r.position[0, 0, 0] - r.position[0, 0, 1] == pytest.approx(
        SPEED + STANDSTILL_GAP + leader_length)
    # an equilibrium: nothing moves relative to the leader, no collision
    assert r.collision_step[0] == -1
    assert np.max(np.abs(r.accel[0, :-1, 1:])) < 1e-6
    np.testing.assert_allclose(r.gap[0, -1, 1:], expected, atol=1e-5)


def test_behind_a_truck_the_spacing_error_is_zero_and_the_gap_counts_its_length():
    leaders = LeaderProfiles.from_speeds([np.full(5, 3.0)], lengths_m=[23.0])
    seen = []

    class Probe(ConstantTimeGap):
        def __call__(self, obs):
            seen.append((obs.gap[0, 1], obs.dd[0, 1], obs.spacing[0, 1]))
            return super().__call__(obs)

    r = simulate(leaders, "0", Probe(), IDM)
    gap, dd, spacing = seen[0]
    assert gap == pytest.approx(3.0 + STANDSTILL_GAP)
    assert spacing == pytest.approx(3.0 + STANDSTILL_GAP + 23.0)
    assert dd == pytest.approx(0.0, abs=1e-12)
    assert r.collision_step[0] == -1


def test_standard_length_is_bit_identical_to_the_papers_policy():
    """With l_pred = l_v the length correction is exactly 0: d0 = v tau* + l_i, dd = d - d0."""
    v = np.array([0.0, 7.3, 12.0, 31.7])
    leaders = LeaderProfiles.from_speeds([np.full(3, x) for x in v])
    seen = []

    class Probe(ConstantTimeGap):
        def __call__(self, obs):
            seen.append(obs.dd[:, 1].copy())
            return super().__call__(obs)

    r = simulate(leaders, "0", Probe(), IDM)
    spacing0 = r.position[:, 0, 0] - r.position[:, 0, 1]
    assert np.array_equal(spacing0, leaders.position_m[:, 0] - (
        leaders.position_m[:, 0] - (v * 1.0 + 21 * FT)))
    assert np.array_equal(seen[0], spacing0 - (v * 1.0 + 21 * FT))


@pytest.mark.parametrize("controller, gap", [
    (MilanesACC(), lambda v: 2.0 + 1.0 * v),
    (SumoACC(), lambda v: 2.5 + 1.0 * v + float(sumo_dynamic_margin(v))),
    (SumoACC(spacing="paper"), lambda v: v + STANDSTILL_GAP),
])
def test_each_cav_starts_at_its_own_controllers_equilibrium(controller, gap):
    for v in (5.0, 20.0, 30.0):
        leaders = LeaderProfiles.from_speeds([np.full(200, v)], lengths_m=[23.0])
        r = simulate(leaders, "00", controller, IDM)
        np.testing.assert_allclose(r.gap[0, 0, 1:], gap(v), atol=1e-9)
        assert np.max(np.abs(r.accel[0, :-1, 1:])) < 1e-6  # it holds there
        assert r.collision_step[0] == -1


def test_cacc_equilibrium_depends_on_the_predecessor():
    v = 20.0
    leaders = LeaderProfiles.from_speeds([np.full(200, v)])
    gaps = SumoCACC().equilibrium_gap_m(np.full((1, 3), v), (0, 0, 1))
    # CAV 1 behind the data leader: embedded ACC (1.0 s); CAV 2 behind a CAV: CACC (0.6 s)
    assert gaps[0, 0] == pytest.approx(2.5 + v + float(sumo_dynamic_margin(v)))
    assert gaps[0, 1] == pytest.approx(2.5 + 0.6 * v)
    r = simulate(leaders, "00", SumoCACC(), IDM)
    assert np.max(np.abs(r.accel[0, :-1, 1:])) < 1e-6 and r.collision_step[0] == -1


def test_all_cav_platoon_above_the_idm_desired_speed_needs_no_idm_equilibrium():
    """Topology 00 behind a 20 m/s leader; IDM's v0 (17.1 m/s) is irrelevant."""
    leaders = LeaderProfiles.from_speeds([np.full(100, 20.0)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no note either: no HDV has a fallback
        r = simulate(leaders, "00", ConstantTimeGap(), IDM)
    assert r.extras["notes"] == []
    np.testing.assert_allclose(r.gap[0, 0, 1:], 20.0 + STANDSTILL_GAP)


def test_hdv_without_equilibrium_gets_the_documented_fallback_and_a_note():
    leaders = LeaderProfiles.from_speeds([np.full(100, 20.0)])
    with pytest.warns(InitialStateNote, match="no equilibrium"):
        r = simulate(leaders, "01", ConstantTimeGap(), IDM)
    assert r.gap[0, 0, 2] == pytest.approx(0.5 + 20.0 * 1.49)  # s0 + v T
    assert len(r.extras["notes"]) == 1 and "desired speed 17.10" in r.extras["notes"][0]
    assert r.collision_step[0] == -1
    gap, fallback = idm_initial_gap_m(np.array([10.0, 17.1, 25.0]), IDM)
    assert fallback.tolist() == [False, True, True]
    assert gap[0] == pytest.approx(idm_gap(10.0))


def test_synthetic_brake_at_20_mps_simulates_with_an_all_cav_platoon():
    lead = resolve_leaders("synthetic:brake?speed=20")[0]
    r = simulate(leader_profiles([lead]), "00", SumoACC(), IDM)
    assert r.collision_step[0] == -1


# ----------------------------------------------------------------- lengths through the loaders
def _plain(path, leader_length=None, n=300, v=10.0):
    t = np.arange(n) * 0.1
    cols = {"time_s": t, "leader_position_m": 100 + v * t, "leader_speed_mps": np.full(n, v)}
    if leader_length is not None:
        cols["leader_length_m"] = np.full(n, leader_length)
    pd.DataFrame(cols).to_csv(path, index=False)
    return path


def test_plain_csv_length_is_optional_and_reaches_the_simulation(tmp_path):
    short = load_any(_plain(tmp_path / "short.csv"))[0]
    assert short.leader.length_m == pytest.approx(L_V)  # default when the column is absent
    truck = load_any(_plain(tmp_path / "truck.csv", leader_length=22.6))[0]
    lp = leader_profiles([truck])
    assert lp.length_m[0] == pytest.approx(22.6)
    r = simulate(lp, "0", ConstantTimeGap(), IDM)
    assert r.gap[0, 0, 1] == pytest.approx(10.0 + STANDSTILL_GAP)
    assert r.collision_step[0] == -1


def test_set_b_leader_length_in_feet_reaches_the_gap(tmp_path):
    n = 400
    t = 100 + np.arange(n) * 0.1
    v_ft = 30.0
    df = pd.DataFrame({
        "t": t, "x_leader": 300 + v_ft * (t - t[0]), "v_leader": v_ft, "a_leader": 0.0,
        "x_follower": 200 + v_ft * (t - t[0]), "v_follower": v_ft, "a_follower": 0.0,
        "leader_length": 74.1,  # a 22.6 m bus, in feet
        "spacing": 100 - 74.1, "dv": 0.0,
    })
    df.to_csv(tmp_path / "pair_f10_l9_00001.csv", index=False)
    p = load_any(tmp_path)[0]
    assert p.leader.length_m == pytest.approx(74.1 * FT)
    r = simulate(leader_profiles([p]), "0", ConstantTimeGap(), IDM)
    assert r.gap[0, 0, 1] == pytest.approx(v_ft * FT + STANDSTILL_GAP)
    assert r.collision_step[0] == -1


def test_raw_ngsim_v_length_reaches_the_leader(tmp_path):
    rows = []
    for f in range(200):
        # vehicle 2 (a 75 ft truck) leads vehicle 1 (a 15 ft car), 10 ft/s, 120 ft apart
        rows.append((2, f, 0, 0, 6.0, 500 + f, 0, 0, 75.0, 8, 3, 10.0, 0, 2, 0, 1, 0, 0))
        rows.append((1, f, 0, 0, 6.0, 380 + f, 0, 0, 15.0, 6, 2, 10.0, 0, 2, 2, 0, 120, 12))
    from mixedplatoon.data.raw_ngsim import RAW_COLUMNS

    pd.DataFrame(rows, columns=RAW_COLUMNS).to_csv(tmp_path / "raw.csv", index=False)
    from mixedplatoon.data.raw_ngsim import load_raw_ngsim

    p = load_raw_ngsim(tmp_path / "raw.csv", cars_only=False)[0]
    assert p.leader.length_m == pytest.approx(75.0 * FT)
    assert p.followers[0].length_m == pytest.approx(15.0 * FT)


def test_gipps_above_its_desired_speed_starts_at_its_equilibrium_at_v():
    from mixedplatoon.physics.hdv import GippsParams

    p = GippsParams(desired_speed_mps=20.0, max_accel_mps2=1.7, comfort_decel_mps2=3.0,
                    leader_decel_estimate_mps2=3.5, min_gap_m=2.0, reaction_time_s=1.0)
    leaders = LeaderProfiles.from_speeds([np.full(50, 25.0)])
    with pytest.warns(InitialStateNote, match="Gipps desired speed 20.00"):
        r = simulate(leaders, "1", None, p)
    # s0 + 1.5 V tau + V^2 (1/b - 1/b_hat) / 2 at V = 20 m/s
    assert r.gap[0, 0, 1] == pytest.approx(2.0 + 30.0 + 200.0 * (1 / 3.0 - 1 / 3.5))
    assert r.collision_step[0] == -1


def test_fvd_above_v1_plus_v2_starts_at_its_top_equilibrium_and_slows_down():
    from mixedplatoon.physics.hdv import FVDParams

    p = FVDParams(speed_offset_mps=7.0, speed_amplitude_mps=8.0, gap_scale_per_m=0.12,
                  gap_offset=1.5, sensitivity_per_s=0.5, relative_speed_gain_per_s=0.4)
    leaders = LeaderProfiles.from_speeds([np.full(200, 16.0)])  # V1 + V2 = 15 m/s
    with pytest.warns(InitialStateNote, match=r"FVD top equilibrium speed V1 \+ 0.99 V2 14.92"):
        r = simulate(leaders, "1", None, p)
    # hand-computed: V(s) = 7 + 0.99 * 8 = 14.92 m/s at s = (artanh(0.99) + 1.5) / 0.12
    assert r.gap[0, 0, 1] == pytest.approx((math.atanh(0.99) + 1.5) / 0.12)
    # no gap holds 16 m/s: the gap opens for good (V(s) -> V1 + V2 = 15) and the speed relaxes
    # to kappa (15 - v) + lambda (16 - v) = 0, v = (0.5 * 15 + 0.4 * 16) / 0.9
    assert r.speed[0, -1, 1] == pytest.approx((0.5 * 15 + 0.4 * 16) / 0.9, rel=1e-3)
    assert np.all(np.diff(r.gap[0, 1:, 1]) > 0)
    assert r.collision_step[0] == -1
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # below V1 + 0.99 V2: a true equilibrium, no note
        r = simulate(LeaderProfiles.from_speeds([np.full(50, 12.0)]), "1", None, p)
    assert r.gap[0, 0, 1] == pytest.approx((math.atanh(5.0 / 8.0) + 1.5) / 0.12)
    assert np.allclose(r.speed[0, :, 1], 12.0)


# ----------------------------------------------------------------- the two reported commands
def test_simulate_all_cav_behind_a_20_mps_synthetic_leader(tmp_path):
    from click.testing import CliRunner

    from mixedplatoon.cli import main

    r = CliRunner().invoke(main, ["simulate", "--topology", "00", "--leader",
                                  "synthetic:brake?speed=20", "--out", str(tmp_path / "s"),
                                  "--no-figures"])
    assert r.exit_code == 0, r.output
    assert "no collision" in r.output


def test_evaluate_module_1_behind_a_20_mps_synthetic_leader(tmp_path):
    from click.testing import CliRunner

    from mixedplatoon.cli import main

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InitialStateNote)  # HDV baselines start above v0
        r = CliRunner().invoke(main, ["evaluate", "--module", "1", "--leaders",
                                      "synthetic:brake?speed=20", "--out", str(tmp_path / "e")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "e" / "metrics.json").is_file()


def test_mpc_holds_the_policy_gap_behind_a_truck():
    """The MPC's cost measures dd against the length-aware policy too: behind a 23 m leader at
    constant speed it stays at the equilibrium it starts in."""
    from mixedplatoon.controllers.mpc import MPCController

    leaders = LeaderProfiles.from_speeds([np.full(60, 10.0)], lengths_m=[23.0])
    r = simulate(leaders, "00", MPCController(), IDM)
    assert r.collision_step[0] == -1
    np.testing.assert_allclose(r.gap[0, :, 1:], 10.0 + STANDSTILL_GAP, atol=1e-3)


def test_control_efficiency_cost_is_zero_at_equilibrium_behind_any_leader_length():
    """Eq. 8's spacing term uses the same length-aware policy: a platoon holding equilibrium
    behind a 2.5 m or a 23 m leader costs nothing, as behind a 4.572 m one."""
    from mixedplatoon.metrics import evaluate

    for length in (2.5, L_V, 23.0):
        leaders = LeaderProfiles.from_speeds([np.full(100, SPEED)], lengths_m=[length])
        m = evaluate(simulate(leaders, "00", ConstantTimeGap(), IDM))
        cav = m.vehicles[m.vehicles["role"] == "cav"]
        np.testing.assert_allclose(cav["control_efficiency_cost"], 0.0, atol=1e-12)


@pytest.mark.parametrize("leader_length", [2.5, L_V, 23.0])
def test_module_env_starts_at_the_policy_gap_behind_any_leader_length(leader_length):
    """The training environment uses the same lengths: CAV 1 at v + 6 ft behind the leader's
    rear bumper, dd = 0, and a zero action keeps it there without collision."""
    from mixedplatoon.env.core import ModuleCore
    from mixedplatoon.env.reward import RewardConfig

    leaders = LeaderProfiles.from_speeds([np.full(400, 20.0)], lengths_m=[leader_length])
    core = ModuleCore(3, leaders, reward=RewardConfig(energy_weight=0.0), episode_steps=50)
    core.reset(seeds=[1])
    gap, dv, dd = core.relative_state()
    np.testing.assert_allclose(gap, 20.0 + STANDSTILL_GAP, atol=1e-9)
    np.testing.assert_allclose(dd, 0.0, atol=1e-9)
    for _ in range(20):
        _, _, term, _, _ = core.step(np.zeros((1, 3)))
        assert not term[0]
    np.testing.assert_allclose(core.relative_state()[0], 20.0 + STANDSTILL_GAP, atol=1e-9)
