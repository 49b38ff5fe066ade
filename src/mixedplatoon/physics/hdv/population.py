"""Heterogeneous drivers: each HDV draws a whole per-driver parameter vector from the model's
population (the per-driver fits on the training pairs, resources/hdv/<model>.json), seeded.

A DriverPopulation stands for "this model's drivers, drawn with this seed"; the simulator turns
it into per-follower (B, N) arrays at the start of a rollout (``draw``). Whole vectors are
drawn (with replacement), so the correlations between one driver's parameters are kept; the
settings that are one value per platoon (reaction time, anticipation) stay the base set's.
The same seed, platoon count and platoon length always give the same drivers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np


@dataclass(frozen=True)
class DriverPopulation:
    base: Any  # the model's global parameter set (a dataclass; fixed fields come from it)
    names: tuple[str, ...]  # fitted fields
    values: np.ndarray  # (drivers, fields)
    seed: int = 0

    def pick(self, b: int, n: int) -> np.ndarray:
        """(b, n) row indices into ``values`` of the drivers of b platoons x n followers."""
        rng = np.random.default_rng((int(self.seed), b, n, 0x504F50))
        return rng.integers(0, self.values.shape[0], size=(b, n))

    def draw(self, b: int, n: int) -> Any:
        pick = self.pick(b, n)
        return replace(self.base, **{name: self.values[pick, i]
                                     for i, name in enumerate(self.names)})
