"""The compiled decision's kernels (module.ops.observe_rows, module.cap.decide_rows) and its
policy forward pass give the numpy path's bits: on random platoon arrays with the subsystem
anywhere in them, in C and F order, for one and several rows; the backend chosen by default
('auto': numba where it imports, else Python scalar math) and the fallback without numba."""

import importlib.util
import os
import subprocess
import sys

import numpy as np
import pytest

from mixedplatoon.controllers.rl import ModuleController, load_module
from mixedplatoon.engines.internal import simulate
from mixedplatoon.module import decision as decision_mod
from mixedplatoon.module.decision import NonFiniteCommandError, compile_decision
from mixedplatoon.module.ops import observe_into, observe_kernel
from mixedplatoon.module.policy import NumpyPolicy
from mixedplatoon.module.spec import ActionSpec, ModuleError, ModuleSpec, ObservationLayout
from mixedplatoon.physics.idm import TREIBER2000
from mixedplatoon.physics.rollout import LeaderProfiles, Observation
from mixedplatoon.topology import Subsystem

HAS_NUMBA = importlib.util.find_spec("numba") is not None
KERNELS = ["scalar", *(["numba"] if HAS_NUMBA else [])]


def _platoon(rng, b, v, order="F"):
    """A random Observation (B, V) of a platoon (arrays in ``order``), NaN leader columns."""
    def arr(lo, hi):
        a = rng.uniform(lo, hi, (b, v))
        return np.asfortranarray(a) if order == "F" else np.ascontiguousarray(a)

    speed, accel = arr(0, 30), arr(-4, 2)
    gap, dv, dd = arr(-1, 40), arr(-3, 3), arr(-10, 10)
    for x in (gap, dv, dd):
        x[:, 0] = np.nan
    return Observation(int(rng.integers(0, 500)), arr(0, 1000), speed, accel, gap + 4.6, gap,
                       dv, dd)


def _bits(x):
    return np.ascontiguousarray(x).view(np.int32 if x.dtype == np.float32 else np.int64)


@pytest.mark.parametrize("variant", ["v2", "accels"])
@pytest.mark.parametrize("backend", KERNELS)
def test_observe_kernels_are_the_numpy_observation_bit_for_bit(variant, backend):
    rng = np.random.default_rng(3)
    for k, b in [(1, 1), (3, 4), (5, 1), (5, 7)]:
        spec = ModuleSpec(k, ObservationLayout(variant), ActionSpec("residual-ctgff"))
        speed, gap, dv, dd = (rng.normal(10, 8, (b, k)) for _ in range(4))
        lead, prev = rng.normal(0, 2, b), rng.normal(0, 2, (b, k))
        want = observe_into(spec, np.full((b, spec.obs_dim), np.nan, np.float32), speed, gap,
                            dv, dd, lead, prev)
        got = observe_into(spec, np.full((b, spec.obs_dim), np.nan, np.float32), speed, gap,
                           dv, dd, lead, prev, backend=backend)
        np.testing.assert_array_equal(_bits(got), _bits(want))
        assert np.isfinite(got).all()  # every column written


@pytest.mark.parametrize("order", ["F", "C"])
@pytest.mark.parametrize("backend", KERNELS)
def test_decision_on_platoon_arrays_is_the_numpy_decision_bit_for_bit(order, backend,
                                                                       monkeypatch):
    """The kernels read the (B, V) arrays at the subsystem's columns (here behind vehicle 2
    of 9) and write only its CAVs' commands."""
    for k, b in [(1, 1), (3, 1), (5, 1), (5, 3)]:
        policy = load_module(k)
        sub = Subsystem(2, tuple(range(3, 3 + k)))
        outs = {}
        for name in (backend, "numpy"):
            rng = np.random.default_rng(10 + k)  # the same states for both backends
            monkeypatch.setattr(decision_mod, "BACKEND", name)
            d = compile_decision(policy, sub, b)
            assert d.backend == (name if name != "scalar" or b * k <= 5 else "numpy")
            got = []
            for _ in range(40):
                obs = _platoon(rng, b, 9, order)
                out = np.full((b, 9), 7.0)
                d(obs, out)
                got.append((out, d.observe(obs).copy()))
            outs[name] = got
        for (out, x), (want, want_x) in zip(outs[backend], outs["numpy"], strict=True):
            np.testing.assert_array_equal(_bits(out), _bits(want))
            np.testing.assert_array_equal(_bits(x), _bits(want_x))
            others = np.r_[0:3, 3 + k:9]
            assert (out[:, others] == 7.0).all()  # only the CAVs' columns are written


def _matmul_forward(policy: NumpyPolicy, x: np.ndarray) -> np.ndarray:
    """The forward pass as it was written before np.dot and the 1-d views: the reference."""
    if policy.clip_obs is not None:
        x = np.clip((x - policy.obs_mean) / policy.obs_std, -policy.clip_obs, policy.clip_obs)
    last = len(policy.weights) - 1
    for j, (w, b) in enumerate(policy.weights):
        h = np.empty((x.shape[0], w.shape[1]), np.float32)
        np.matmul(x, w, out=h)
        np.add(h, b, out=h)
        if j < last:
            np.tanh(h, out=h) if policy.activation == "tanh" else np.maximum(h, 0.0, out=h)
        x = h
    np.maximum(x, policy.low, out=x)
    np.minimum(x, policy.high, out=x)
    return x


@pytest.mark.parametrize("k", range(1, 6))
def test_policy_forward_is_the_matmul_forward_bit_for_bit(k):
    rng = np.random.default_rng(k)
    for energy_weight in (2.5, 0.0):
        policy = load_module(k, energy_weight)
        for b in (1, 3):
            bufs = policy.buffers(b)
            for _ in range(300):
                x = rng.normal(0, 1.5, (b, policy.obs_dim)).astype(np.float32)
                want = _matmul_forward(policy, x)
                np.testing.assert_array_equal(_bits(policy.act_into(x, bufs)), _bits(want))
                # a strided input goes through numpy's matmul as before
                xs = np.repeat(x, 2, axis=1)[:, ::2]
                np.testing.assert_array_equal(_bits(policy.act(xs)),
                                              _bits(_matmul_forward(policy, xs)))


@pytest.mark.parametrize("low, high", [(-0.01, 0.01), (0.0, 0.01), (-0.01, -0.0)])
def test_policy_bounds_bind_with_the_same_bits(low, high):
    """Bounds that bind on part of the outputs; at a bound of 0 (either sign) the forward
    pass keeps numpy's maximum / minimum pair, whose zero sign the clip ufunc may not."""
    from dataclasses import replace

    policy = replace(load_module(2), low=np.full(2, low, np.float32),
                     high=np.full(2, high, np.float32))
    x = np.random.default_rng(0).normal(0, 2, (400, policy.obs_dim)).astype(np.float32)
    want = _matmul_forward(policy, x)
    np.testing.assert_array_equal(_bits(policy.act(x)), _bits(want))
    for row in x[:50]:
        got = policy.act_into(row[None, :].copy(), policy.buffers(1))
        np.testing.assert_array_equal(_bits(got), _bits(_matmul_forward(policy, row[None, :])))
    assert ((want == low) | (want == high)).mean() > 0.1


@pytest.mark.parametrize("backend", ["scalar", *(["numba"] if HAS_NUMBA else []), "numpy"])
def test_non_finite_command_is_named_on_every_backend(backend, monkeypatch):
    monkeypatch.setattr(decision_mod, "BACKEND", backend)
    ctrl = ModuleController()
    ctrl.reset(1, (0, 0, 0))
    obs = _platoon(np.random.default_rng(2), 1, 4)
    ctrl(obs)  # finite
    obs.speed[0, 3] = np.nan  # a sensor NaN in the last CAV's speed
    with pytest.raises(NonFiniteCommandError, match=r"controller rl: .* vehicle \d .*step"):
        ctrl(obs)


def test_observation_of_another_platoon_shape_is_refused(monkeypatch):
    monkeypatch.setattr(decision_mod, "BACKEND", "auto")
    ctrl = ModuleController()
    ctrl.reset(2, (0, 0, 0))
    rng = np.random.default_rng(0)
    with pytest.raises(ModuleError, match="observation of 1 platoons, reset"):
        ctrl(_platoon(rng, 1, 4))
    with pytest.raises(ModuleError, match=r"shape \(2, 3\), M_3 drives vehicles 1..3"):
        ctrl(_platoon(rng, 2, 3))


def test_unknown_backend_is_named(monkeypatch):
    monkeypatch.setattr(decision_mod, "BACKEND", "fortran")
    with pytest.raises(ModuleError, match="unknown decision backend 'fortran'.*auto"):
        ModuleController().reset(1, (0,))
    with pytest.raises(ValueError, match="unknown observation kernel"):
        observe_kernel("numpy")


def test_auto_is_numba_where_it_imports_else_scalar(monkeypatch):
    monkeypatch.setattr(decision_mod, "BACKEND", "auto")
    monkeypatch.setattr(decision_mod, "_NUMBA", [])
    assert decision_mod.numba_available() is HAS_NUMBA
    ctrl = ModuleController()
    ctrl.reset(1, (0, 0))
    assert {d.backend for d in ctrl.decisions} == {"numba" if HAS_NUMBA else "scalar"}
    monkeypatch.setitem(sys.modules, "numba", None)  # numba not importable
    monkeypatch.setattr(decision_mod, "_NUMBA", [])
    assert not decision_mod.numba_available()
    ctrl.reset(1, (0, 0))
    assert {d.backend for d in ctrl.decisions} == {"scalar"}


NO_NUMBA_RUN = """
import sys
sys.modules["numba"] = None  # as if the optional extra were not installed
import numpy as np
from mixedplatoon.controllers.rl import ModuleController
from mixedplatoon.engines.internal import simulate
from mixedplatoon.physics.idm import TREIBER2000
from mixedplatoon.physics.rollout import LeaderProfiles
t = np.arange(300) * 0.1
lead = LeaderProfiles.from_speeds([15 + 2 * np.sin(t), 14 + np.cos(0.7 * t)])
ctrl = ModuleController()
r = simulate(lead, "0000000", ctrl, TREIBER2000)
# M_5 for 2 platoons: 10 CAVs, numpy; M_2: 4 CAVs, Python scalar math
assert [d.backend for d in ctrl.decisions] == ["numpy", "scalar"], ctrl.decisions
np.save(sys.argv[1], r.accel)
"""


def test_default_without_numba_runs_and_gives_the_same_commands(tmp_path, monkeypatch):
    """A fresh process in which numba does not import: the default decision runs (scalar
    math, numpy for the batch) and commands what the numba / numpy backends command here."""
    path = tmp_path / "accel.npy"
    subprocess.run([sys.executable, "-c", NO_NUMBA_RUN, str(path)], check=True)
    t = np.arange(300) * 0.1
    lead = LeaderProfiles.from_speeds([15 + 2 * np.sin(t), 14 + np.cos(0.7 * t)])
    for name in ["numpy", *(["numba"] if HAS_NUMBA else [])]:
        monkeypatch.setattr(decision_mod, "BACKEND", name)
        want = simulate(lead, "0000000", ModuleController(), TREIBER2000).accel
        np.testing.assert_array_equal(np.load(path), want)
    assert np.abs(want).max() > 0.1


def test_backend_from_the_environment(tmp_path):
    code = ("from mixedplatoon.module import decision; from mixedplatoon.controllers.rl import "
            "ModuleController; c = ModuleController(); c.reset(1, (0, 0)); "
            "print(decision.BACKEND, c.decisions[0].backend)")
    env_run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             check=True, env={**os.environ, decision_mod.BACKEND_ENV: "numpy"})
    assert env_run.stdout.split() == ["numpy", "numpy"]
