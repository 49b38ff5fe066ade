"""Latency of one control decision (single platoon, B = 1), in microseconds.

    python benchmarks/bench_inference.py [--calls 20000] [--modules-dir DIR]

Side by side in one run, for M_1 and M_5: NumpyPolicy.act (the evaluation path), the torch
ExportedPolicy.act, onnxruntime session.run of the exported ONNX model (policy output only, and
with the residual prior + safety guard output 'command'), and a full
controllers.rl.ModuleController call on a physics.rollout.Observation (decomposition,
observation, policy, action law). Median and p99 over many calls; target < 50 us.

Modules: the shipped default modules when present, else untrained ones with the default
preset's architecture (64x64 tanh, observation v2, residual-ctgff action; the latency does not
depend on the weights), written to a temporary directory — the output says which.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

TARGET_US = 50.0


def _time(fn, calls: int) -> tuple[float, float]:
    for _ in range(min(500, calls)):
        fn()
    out = np.empty(calls)
    clock = time.perf_counter_ns
    for i in range(calls):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return float(np.median(out) / 1e3), float(np.percentile(out, 99) / 1e3)


def _untrained_modules(directory: Path) -> None:
    from mixedplatoon.env.leaders import synthetic_profiles
    from mixedplatoon.train.export import save_module
    from mixedplatoon.train.presets import DEFAULT
    from mixedplatoon.train.trainer import build_venv, make_model

    p = DEFAULT.override(n_envs=2, n_steps=8, batch_size=16)
    leaders = synthetic_profiles(2, 400, seed=0)
    for k in (1, 5):
        venv = build_venv(k, 2.5, p, leaders)
        model = make_model(venv, p, seed=0)
        card = {"module_k": k, "obs_variant": p.obs_variant, **p.action_spec(k).to_card()}
        save_module(model, directory / f"M{k}", card, venv)


def main(argv=None) -> int:
    import onnxruntime as ort
    import torch

    from mixedplatoon.controllers.rl import ModuleController, load_numpy_policy, module_path
    from mixedplatoon.physics.rollout import Observation
    from mixedplatoon.train.export import load_policy
    from mixedplatoon.train.onnx_export import export_onnx

    torch.set_num_threads(1)
    ap = argparse.ArgumentParser()
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--modules-dir", type=Path, default=None)
    args = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="bench_inference_"))
    mdir = args.modules_dir
    source = f"modules from {mdir}" if mdir else ""
    if mdir is None:
        shipped = [module_path(k) for k in (1, 5)]
        if all(p.with_suffix(".safetensors").exists() for p in shipped):
            mdir = shipped[0].parent
            source = f"shipped modules ({mdir})"
        else:
            mdir = tmp
            _untrained_modules(mdir)
            source = ("untrained modules with the default preset's architecture (no shipped "
                      "modules found)")
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    rows = []
    rng = np.random.default_rng(0)
    for k in (1, 5):
        base = mdir / f"M{k}"
        npol = load_numpy_policy(base)
        tpol = load_policy(base)
        export_onnx(base, tmp / f"M{k}.onnx")
        sess = ort.InferenceSession(str(tmp / f"M{k}.onnx"), so,
                                    providers=["CPUExecutionProvider"])
        export_onnx(base, tmp / f"M{k}_u.onnx", include_prior=False)
        sess_u = ort.InferenceSession(str(tmp / f"M{k}_u.onnx"), so,
                                      providers=["CPUExecutionProvider"])
        x = rng.normal(0, 1, (1, npol.card["obs_dim"])).astype(np.float32)
        feed = {"obs": x}
        v = k + 1
        speed = np.full((1, v), 10.0)
        gap = np.full((1, v), 12.0)
        gap[:, 0] = np.nan
        obs = Observation(0, -np.cumsum(gap + 4.572, axis=1), speed, np.zeros((1, v)),
                          gap + 4.572, gap, np.zeros((1, v)), np.full((1, v), 0.5))
        ctrl = ModuleController(modules_dir=mdir)
        ctrl.reset(1, (0,) * k)
        cases = [("NumpyPolicy.act", lambda p=npol, x=x: p.act(x)),
                 ("ExportedPolicy.act (torch)", lambda p=tpol, x=x: p.act(x)),
                 ("onnxruntime, policy only", lambda s=sess_u, f=feed: s.run(None, f)),
                 ("onnxruntime, + prior/guard", lambda s=sess, f=feed: s.run(None, f)),
                 ("ModuleController(obs)", lambda c=ctrl, o=obs: c(o))]
        for name, fn in cases:
            med, p99 = _time(fn, args.calls)
            rows.append((k, name, med, p99))
    print(f"inference latency per control decision, B = 1, {args.calls} calls each; {source}")
    print(f"{'k':>2} {'path':<28} {'median us':>10} {'p99 us':>9} {'< 50 us':>8}")
    for k, name, med, p99 in rows:
        print(f"{k:>2} {name:<28} {med:>10.1f} {p99:>9.1f} {'yes' if med < TARGET_US else 'no':>8}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
