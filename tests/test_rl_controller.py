"""RL module adapter (controllers/rl.py): numpy forward = torch export, adapter + simulate =
training env transitions (residual action law), shipped modules load, bad input errors."""

import json

import numpy as np
import pytest

from mixedplatoon.controllers.linear import ConstantTimeGap
from mixedplatoon.controllers.rl import (
    ModuleController,
    ModuleError,
    load_module,
    load_numpy_policy,
    module_path,
)
from mixedplatoon.controllers.safety import safe_acceleration_bound
from mixedplatoon.engines.internal import simulate
from mixedplatoon.env.action import ActionError, ActionSpec, module_command
from mixedplatoon.env.core import ModuleCore
from mixedplatoon.env.leaders import synthetic_profiles
from mixedplatoon.env.reward import RewardConfig
from mixedplatoon.physics.idm import IDMParams
from mixedplatoon.train.export import load_policy, save_module
from mixedplatoon.train.presets import DEFAULT
from mixedplatoon.train.trainer import build_venv, make_model

LEADERS = synthetic_profiles(4, 260, seed=7)
TINY = DEFAULT.override(n_envs=4, n_steps=32, batch_size=64, n_epochs=2, episode_steps=80,
                        norm_obs=True)


def _module(tmp_path, k, name=None, perturb=0.3):
    """A small exported module with non-trivial weights (random init + noise), obs-normalised."""
    import torch

    torch.set_num_threads(1)
    venv = build_venv(k, 2.5, TINY, LEADERS)
    model = make_model(venv, TINY, seed=k)
    model.learn(128)
    gen = torch.Generator().manual_seed(k)
    with torch.no_grad():  # make the residual head matter (PPO initialises it near zero)
        w = model.policy.action_net.weight
        w.add_(perturb * torch.randn(w.shape, generator=gen))
    card = {"module_k": k, "obs_variant": TINY.obs_variant, **TINY.action_spec(k).to_card()}
    base = tmp_path / (name or f"M{k}")
    save_module(model, base, card, venv)
    return base, venv


def test_numpy_forward_equals_torch_export(tmp_path):
    base, venv = _module(tmp_path, 3)
    torch_pol = load_policy(base)
    np_pol = load_numpy_policy(base, expect_k=3)
    rng = np.random.default_rng(0)
    obs = rng.normal(0, 1.5, (256, venv.observation_space.shape[0])).astype(np.float32)
    expected = torch_pol.act(obs)
    assert np.abs(expected).max() > 0.05  # not a trivially zero policy
    np.testing.assert_allclose(np_pol.act(obs), expected, atol=1e-5, rtol=0)
    assert np_pol.action == torch_pol.action == ActionSpec.from_card(torch_pol.card)
    assert np_pol.action.variant == "residual-ctgff"


@pytest.mark.parametrize("k", [1, 3])
def test_adapter_with_simulate_reproduces_training_env(tmp_path, k):
    base, _ = _module(tmp_path, k)
    policy = load_policy(base)  # torch: an independent forward pass from the adapter's numpy
    leader = synthetic_profiles(1, 240, seed=11)
    core = ModuleCore(k, leader, num_envs=1, reward=RewardConfig(variant="v3"),
                      obs_variant="v2", episode_steps=None, action=policy.action)
    obs = core.reset(seeds=[0])
    assert core.offset[0] == 0
    xs, vs = [core.x.copy()], [core.v.copy()]
    done = False
    while not done:
        obs, _, term, trunc, _ = core.step(policy.act(obs))
        xs.append(core.x.copy())
        vs.append(core.v.copy())
        done = bool(term[0] or trunc[0])
    env_x, env_v = np.concatenate(xs), np.concatenate(vs)  # (T, k+1)
    ctrl = ModuleController(modules_dir=tmp_path)
    roll = simulate(leader, "0" * k, ctrl, IDMParams())
    n = env_x.shape[0]
    assert roll.collision_step[0] < 0 and n == roll.position.shape[1]
    # float32 forward passes (numpy vs torch) differ by ~1e-7 m/s^2 per step; over 240 steps
    # positions agree to ~1e-6 m
    np.testing.assert_allclose(roll.position[0, :n], env_x, atol=1e-4, rtol=0)
    np.testing.assert_allclose(roll.speed[0, :n], env_v, atol=1e-5, rtol=0)


def test_zero_residual_without_guard_is_ctg_ff():
    """The prior is the ctg-ff law of controllers.linear (an independent implementation)."""
    leaders = synthetic_profiles(3, 300, seed=5)
    spec = ActionSpec("residual-ctgff", 0.2, 0.6, 0.4, safety_guard=False)

    class Zero:
        name = "zero"

        def reset(self, n, topology):
            from mixedplatoon.topology import Subsystem

            self.sub = Subsystem(0, (1, 2, 3))

        def __call__(self, obs):
            from mixedplatoon.env.action import command_from_platoon

            a = np.zeros_like(obs.speed)
            a[:, 1:] = command_from_platoon(np.zeros((obs.speed.shape[0], 3)), obs, self.sub,
                                            spec)
            return a

    ours = simulate(leaders, "000", Zero(), IDMParams())
    ref = simulate(leaders, "000", ConstantTimeGap(0.2, 0.6, 0.4, "ctg-ff"), IDMParams())
    np.testing.assert_allclose(ours.position, ref.position, atol=1e-9, rtol=0)


def test_residual_bound_and_safety_guard_by_hand():
    spec = ActionSpec("residual-ctgff", 0.1, 0.3, 0.5, residual_bound=1.0)
    dd, dv, pa = np.array([[2.0]]), np.array([[-1.0]]), np.array([[0.4]])
    gap, v, vp = np.array([[30.0]]), np.array([[10.0]]), np.array([[9.0]])
    prior = 0.1 * 2.0 + 0.3 * -1.0 + 0.5 * 0.4  # = 0.1
    got = module_command(np.array([[5.0]]), dd, dv, pa, spec, gap, v, vp)  # residual -> +1
    assert got[0, 0] == pytest.approx(prior + 1.0, abs=1e-12)
    close = np.array([[1.0]])  # 1 m gap at 10 m/s behind 9 m/s: the guard must brake
    cap = safe_acceleration_bound(close, v, vp, min_gap_m=0.5)
    got = module_command(np.array([[0.0]]), dd, dv, pa, spec, close, v, vp)
    assert got[0, 0] == pytest.approx(max(cap[0, 0], -3.9624), abs=1e-12) and got[0, 0] < 0
    with pytest.raises(ActionError, match="needs gap"):
        module_command(np.array([[0.0]]), dd, dv, pa, spec)
    with pytest.raises(ActionError, match="unknown action variant"):
        ActionSpec("residual-idm")
    with pytest.raises(ActionError, match="action_gains"):
        ActionSpec.from_card({"action_variant": "residual-ctgff", "action_gains": {"kp": 1}})


@pytest.mark.parametrize("k", [0, 6, "x", 2.5, None])
def test_unknown_module_size(k):
    with pytest.raises(ModuleError, match="module size"):
        load_module(k)


def test_missing_corrupt_and_wrong_k_files(tmp_path):
    with pytest.raises(ModuleError, match="not found"):
        load_module(2, root=tmp_path)
    base, _ = _module(tmp_path, 2)
    (tmp_path / "M3.json").write_text(base.with_suffix(".json").read_text())
    (tmp_path / "M3.safetensors").write_bytes(base.with_suffix(".safetensors").read_bytes())
    with pytest.raises(ModuleError, match="controls 2 CAVs, not 3"):
        load_module(3, root=tmp_path)
    (tmp_path / "M4.json").write_text(base.with_suffix(".json").read_text())
    (tmp_path / "M4.safetensors").write_bytes(b"\x00garbage, not safetensors")
    with pytest.raises(ModuleError, match="corrupt"):
        load_module(4, root=tmp_path)
    (tmp_path / "M5.safetensors").write_bytes(base.with_suffix(".safetensors").read_bytes())
    (tmp_path / "M5.json").write_text("{not json")
    with pytest.raises(ModuleError, match="not valid JSON"):
        load_module(5, root=tmp_path)
    card = json.loads(base.with_suffix(".json").read_text())
    card["action_variant"] = "bogus"
    (tmp_path / "M1.safetensors").write_bytes(base.with_suffix(".safetensors").read_bytes())
    (tmp_path / "M1.json").write_text(json.dumps(card))
    with pytest.raises(ModuleError, match="unknown action variant"):
        load_numpy_policy(tmp_path / "M1")


@pytest.mark.parametrize("preset", ["default", "paper", "scratch"])
def test_shipped_modules_load_and_match_their_cards(preset):
    for k in range(1, 6):
        for f in (2.5, 0.0):
            path = module_path(k, f, preset)
            if not path.with_suffix(".json").exists():
                pytest.skip(f"shipped module {path} not present")
            pol = load_numpy_policy(path, expect_k=k)
            card = pol.card
            assert card["module_k"] == k and card["preset"] == preset
            # the seed shipped: 0, or the one chosen on the training split (ship_modules)
            assert card["energy_weight"] == f
            assert card["seed"] == card.get("seed_selection", {}).get("seed", 0)
            want = {"default": "residual-ctgff", "scratch": "direct-capped"}.get(preset, "direct")
            # paper (train.presets): safety cap from M_2 for F = 2.5, on every M_k^0 (F = 0)
            if preset == "paper" and (k >= 2 or f == 0):
                want = "direct-capped"
            assert pol.action.variant == want
            assert path.with_suffix(".episodes.csv").exists()
