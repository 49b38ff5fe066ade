"""A module's actor as ONNX (`mixedplatoon export --module K --format onnx --out FILE`).

The ONNX graph is built from the module's safetensors weights (train.export.load_policy -> torch
MLP) wrapped with its observation normalisation ((obs - mean) / sqrt(var + eps), clipped to
+-clip_obs, as the card says) and the output clip to the card's action bounds:

- input ``obs`` float32 (B, obs_dim): the raw `env.observation.module_observation` vector;
- output ``action`` float32 (B, k): the policy output, exactly ``NumpyPolicy.act`` /
  ``ExportedPolicy.act`` (deterministic mean).
- For a card with ``action_variant: residual-ctgff`` the policy output is a residual u. When the
  observation variant is 'accels' (it holds the module leader's and every CAV's latest
  acceleration), the prior a_prior = k_s dd + k_v dv + k_a a_pred is a fixed linear map of the
  observation, and a second output ``command`` = a_prior + u gives the accelerations that
  controllers.rl.ModuleController commands (before the vehicle's own bounds), including the
  card's safety guard (controllers.safety.safe_acceleration_bound from gap, speed and the
  predecessor's speed v + dv, floored at a_min), computed in float64 inside the graph. With the
  'paper' observation the prior needs a_pred from outside: only ``action`` is exported and the
  model's metadata says ``prior: outside``.

The model card is stored as JSON in the ONNX metadata (``mixedplatoon_card``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # torch loads only when a module is exported
    import torch

    from mixedplatoon.module.policy import NumpyPolicy
    from mixedplatoon.module.spec import ModuleSpec
    from mixedplatoon.train.export import ExportedPolicy

ONNX_OPSET = 17


def prior_matrix(card: dict) -> np.ndarray | None:
    """(k, obs_dim) matrix P with a_prior = obs @ P.T for a residual-ctgff card on a layout
    with accelerations (the column map of module.spec); None when the card has no prior or the
    observation lacks a_pred."""
    from mixedplatoon.module.spec import ModuleSpec

    spec = ModuleSpec.from_card(card)
    lay, law, k = spec.observation, spec.action, spec.k
    if not law.residual or not lay.has_accels:
        return None
    p = np.zeros((k, spec.obs_dim), np.float64)
    gains = {"dv": law.speed_gain, "dd": law.spacing_gain, "a_pred": law.feedforward_gain}
    for i in range(k):
        for quantity, gain in gains.items():
            p[i, lay.column(quantity, i, k)] = gain * lay.scale_of(quantity)
    return p


def _torch_guard(cmd64: torch.Tensor, obs64: torch.Tensor, spec: ModuleSpec) -> torch.Tensor:
    """The module's safety cap (module.cap.capped_command, the same definition as numpy) on
    torch float64 tensors, with gap, speed and the predecessor's speed v + dv read back from
    the observation through the layout's column map."""
    import torch

    from mixedplatoon.module.cap import backend

    lay, k = spec.observation, spec.k

    def col(quantity: str) -> torch.Tensor:
        idx = torch.tensor([lay.column(quantity, i, k) for i in range(k)])
        return obs64[:, idx] * lay.scale_of(quantity)

    v, g = col("v"), col("g")
    return backend("torch").capped_command(cmd64, g, v, v + col("dv"),
                                           spec.action.guard_margin_m)


def torch_actor(path: str | Path, include_prior: bool = True
                ) -> tuple[torch.nn.Module, ExportedPolicy]:
    """torch.nn.Module: raw obs -> (action[, command]) of the module at ``path``."""
    import torch

    from mixedplatoon.module.spec import ModuleSpec
    from mixedplatoon.train.export import load_policy

    torch.set_num_threads(1)
    pol = load_policy(path)
    card = pol.card
    prior = prior_matrix(card) if include_prior else None
    module = ModuleSpec.from_card(card)
    spec = module.action

    class Actor(torch.nn.Module):
        # buffers (register_buffer): declared so that they type as tensors, not as submodules
        mean: torch.Tensor
        std: torch.Tensor
        low: torch.Tensor
        high: torch.Tensor
        prior: torch.Tensor

        def __init__(self) -> None:
            super().__init__()
            self.net = pol.net
            normalized = bool(card["obs_normalized"])
            eps = float(card.get("obs_epsilon") or 0.0)
            self.normalized = normalized
            self.clip = float(card["clip_obs"]) if normalized else 0.0
            self.register_buffer("mean", torch.as_tensor(pol.obs_mean, dtype=torch.float32))
            self.register_buffer("std", torch.as_tensor(np.sqrt(pol.obs_var + eps),
                                                        dtype=torch.float32))
            self.register_buffer("low", torch.as_tensor(pol.low, dtype=torch.float32))
            self.register_buffer("high", torch.as_tensor(pol.high, dtype=torch.float32))
            self.has_prior = prior is not None
            self.guard = self.has_prior and spec.safety_guard
            lo, hi = spec.bounds()
            self.res_lo, self.res_hi = float(lo), float(hi)
            if prior is not None:  # self.has_prior
                self.register_buffer("prior", torch.as_tensor(prior.T, dtype=torch.float64))

        def forward(self, obs: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
            x = obs
            if self.normalized:
                x = torch.clamp((obs - self.mean) / self.std, -self.clip, self.clip)
            u = torch.minimum(torch.maximum(self.net(x), self.low), self.high)
            if not self.has_prior:
                return u
            obs64 = obs.double()
            cmd = obs64 @ self.prior + torch.clamp(u.double(), self.res_lo, self.res_hi)
            if self.guard:
                cmd = _torch_guard(cmd, obs64, module)
            return u, cmd.float()

    return Actor().eval(), pol


def export_onnx(module_path: str | Path, out: str | Path, opset: int = ONNX_OPSET,
                include_prior: bool = True) -> dict:
    """Write ``out`` (.onnx) for the module at ``module_path``; returns a description.
    ``include_prior=False`` exports the policy output ``action`` only (prior outside)."""
    import onnx
    import torch

    actor, pol = torch_actor(module_path, include_prior)
    card = pol.card
    n = int(card["obs_dim"])
    outputs = ["action", "command"] if actor.has_prior else ["action"]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    dummy = torch.zeros(1, n, dtype=torch.float32)
    import warnings

    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the legacy exporter: no onnxscript
        warnings.filterwarnings("ignore", message="torch.tensor results are registered")
        torch.onnx.export(actor, (dummy,), str(tmp), input_names=["obs"], output_names=outputs,
                          dynamic_axes={"obs": {0: "batch"}, **{o: {0: "batch"} for o in outputs}},
                          opset_version=opset, dynamo=False)
    model = onnx.load(str(tmp))
    variant = card["action_variant"]  # validated on load (module.card)
    meta = {"mixedplatoon_card": json.dumps(card, sort_keys=True),
            "action_variant": variant,
            "prior": ("included: output 'command'"
                      + (" (with the safety guard)" if actor.guard else "") if actor.has_prior else
                      ("outside: add k_s dd + k_v dv + k_a a_pred to 'action'"
                       if variant != "direct" else "none"))}
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    onnx.save(model, str(tmp))
    tmp.replace(out)
    return {"path": str(out), "obs_dim": n, "k": int(card["action_dim"]), "outputs": outputs,
            "action_variant": variant, "prior": meta["prior"], "opset": opset}


def random_observations(n_obs: int, obs_dim: int, seed: int = 0) -> np.ndarray:
    """Random observation vectors around typical values (the policy's input scale is O(1))."""
    rng = np.random.default_rng(seed)
    return rng.normal(0.0, 1.5, (n_obs, obs_dim)).astype(np.float32)


def max_abs_difference(onnx_file: str | Path, policy: NumpyPolicy, n_obs: int = 1000,
                       seed: int = 0) -> float:
    import onnxruntime as ort

    sess = ort.InferenceSession(str(onnx_file), providers=["CPUExecutionProvider"])
    x = random_observations(n_obs, int(policy.card["obs_dim"]), seed)
    got = sess.run(["action"], {"obs": x})[0]
    return float(np.max(np.abs(got - policy.act(x))))
