"""The V2X option (module.v2x): the broadcast of the nearest connected vehicle ahead of the
subsystem leader. Hand-computed block values in the training env and in a simulated mixed
platoon (through the CAV channel's delay), no look-ahead, one code path for env and
simulation, named errors where no connected vehicle ahead exists, deterministic training."""


import numpy as np
import pytest

from mixedplatoon.baselines import write_linear_module
from mixedplatoon.controllers.rl import ModuleController, load_numpy_policy
from mixedplatoon.data.model import FieldPlatoon, VehicleTrack
from mixedplatoon.engines.internal import simulate
from mixedplatoon.env.core import ModuleCore
from mixedplatoon.env.leaders import LeaderPool, connected_pool, synthetic_profiles
from mixedplatoon.env.randomization import DomainRandomization
from mixedplatoon.module.decision import compile_decision
from mixedplatoon.module.spec import ActionSpec, ModuleSpec, ObservationLayout
from mixedplatoon.module.v2x import RecordedAhead, V2XError, connected_vehicle_ahead
from mixedplatoon.physics.idm import IDMParams
from mixedplatoon.physics.rollout import LeaderProfiles, Observation, SimulationOptions
from mixedplatoon.topology import Subsystem
from mixedplatoon.train.presets import get_preset
from mixedplatoon.units import ACCEL_MAX_MPS2, DT_S

SPEC = ModuleSpec(1, ObservationLayout("accels", extra=("v2x_ahead",)), ActionSpec())
N_BASE = 4 + 1 + 1  # 'accels' columns of M_1


def _profiles(speeds, x0, ids):
    return LeaderProfiles.from_speeds(speeds, initial_positions_m=x0, ids=ids)


def _pair(n=400, seed=0, cut=None, bump=0.0):
    """A module leader 20 m behind a vehicle ahead, both oscillating; the vehicle ahead's speed
    gets ``bump`` m/s more from sample cut + 1 on (its future differs, its past does not)."""
    t = np.arange(n) * DT_S
    ahead_v = 12.0 + 2.0 * np.sin(2 * np.pi * t / 17.0 + seed)
    if cut is not None:
        ahead_v[cut + 1:] += np.linspace(bump / (n - cut - 1), bump, n - cut - 1)
    lead_v = 12.0 + 2.0 * np.sin(2 * np.pi * t / 17.0 + seed - 0.6)
    lead = LeaderPool.from_profiles(_profiles([lead_v], [0.0], ["lead"]))
    ahead = LeaderPool.from_profiles(_profiles([ahead_v], [20.0], ["ahead"]))
    return LeaderPool(lead.position_m, lead.speed_mps, lead.accel_mps2, lead.length_m,
                      lead.n_samples, lead.ids, ahead), ahead


def _linear_v2x_module(path, k_ahead=0.5):
    """M_1 = ctg-ff (0.3, 0.75, 0.3) + k_ahead * (the vehicle ahead's latest acceleration):
    one linear layer on the V2X layout, action 'direct' (the output is the command)."""
    return write_linear_module(path, 1, 0.3, 0.75, 0.3, ahead_gain=k_ahead)


def _env_run(pool, steps, module=None, randomization=None):
    core = ModuleCore(1, pool, num_envs=1, episode_steps=None, spec=SPEC,
                      randomization=randomization)
    obs = [core.reset(seeds=[0])[0].copy()]
    for _ in range(steps):
        o = obs[-1]
        act = (module.act(o[None]) if module is not None
               else np.array([[3.0 * o[3] + 3.75 * o[2]]]))  # ctg on the observed dd, dv
        nxt, _, term, trunc, _ = core.step(act)
        assert not (term[0] or trunc[0])
        obs.append(nxt[0].copy())
    return core, np.array(obs)


def test_env_block_is_the_recorded_vehicle_ahead_hand_computed():
    pool, ahead = _pair()
    core, obs = _env_run(pool, 60)
    block = obs[:, -3:]
    lead_x = pool.position_m[0]  # the module leader is replayed exactly
    for t in (0, 1, 2, 37, 60):
        latest = 0.0 if t == 0 else (ahead.speed_mps[0, t] - ahead.speed_mps[0, t - 1]) / DT_S
        want = [ahead.speed_mps[0, t] / 30.0, latest / ACCEL_MAX_MPS2,
                (ahead.position_m[0, t] - lead_x[t]) / 30.0]
        np.testing.assert_allclose(block[t], want, rtol=1e-6, err_msg=f"step {t}")
    assert block[5, 2] == pytest.approx(20.0 / 30.0, abs=0.05)  # ~20 m apart


def test_env_block_sees_only_the_present_and_past_of_the_vehicle_ahead():
    cut = 120
    a = _env_run(_pair(cut=cut, bump=5.0)[0], 200)[1]
    c = _env_run(_pair(cut=None)[0], 200)[1]  # the same past, another future
    # identical up to the step where the difference is broadcast (the speed at cut + 1)
    np.testing.assert_array_equal(a[:cut + 1], c[:cut + 1])
    assert not np.array_equal(a[cut + 1, -3:], c[cut + 1, -3:])


def test_env_block_goes_through_the_channel_delay():
    d = 3
    pool, _ = _pair()
    _, plain = _env_run(pool, 40)
    _, delayed = _env_run(pool, 40, randomization=DomainRandomization(delay_steps=(d, d)))
    # the block (and the rest) is the message of d steps ago: the ahead vehicle's speed at t-d
    np.testing.assert_allclose(delayed[d:, -3], _pair()[1].speed_mps[0, :41 - d] / 30.0,
                               rtol=1e-6)
    assert not np.allclose(delayed[d:, -3], plain[d:, -3])


def test_env_needs_leaders_with_a_vehicle_ahead_named():
    with pytest.raises(V2XError, match=r"leaders synthetic:3:0, synthetic:3:1.* have none"):
        ModuleCore(1, synthetic_profiles(2, 300, seed=3), num_envs=1, spec=SPEC)


def _track(vid, x0, v):
    v = np.asarray(v, float)
    a = np.append(np.diff(v) / DT_S, 0.0)
    x = x0 + np.concatenate([[0.0], np.cumsum((v[:-1] + v[1:]) * 0.5 * DT_S)])
    return VehicleTrack(vid, x, v, a, 4.5)


def test_connected_pool_from_pairs_and_refusal_of_a_lone_leader():
    v = np.full(50, 10.0)
    pair = FieldPlatoon("A:2-1", "A", (_track("2", 30.0, v), _track("1", 10.0, v + 0.5)))
    pool = connected_pool([pair])
    assert pool.ahead is not None
    np.testing.assert_allclose(pool.speed_mps[0], v + 0.5)  # the follower leads the module
    np.testing.assert_allclose(pool.ahead.speed_mps[0], v)  # the pair's leader is ahead
    assert pool.ahead.position_m[0, 0] - pool.position_m[0, 0] == pytest.approx(20.0)
    lone = FieldPlatoon("A:7", "A", (_track("7", 0.0, v),))
    with pytest.raises(V2XError, match="recorded leader.* A:7 have no recorded vehicle ahead"):
        connected_pool([pair, lone])


@pytest.mark.parametrize(("topology", "leader", "want"), [
    ("0", 0, None), ("10", 1, None), ("010", 2, 1), ("0110", 3, 1), ("000000", 5, 4),
    ("0100", 2, 1), ("11011", 3, None),
])
def test_nearest_connected_vehicle_ahead(topology, leader, want):
    assert connected_vehicle_ahead(tuple(int(c) for c in topology), leader) == want


def test_decision_block_is_the_upstream_cav_hand_computed(tmp_path):
    policy = load_numpy_policy(_linear_v2x_module(tmp_path / "m"))
    dec = compile_decision(policy, Subsystem(2, (3,)), 2, ahead=1)
    x = np.array([[100.0, 80.0, 60.0, 40.0], [50.0, 41.0, 30.0, 15.0]])
    v = np.array([[10.0, 11.0, 12.0, 13.0], [8.0, 9.0, 7.0, 6.0]])
    a = np.array([[0.5, -1.0, 0.2, 0.0], [0.0, 1.5, -0.3, 0.1]])
    nan = np.full((2, 4), np.nan)
    obs = Observation(7, x, v, a, nan, np.ones((2, 4)), np.ones((2, 4)), np.ones((2, 4)))
    block = dec.observe(obs)[:, -3:]
    np.testing.assert_allclose(block, [[11.0 / 30, -1.0 / ACCEL_MAX_MPS2, 20.0 / 30],
                                       [9.0 / 30, 1.5 / ACCEL_MAX_MPS2, 11.0 / 30]], rtol=1e-6)


def test_mixed_platoon_block_is_the_upstream_cav_message_through_the_delay(tmp_path):
    """'010': subsystem 2 (HDV 2 + CAV 3) observes CAV 1 (the subsystem upstream, driven by
    the explicit fallback module) through the channel's V2X delay."""
    path = _linear_v2x_module(tmp_path / "m")
    leaders = synthetic_profiles(2, 300, seed=5)
    d = 2

    class Spy(ModuleController):
        def policy_for(self, k):
            return load_numpy_policy(path)

        def __call__(self, o):
            out = super().__call__(o)
            self.seen.append(self.decisions[1].buf[:, -3:].copy())
            return out

    ctrl = Spy(fallback_preset="default")
    ctrl.seen = []
    roll = simulate(leaders, "010", ctrl, IDMParams(), SimulationOptions(v2x_delay_steps=d))
    assert ctrl.policies[0].path != ctrl.policies[1].path  # subsystem 1: the fallback
    seen = np.array(ctrl.seen)  # (T-1, B, 3)
    for t in (d + 1, 50, 200):
        m = t - d  # the message's step: CAV 1's state then, its latest accel from m-1 to m
        want = np.stack([roll.speed[:, m, 1] / 30.0, roll.accel[:, m - 1, 1] / ACCEL_MAX_MPS2,
                         (roll.position[:, m, 1] - roll.position[:, m, 2]) / 30.0], axis=1)
        np.testing.assert_allclose(seen[t], want, rtol=1e-5, err_msg=f"step {t}")


def test_env_and_simulation_drive_the_same_module_alike(tmp_path):
    """One code path: the training env behind a recorded leader with its vehicle ahead, and
    the platoon simulation with that vehicle's RecordedAhead broadcast, give the same run."""
    module = load_numpy_policy(_linear_v2x_module(tmp_path / "m"))
    pool, ahead = _pair(n=300)
    core, _ = _env_run(pool, 298, module=module)
    ctrl = ModuleController(leader_ahead=ahead)
    ctrl.policy_for = lambda k: module
    roll = simulate(pool.to_profiles(), "0", ctrl, IDMParams())
    np.testing.assert_allclose(roll.speed[0, 298, 1], core.v[0, 1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(roll.position[0, 298, 1], core.x[0, 1], rtol=0, atol=1e-9)
    # and the V2X term acts: without it (k_ahead = 0) the run differs
    plain = load_numpy_policy(_linear_v2x_module(tmp_path / "p", k_ahead=0.0))
    core0, _ = _env_run(pool, 298, module=plain)
    assert abs(core0.v[0, 1] - core.v[0, 1]) > 1e-3


@pytest.mark.parametrize(("topology", "msg"), [
    ("0", r"subsystem 1 of topology '0' \(leader vehicle 0, CAVs 1\) has no connected "
          r"vehicle ahead"),
    ("10", r"subsystem 1 of topology '10' \(leader vehicle 1, CAVs 2\)"),
])
def test_simulation_without_a_connected_vehicle_ahead_is_a_named_error(tmp_path, topology, msg):
    policy = load_numpy_policy(_linear_v2x_module(tmp_path / "m"))
    ctrl = ModuleController()
    ctrl.policy_for = lambda k: policy
    with pytest.raises(V2XError, match=msg):
        ctrl.reset(1, tuple(int(c) for c in topology))
    c = ModuleController(leader_ahead=RecordedAhead(*(np.zeros((3, 10)),) * 3))
    c.policy_for = lambda k: policy
    with pytest.raises(V2XError, match="recorded vehicles ahead for 3 platoons, reset"):
        c.reset(1, (0,))


def test_training_with_v2x_is_deterministic_and_named_in_the_card(twin_training):
    pool, _ = _pair(n=300)
    tiny = get_preset("anticipation-v2x").override(n_envs=4, n_steps=32, batch_size=64,
                                                   n_epochs=2, episode_steps=80)
    card = twin_training(1, tiny, pool)
    assert card["obs_extra"] == ["leader_history:H=5:s=0.5", "v2x_ahead"]
    assert card["obs_dim"] == N_BASE + 20 + 3
    assert ModuleSpec.from_card(card).obs_dim == card["obs_dim"]


def test_cli_evaluate_of_a_v2x_module_without_a_vehicle_ahead_exits_2(tmp_path):
    from click.testing import CliRunner

    from mixedplatoon.commands.evaluate import command

    base = _linear_v2x_module(tmp_path / "M1")
    r = CliRunner().invoke(command, ["--module", "1", "--module-file", f"{base}.json",
                                     "--leaders", "synthetic:brake", "--out",
                                     str(tmp_path / "out")])
    assert r.exit_code == 2, r.output
    assert "subsystem 1 of topology '0' (leader vehicle 0, CAVs 1) has no connected vehicle " \
           "ahead" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "out" / "metrics.json").exists()
