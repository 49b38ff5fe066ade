"""`--controllers policy.onnx`: an exported module drives the platoon as the module does; a file
without the module contract is refused at load with one line naming the problem."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")

from mixedplatoon.commands.simulate import command  # noqa: E402
from mixedplatoon.controllers import registry as R  # noqa: E402
from mixedplatoon.controllers.onnx import CARD_KEY, OnnxPolicy  # noqa: E402
from mixedplatoon.controllers.record import UserControllerError  # noqa: E402
from mixedplatoon.controllers.rl import load_module, module_path  # noqa: E402

ARGS = ["--leader", "synthetic:stopgo", "--duration", "30", "--no-figures"]


@pytest.fixture(autouse=True)
def _restore_registry(registry_state):
    """The ONNX files a test loads stay out of the other tests' registry."""
    yield


@pytest.fixture(scope="module")
def m1_onnx(tmp_path_factory):
    from mixedplatoon.train.onnx_export import export_onnx

    out = tmp_path_factory.mktemp("onnx") / "M1.onnx"
    export_onnx(module_path(1, 2.5, "default"), out)
    return out


def _sim(tmp_path, name, controller, topology="0"):
    res = CliRunner().invoke(command, ["--topology", topology, *ARGS, "--controllers",
                                       controller, "--out", str(tmp_path / name)])
    return res, tmp_path / name


def test_exported_module_runs_as_the_module(m1_onnx, tmp_path):
    res, out = _sim(tmp_path, "onnx", str(m1_onnx))
    assert res.exit_code == 0, res.output
    ref, ref_out = _sim(tmp_path, "rl", "rl")
    assert ref.exit_code == 0, ref.output
    import pandas as pd

    a = pd.read_csv(out / "trajectories.csv")
    b = pd.read_csv(ref_out / "trajectories.csv")
    # onnxruntime vs numpy float32 matmuls: equal to float32 rounding over 300 steps
    np.testing.assert_allclose(a["speed_mps"], b["speed_mps"], atol=1e-4)
    np.testing.assert_allclose(a["position_m"], b["position_m"], atol=1e-3)
    meta = json.loads((out / "metrics.json").read_text())
    assert meta["controller"].endswith("m1.onnx")  # simulate labels in lower case


def test_onnx_module_of_the_wrong_size_for_a_subsystem(m1_onnx, tmp_path):
    res, _ = _sim(tmp_path, "two", str(m1_onnx), topology="00")
    assert res.exit_code != 0 and "Traceback" not in res.output, res.output
    assert "is a module M_1; this topology has a subsystem of 2 CAV(s)" in res.output


def _linear_model(path, obs_dim, k, weight=0.0, card=True, bias=0.0):
    """obs (B, obs_dim) -> action (B, k) = weight * sum(obs) + bias, by onnx.helper."""
    from onnx import TensorProto, helper

    w = helper.make_tensor("w", TensorProto.FLOAT, [obs_dim, k], [weight] * (obs_dim * k))
    b = helper.make_tensor("b", TensorProto.FLOAT, [k], [bias] * k)
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "w"], ["h"]),
         helper.make_node("Add", ["h", "b"], ["action"])], "policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", obs_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", k])], [w, b])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    if card:
        entry = model.metadata_props.add()
        entry.key, entry.value = CARD_KEY, json.dumps(load_module(1).card)
    onnx.save(model, str(path))
    return path


def test_a_handmade_graph_with_the_card_controls(tmp_path):
    card = load_module(1).card
    path = _linear_model(tmp_path / "zero.onnx", card["obs_dim"], 1, bias=0.25)
    pol = OnnxPolicy(path)
    assert pol.k == 1 and pol.obs_dim == card["obs_dim"]
    np.testing.assert_array_equal(pol.act(np.ones((3, card["obs_dim"]))), [[0.25]] * 3)
    ctrl = R.make_controller(str(path))
    assert type(ctrl).__name__ == "OnnxController"


@pytest.mark.parametrize(("kind", "message"), [
    ("nocard", "no 'mixedplatoon_card' metadata"),
    ("shape", "of shape ['batch', 3], expected (batch, "),
    ("outputs", "expected (1,) (one action per CAV of M_1)"),
    ("nan", "non-finite output"),
    ("garbage", "not a readable ONNX model"),
])
def test_bad_onnx_files_are_refused_at_load(tmp_path, kind, message):
    n = load_module(1).card["obs_dim"]
    path = tmp_path / f"{kind}.onnx"
    if kind == "nocard":
        _linear_model(path, n, 1, card=False)
    elif kind == "shape":
        _linear_model(path, 3, 1)
    elif kind == "outputs":
        _linear_model(path, n, 2)
    elif kind == "nan":
        _linear_model(path, n, 1, bias=float("nan"))
    else:
        path.write_bytes(b"not an onnx file")
    with pytest.raises(UserControllerError, match="ONNX policy"):
        OnnxPolicy(path)
    res = CliRunner().invoke(command, ["--topology", "0", *ARGS, "--controllers", str(path),
                                       "--out", str(tmp_path / "out")])
    assert res.exit_code == 2 and message in res.output, res.output
    assert "Traceback" not in res.output


def test_onnx_module_through_an_experiment(m1_onnx, tmp_path):
    from mixedplatoon.experiments import two_vehicle

    res = two_vehicle.run(tmp_path, quick=True, controllers=f"rl,{m1_onnx}", max_leaders=2)
    rows = {r["controller"]: r for r in res["table"]}
    mine = rows[str(m1_onnx)]
    assert mine["n_platoons"] == rows["rl"]["n_platoons"] == 2
    for key in ("dampening_ratio", "running_cost", "fuel_ml_per_s", "min_gap_m"):
        assert mine[key] == pytest.approx(rows["rl"][key], rel=1e-4, abs=1e-6), key
