"""Domain randomisation of the training environment over the robustness-suite conditions.

A ``DomainRandomization`` names ranges for the CAV-side non-idealities of
``physics.rollout.CavChannel`` (actuator lag T_a, V2X delay in whole steps, Gaussian speed and
position noise, packet loss with the last message held). ``ModuleCore(randomization=...)``
draws one condition per episode and sub-environment from a counter-based hash of
(seed_b, episode) (so draws are seeded and independent of the batch) and applies it with
CavChannel's semantics; ``ModuleCore.episode_options(row)`` returns the drawn condition as
``physics.rollout.SimulationOptions``, with which ``simulate`` reproduces the episode.

Modes: ``joint`` draws every range at once; ``one`` picks one family per episode (uniformly
among the families whose range is not (0, 0)) and leaves the others off. In both modes an
episode is nominal (everything off) with probability ``nominal_prob``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from mixedplatoon.seeding import splitmix64

FAMILIES = ("lag_s", "delay_steps", "speed_noise_std", "position_noise_std", "packet_loss")
_SALT = {name: np.uint64(0x9E3779B97F4A7C15 * (i + 3) & 0xFFFFFFFFFFFFFFFF)
         for i, name in enumerate(FAMILIES + ("mode", "nominal", "seed"))}


class RandomizationError(ValueError):
    """An invalid domain-randomisation configuration or an unknown name."""


@dataclass(frozen=True)
class DomainRandomization:
    """Per-episode ranges (lo, hi), SI: lag s, delay steps (integers, inclusive), m/s, m, prob."""

    lag_s: tuple[float, float] = (0.0, 0.0)
    delay_steps: tuple[int, int] = (0, 0)
    speed_noise_std: tuple[float, float] = (0.0, 0.0)
    position_noise_std: tuple[float, float] = (0.0, 0.0)
    packet_loss: tuple[float, float] = (0.0, 0.0)
    mode: str = "joint"  # 'joint' | 'one'
    nominal_prob: float = 0.0

    def __post_init__(self) -> None:
        for name in FAMILIES:
            rng = getattr(self, name)
            try:
                lo, hi = (float(x) for x in rng)
            except (TypeError, ValueError):
                raise RandomizationError(f"{name} must be a pair (lo, hi), got {rng!r}") from None
            if not (np.isfinite(lo) and np.isfinite(hi)) or lo < 0 or hi < lo:
                raise RandomizationError(f"{name} range must satisfy 0 <= lo <= hi, got {rng!r}")
            if name == "delay_steps" and (lo != int(lo) or hi != int(hi)):
                raise RandomizationError(f"delay_steps must be whole steps, got {rng!r}")
            if name == "packet_loss" and hi >= 1.0:
                raise RandomizationError(f"packet_loss must stay below 1, got {rng!r}")
            object.__setattr__(self, name, (int(lo), int(hi)) if name == "delay_steps"
                               else (lo, hi))
        if self.mode not in ("joint", "one"):
            raise RandomizationError(f"mode must be 'joint' or 'one', got {self.mode!r}")
        if not 0.0 <= float(self.nominal_prob) <= 1.0:
            raise RandomizationError(f"nominal_prob must be in [0, 1], got {self.nominal_prob}")

    @property
    def active_families(self) -> tuple[str, ...]:
        return tuple(n for n in FAMILIES if getattr(self, n)[1] > 0)

    @property
    def active(self) -> bool:
        return bool(self.active_families) and self.nominal_prob < 1.0

    @property
    def max_delay(self) -> int:
        return int(self.delay_steps[1])

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for name in FAMILIES:
            d[name] = list(d[name])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> DomainRandomization:
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise RandomizationError(f"unknown domain-randomisation fields {bad}")
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**values)

    def draw(self, h: np.ndarray) -> dict[str, np.ndarray]:
        """Conditions for episodes with hashes ``h`` (uint64, (n,)): arrays (n,) per family,
        plus ``seed`` (int64: the noise / loss generator's seed, SimulationOptions.seed)."""
        h = np.asarray(h, dtype=np.uint64)

        def uniform(salt: str) -> np.ndarray:
            return (splitmix64(h ^ _SALT[salt]) >> np.uint64(11)).astype(np.float64) * 2.0**-53

        out = {}
        for name in FAMILIES:
            lo, hi = getattr(self, name)
            u = uniform(name)
            if name == "delay_steps":
                out[name] = lo + np.minimum(np.floor(u * (hi - lo + 1)), hi - lo).astype(np.int64)
            else:
                out[name] = lo + u * (hi - lo)
        on = np.ones(h.shape, bool)
        if self.nominal_prob > 0:
            on = uniform("nominal") >= self.nominal_prob
        active = self.active_families
        if self.mode == "one" and active:
            pick = np.minimum((uniform("mode") * len(active)).astype(np.int64), len(active) - 1)
            for name in FAMILIES:
                keep = on & (pick == active.index(name)) if name in active else np.zeros_like(on)
                out[name] = np.where(keep, out[name], 0).astype(out[name].dtype)
        else:
            for name in FAMILIES:
                out[name] = np.where(on, out[name], 0).astype(out[name].dtype)
        out["seed"] = (splitmix64(h ^ _SALT["seed"]) >> np.uint64(2)).astype(np.int64)
        return out


# The robustness suite's ranges (experiments/robustness/conditions.py: lag 0.1-0.5 s, delay
# 0.1-0.5 s, speed noise 0.1-0.3 m/s, position noise 0.5 m, loss 10-50 %), from 0.
ROBUSTNESS_RANGES: dict[str, Any] = dict(
    lag_s=(0.0, 0.5), delay_steps=(0, 5), speed_noise_std=(0.0, 0.3),
    position_noise_std=(0.0, 0.5), packet_loss=(0.0, 0.5))
NAMED = {
    # one family per episode at a uniform level, 20 % nominal episodes (the default-dr preset)
    "robustness": DomainRandomization(**ROBUSTNESS_RANGES, mode="one", nominal_prob=0.2),
    # every family at once
    "robustness-joint": DomainRandomization(**ROBUSTNESS_RANGES, mode="joint"),
}


def get_randomization(spec: Any) -> DomainRandomization | None:
    """None / a DomainRandomization / a name in NAMED / a dict (to_dict) -> config or None."""
    if spec is None or isinstance(spec, DomainRandomization):
        return spec
    if isinstance(spec, dict):
        return DomainRandomization.from_dict(spec)
    try:
        return NAMED[spec]
    except (KeyError, TypeError):
        raise RandomizationError(
            f"unknown domain randomisation {spec!r}: use one of {', '.join(NAMED)}"
        ) from None
