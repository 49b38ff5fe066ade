"""ONNX export: onnxruntime gives the torch (ExportedPolicy) and numpy (NumpyPolicy) actions to
1e-5, with observation normalisation and, for residual modules, the ctg-ff prior."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from mixedplatoon.baselines import write_linear_module
from mixedplatoon.commands.export import command
from mixedplatoon.controllers.rl import ModuleController, load_numpy_policy
from mixedplatoon.env.action import ActionSpec, module_command
from mixedplatoon.env.observation import observation_from_platoon
from mixedplatoon.physics.rollout import Observation
from mixedplatoon.topology import decompose
from mixedplatoon.train.export import load_policy
from mixedplatoon.train.onnx_export import export_onnx, random_observations

ort = pytest.importorskip("onnxruntime")


def _session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def _normalised_module(tmp_path, k=5, name="M5"):
    """A module with a tanh hidden layer and a non-trivial observation normalisation."""
    from safetensors.torch import load_file, save

    base = write_linear_module(tmp_path / name, k, hidden=16, seed=k)
    card = json.loads(base.with_suffix(".json").read_text())
    t = load_file(str(base.with_suffix(".safetensors")))
    rng = np.random.default_rng(7)
    import torch

    t["obs_mean"] = torch.from_numpy(rng.normal(0, 0.5, card["obs_dim"]))
    t["obs_var"] = torch.from_numpy(rng.uniform(0.2, 3.0, card["obs_dim"]))
    t["action.weight"] = t["action.weight"] * 8  # reach the action bounds sometimes
    card.update(obs_normalized=True, clip_obs=2.0, obs_epsilon=1e-8)
    base.with_suffix(".safetensors").write_bytes(save(t))
    base.with_suffix(".json").write_text(json.dumps(card))
    return base


def test_onnx_equals_torch_and_numpy(tmp_path):
    import torch

    torch.set_num_threads(1)
    base = _normalised_module(tmp_path)
    info = export_onnx(base, tmp_path / "m5.onnx")
    assert info["outputs"] == ["action"] and info["k"] == 5
    x = random_observations(2000, 20, seed=3)
    got = _session(tmp_path / "m5.onnx").run(["action"], {"obs": x})[0]
    torch_act = load_policy(base).act(x)
    numpy_act = load_numpy_policy(base).act(x)
    np.testing.assert_allclose(got, torch_act, atol=1e-5, rtol=0)
    np.testing.assert_allclose(got, numpy_act, atol=1e-5, rtol=0)
    hi = load_numpy_policy(base).high
    assert (np.abs(got) >= hi - 1e-6).any() and (np.abs(got) < hi - 0.1).any()  # clip matters
    one = _session(tmp_path / "m5.onnx").run(["action"], {"obs": x[:1]})[0]  # batch of 1
    np.testing.assert_allclose(one, numpy_act[:1], atol=1e-5)


def _random_observation(b, v, seed=0, close=False):
    """A consistent random state: dv = v_pred - v, dd = spacing - (v + 6.4008)."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(2, 20, (b, v))
    gap = rng.uniform(3, 30, (b, v))
    if close:  # CAVs 1-3 close behind a slower predecessor: the safety guard has to bite
        gap[:, 1:4] = np.array([0.3, 2.0, 6.0])
        speed[:, 1:3] = speed[:, 0:2] + 4.0
    gap[:, 0] = np.nan
    spacing = gap + 4.572
    pos = -np.nancumsum(spacing, axis=1)
    dv = np.full((b, v), np.nan)
    dv[:, 1:] = speed[:, :-1] - speed[:, 1:]
    dd = spacing - (speed + 6.4008)
    return Observation(0, pos, speed, rng.normal(0, 1, (b, v)), spacing, gap, dv, dd)


@pytest.mark.parametrize("guard", [False, True])
def test_residual_module_exports_the_prior(tmp_path, guard):
    base = write_linear_module(tmp_path / "M5", 5, feedforward_gain=0.4, hidden=8, seed=2)
    card = json.loads(base.with_suffix(".json").read_text())
    spec = ActionSpec(variant="residual-ctgff", spacing_gain=0.3, speed_gain=0.7,
                      feedforward_gain=0.5, residual_bound=1.0, safety_guard=guard)
    card.update(spec.to_card(), action_low=[-1.0] * 5, action_high=[1.0] * 5)
    base.with_suffix(".json").write_text(json.dumps(card))
    info = export_onnx(base, tmp_path / "r.onnx")
    assert info["outputs"] == ["action", "command"] and info["prior"].startswith("included")
    obs = _random_observation(256, 6, close=True)
    sub = decompose("00000")[0]
    x = observation_from_platoon(obs, sub, "v2")
    u, cmd = _session(tmp_path / "r.onnx").run(["action", "command"], {"obs": x})
    policy = load_numpy_policy(base)
    np.testing.assert_allclose(u, policy.act(x), atol=1e-5)
    # env.action's own law on the state the float32 observation carries
    x64 = x.astype(float)
    v, g, dv, dd = (x64[:, j:20:4] * s for j, s in zip(range(4), (30, 30, 5, 10), strict=True))
    pred_acc = np.column_stack([x64[:, 20], x64[:, 21:25]]) * 3.9624
    expected = module_command(policy.act(x), dd, dv, pred_acc, spec, gap=g, speed=v,
                              pred_speed=v + dv)
    np.testing.assert_allclose(cmd, expected, atol=1e-5)
    unguarded = module_command(policy.act(x), dd, dv, pred_acc,
                               ActionSpec(**{**spec.__dict__, "safety_guard": False}))
    assert (np.abs(cmd - unguarded) > 0.1).any() == guard  # the guard does bite when on
    # the evaluation adapter on the float64 state: equal up to the float32 observation rounding
    ctrl = ModuleController(modules_dir=tmp_path)
    ctrl.reset(256, (0,) * 5)
    np.testing.assert_allclose(cmd, ctrl(obs)[:, 1:], atol=2e-3)
    # the paper observation has no a_pred: the prior stays outside and the metadata says so
    card.update(obs_variant="paper")
    p2 = write_linear_module(tmp_path / "P5", 5, hidden=8)
    c2 = json.loads(p2.with_suffix(".json").read_text())
    c2.update(spec.to_card())
    p2.with_suffix(".json").write_text(json.dumps(c2))
    info2 = export_onnx(p2, tmp_path / "p.onnx")
    assert info2["outputs"] == ["action"] and info2["prior"].startswith("outside")
    import onnx

    meta = {m.key: m.value for m in onnx.load(str(tmp_path / "p.onnx")).metadata_props}
    assert json.loads(meta["mixedplatoon_card"])["action_variant"] == "residual-ctgff"


def test_cli_export_and_bad_input(tmp_path):
    base = _normalised_module(tmp_path, 3, "M3")
    r = CliRunner().invoke(command, ["--module-file", str(base) + ".json", "--format", "onnx",
                                     "--out", str(tmp_path / "o" / "m3.onnx")])
    assert r.exit_code == 0, r.output
    assert "check: max |onnxruntime - NumpyPolicy.act|" in r.output
    assert (tmp_path / "o" / "m3.onnx").stat().st_size > 0
    for k in ("0", "6", "x"):
        r = CliRunner().invoke(command, ["--module", k, "--out", str(tmp_path / "x.onnx")])
        assert r.exit_code == 2 and "module size" in r.output
    r = CliRunner().invoke(command, ["--module", "5", "--module-file", str(base),
                                     "--out", str(tmp_path / "x.onnx")])
    assert r.exit_code == 2 and "controls 3 CAVs, not 5" in r.output
    r = CliRunner().invoke(command, ["--module-file", str(tmp_path / "none"),
                                     "--out", str(tmp_path / "x.onnx")])
    assert r.exit_code == 2 and "not found" in r.output
    r = CliRunner().invoke(command, ["--out", str(tmp_path / "x.onnx")])
    assert r.exit_code == 2 and "--module" in r.output
    assert not (tmp_path / "x.onnx").exists()
