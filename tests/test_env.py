"""Module environment: reward (hand-computed), penalties, observation, episodes, check_env."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mixedplatoon.env  # noqa: F401  (registers the ids)
from mixedplatoon.env.core import ModuleCore
from mixedplatoon.env.leaders import LeaderError, synthetic_profiles
from mixedplatoon.env.module_env import ModuleEnv
from mixedplatoon.env.observation import (
    ObservationError,
    module_observation,
    observation_from_platoon,
    observation_size,
)
from mixedplatoon.env.reward import (
    RewardConfig,
    RewardError,
    dampening_ratio,
    original_reward,
    running_cost_ft,
    safety_penalties,
    stability_penalty,
)
from mixedplatoon.physics.rollout import LeaderProfiles

FT = 0.3048
K_ACC = [[-7.73452, 0.22946, -0.00561, 9.773e-05], [0.02799, 0.0068, -0.00077221, 8.38e-06],
         [-0.0002228, -4.402e-05, 7.90e-07, 8.17e-07], [1.09e-06, 4.80e-08, 3.27e-08, -7.79e-09]]
K_DEC = [[-7.73452, -0.01799, -0.00427, 0.00018829], [0.02804, 0.00772, 0.00083744, -3.387e-05],
         [-0.00021988, -5.219e-05, -7.44e-06, 2.77e-07],
         [1.08e-06, 2.47e-07, 4.87e-08, 3.79e-10]]


def fuel_by_hand(v_mps, a_mps2):
    """VT-Micro straight from docs/spec.md §11 (km/h, km/h/s, L/s -> ml/s), scalar loops."""
    v, a = v_mps * 3.6, a_mps2 * 3.6
    k = K_ACC if a_mps2 >= 0 else K_DEC
    return 1000 * math.exp(sum(k[i][j] * v**i * a**j for i in range(4) for j in range(4)))


def constant_leader(speed=15.0, n=400):
    return LeaderProfiles.from_speeds([np.full(n, speed)])


def test_running_cost_in_feet_by_hand():
    # dd = 1 m = 3.28084 ft -> l = 3.28084^2 = 10.7639 ft^2
    assert running_cost_ft(1.0, 0.0, 0.0) == pytest.approx(3.28084**2, rel=1e-6)
    # 1 ft, 1 ft/s, 1 ft/s^2 -> 1 + 0.5 + 0.5
    assert running_cost_ft(FT, FT, FT) == pytest.approx(2.0, rel=1e-12)


def test_original_reward_paper_and_v2_by_hand():
    v, a = 15.0, 2 * FT
    l_hand = 1.0 + 0.5 * 4 + 0.5 * 4  # dd 1 ft, dv 2 ft/s, a 2 ft/s^2
    paper = original_reward(np.array([[FT]]), np.array([[2 * FT]]), np.array([[v]]),
                            np.array([[a]]), RewardConfig("paper", energy_weight=2.5))
    assert paper[0, 0] == pytest.approx(math.exp(-(l_hand + 2.5 * fuel_by_hand(v, a))), rel=1e-9)
    v2 = original_reward(FT, 2 * FT, v, a, RewardConfig("v2", energy_weight=2.5))
    excess = fuel_by_hand(v, a) - fuel_by_hand(v, 0.0)
    assert v2 == pytest.approx(math.exp(-(l_hand + 2.5 * excess)), rel=1e-9)
    zero_f = original_reward(FT, 2 * FT, v, a, RewardConfig("paper", energy_weight=0.0))
    assert zero_f == pytest.approx(math.exp(-l_hand), rel=1e-12)
    scaled = original_reward(FT, 2 * FT, v, a, RewardConfig("v2", exponent_scale=10.0))
    assert scaled == pytest.approx(math.exp(-(l_hand + 2.5 * excess) / 10.0), rel=1e-9)
    # docs/spec.md §6's probe: at 8 m/s the paper reward prefers braking to accelerating.
    r = [float(original_reward(0.0, 0.0, 8.0, a, RewardConfig("paper"))) for a in (0, 0.3, -0.3)]
    assert r[0] == pytest.approx(0.124, abs=2e-3)
    assert r[1] == pytest.approx(0.028, abs=2e-3)
    assert r[2] == pytest.approx(0.104, abs=2e-3)


def test_v3_reward_by_hand():
    from mixedplatoon.env.reward import module_reward

    v, a = 15.0, 2 * FT
    l_hand = 1.0 + 0.5 * 4 + 0.5 * 4  # dd 1 ft, dv 2 ft/s, a 2 ft/s^2
    excess = fuel_by_hand(v, a) - fuel_by_hand(v, 0.0)
    cfg = RewardConfig("v3", energy_weight=2.5)
    gap = 0.7 * v  # time gap 0.7 s: inside the barrier (0.8 s), above g_t (no G)
    r = module_reward(np.array([[FT]]), np.array([[2 * FT]]), np.array([[gap]]),
                      np.array([[v]]), np.array([[v]]), np.array([[a]]), np.zeros((1, 1)),
                      np.zeros((1, 1)), np.array([False]), cfg)
    hand = (math.exp(-(l_hand + 2.5 * excess)) - 0.05 * l_hand - 0.5 * a * a
            - 0.05 * 2.5 * excess - 1.0 * ((0.8 - 0.7) / 0.2) ** 2)
    assert r[0, 0] == pytest.approx(hand, rel=1e-9)
    far = module_reward(np.array([[FT]]), np.array([[2 * FT]]), np.array([[2 * v]]),
                        np.array([[v]]), np.array([[v]]), np.array([[a]]), np.zeros((1, 1)),
                        np.zeros((1, 1)), np.array([False]), cfg)
    assert far[0, 0] == pytest.approx(hand + 0.25, rel=1e-9)  # no barrier at 2 s
    with pytest.raises(RewardError, match="barrier_time_gap_s"):
        RewardConfig("v3", barrier_time_gap_s=0.5)


def test_residual_action_env_applies_ctgff_prior():
    from mixedplatoon.module.spec import ActionSpec, ModuleSpec, ObservationLayout

    law = ActionSpec("residual-ctgff", 0.2, 0.6, 0.4, residual_bound=2.0)
    env = ModuleEnv(k=2, leaders=constant_leader(15.0), episode_steps=50, reward_variant="v3",
                    spec=ModuleSpec(2, ObservationLayout("v2"), law))
    assert env.action_space.low.tolist() == [-2.0, -2.0]
    env.reset(seed=0)
    core = env.core
    core.x[0, 1] -= 1.0  # CAV 1 one metre further back: dd_1 = +1 m, dd_2 = -1 m, dv = 0
    _, _, _, _, info = env.step(np.array([0.5, 0.0], dtype=np.float32))
    # prior: 0.2 dd + 0.6 dv + 0.4 a_pred (0): +0.2 for CAV 1 (+ residual 0.5), -0.2 for CAV 2
    np.testing.assert_allclose(info["accel"], [0.2 + 0.5, -0.2], atol=1e-12)


def test_dampening_ratio_guard_and_values():
    ratio, ok = dampening_ratio(np.array([0.0, 4.0, 1.0, 2.0]), np.array([0.0, 1.0, 0.0, 2.0]))
    assert ratio[0] == 1.0 and not ok[0]  # 0/0: ratio 1, check skipped
    assert ratio[1] == pytest.approx(2.0) and ok[1]
    assert np.isinf(ratio[2]) and ok[2]  # leader still, CAV moving: unstable
    assert ratio[3] == pytest.approx(1.0)
    cfg = RewardConfig()
    pen = stability_penalty(np.array([0.0, 4.0, 1.0, 2.0]), np.array([0.0, 1.0, 0.0, 2.0]),
                            np.array([True, True, True, True]), cfg)
    np.testing.assert_array_equal(pen, [0.0, -0.1, -0.1, 0.0])  # ratio exactly 1 does not fire
    none_due = stability_penalty(np.array([4.0]), np.array([1.0]), np.array([False]), cfg)
    assert none_due[0] == 0.0


def test_time_gap_and_speed_penalties():
    cfg = RewardConfig()
    gap = np.array([5.0, 6.0, 0.1, 50.0, 50.0])
    v = np.array([10.0, 10.0, 0.0, 38.0, 37.0])
    np.testing.assert_allclose(safety_penalties(gap, v, cfg), [-0.05, 0.0, 0.0, -0.05, 0.0])
    both = safety_penalties(np.array([1.0]), np.array([40.0]), cfg)
    assert both[0] == pytest.approx(-0.1)


def _penalty_diffs(actions, leaders, check="window", steps=120):
    """Per-CAV reward with S = -0.1 minus the same run with S = 0: isolates the S term."""
    out = []
    for s in (-0.1, 0.0):
        core = ModuleCore(1, leaders, reward=RewardConfig(string_penalty=s, stability_check=check),
                          episode_steps=steps)
        core.reset(seeds=[0])
        rows = [core.step(np.array([[a]]))[4]["reward_per_cav"][0, 0] for a in actions]
        out.append(np.array(rows))
    return out[0] - out[1]


def test_string_penalty_fires_at_window_end_only():
    acts = np.full(110, 0.1)
    diff = _penalty_diffs(acts, constant_leader())  # leader never accelerates: ratio inf
    fired = np.flatnonzero(diff)
    np.testing.assert_array_equal(fired, [49, 99])  # after steps 50 and 100 (n_d = 50)
    np.testing.assert_allclose(diff[fired], -0.1)
    quiet = _penalty_diffs(np.zeros(110), constant_leader())  # 0/0 guard: skipped
    assert not np.any(quiet)
    trailing = _penalty_diffs(acts, constant_leader(), check="trailing")
    assert np.flatnonzero(trailing)[0] == 49 and np.all(trailing[49:] == -0.1)


def test_string_penalty_compares_with_the_module_leader():
    n = 400
    t = np.arange(n) * 0.1
    lead = LeaderProfiles.from_speeds([15 + np.sin(2 * np.pi * t / 10)])  # |a0| ~ 0.63
    calm = _penalty_diffs(np.full(110, 0.01), lead)
    assert not np.any(calm)
    wild = _penalty_diffs(np.where(np.arange(110) % 2 == 0, 2.0, -2.0), lead)
    assert np.flatnonzero(wild).tolist() == [49, 99]


def test_equilibrium_start_and_zero_action_keeps_it():
    core = ModuleCore(3, constant_leader(20.0), reward=RewardConfig(energy_weight=0.0),
                      episode_steps=50)
    obs = core.reset(seeds=[1])
    gap, dv, dd = core.relative_state()
    np.testing.assert_allclose(dd, 0.0, atol=1e-12)
    np.testing.assert_allclose(dv, 0.0)
    np.testing.assert_allclose(gap, 20.0 + 6.4008 - 4.572)
    assert obs.shape == (1, 12)
    _, r, term, trunc, _ = core.step(np.zeros((1, 3)))
    assert r[0] == pytest.approx(3.0) and not term[0] and not trunc[0]  # F = 0: exp(0) per CAV


def test_collision_ends_episode():
    speeds = np.concatenate([np.full(20, 10.0), np.maximum(0, 10 - 0.39 * np.arange(1, 60)),
                             np.zeros(100)])
    env = ModuleEnv(k=1, leaders=LeaderProfiles.from_speeds([speeds]), episode_steps=170)
    env.reset(seed=0)
    for _ in range(170):
        _, _, term, trunc, info = env.step(np.array([3.9], dtype=np.float32))
        if term:
            break
    assert term and not trunc and info["collision"]
    assert env.core.t[0] < 60  # full throttle into a braking leader collides early
    assert env.core.relative_state()[0][0, 0] <= 0.0
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))


def test_segment_end_truncates():
    env = ModuleEnv(k=2, leaders=constant_leader(), episode_steps=30)
    env.reset(seed=5)
    for i in range(30):
        _, _, term, trunc, info = env.step(np.zeros(2, np.float32))
        assert term is False
        assert trunc is (i == 29)
    assert info["episode"]["l"] == 30


@pytest.mark.parametrize("k", [1, 5])
def test_check_env_passes(k):
    env = gym.make("mixedplatoon/Module-v0", k=k, leaders=synthetic_profiles(3, 300),
                   reward_variant="v2", obs_variant="v2")
    check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.shape == (observation_size(k, "v2"),)
    assert env.action_space.shape == (k,)


def test_module_observation_layout_and_platoon_adapter():
    from mixedplatoon.physics.observe import observe_platoon
    from mixedplatoon.topology import Subsystem

    pos = np.array([[100.0, 80.0, 55.0, 30.0]])
    spd = np.array([[10.0, 11.0, 9.0, 8.0]])
    acc = np.array([[0.5, 0.1, -0.2, 0.3]])
    lengths = np.array([[np.nan, 4.0, 4.572, 4.572]])
    po = observe_platoon(pos, spd, acc, lengths)
    sub = Subsystem(leader=1, cavs=(2, 3))
    got = observation_from_platoon(po, sub, "v2")
    gap2 = 80.0 - 55.0 - 4.572
    dd2 = 25.0 - (9.0 + 6.4008)
    assert got.shape == (1, 4 * 2 + 1 + 2)
    np.testing.assert_allclose(got[0, :4], [9 / 30, gap2 / 30, 2 / 5, dd2 / 10], rtol=1e-6)
    np.testing.assert_allclose(got[0, 8], 0.1 / 3.9624, rtol=1e-6)  # module leader = vehicle 1
    np.testing.assert_allclose(got[0, 9:], np.array([-0.2, 0.3]) / 3.9624, rtol=1e-6)
    paper = observation_from_platoon(po, sub, "paper")
    np.testing.assert_array_equal(paper, got[:, :8])
    with pytest.raises(ObservationError, match="variant"):
        module_observation(spd, spd, spd, spd, variant="nope")
    with pytest.raises(ObservationError, match="prev_action"):
        module_observation(spd, spd, spd, spd, variant="v2")


def test_bad_settings_raise_clear_errors():
    with pytest.raises(RewardError, match="reward variant"):
        RewardConfig(variant="v9")
    with pytest.raises(RewardError, match="exponent_scale"):
        RewardConfig(exponent_scale=0.0)
    with pytest.raises(ValueError, match="module size"):
        ModuleCore(6, constant_leader())
    with pytest.raises(LeaderError, match="219 samples"):
        ModuleCore(1, constant_leader(n=100))
    core = ModuleCore(1, constant_leader())
    core.reset(seeds=[0])
    with pytest.raises(ValueError, match="finite"):
        core.step(np.array([[np.nan]]))
