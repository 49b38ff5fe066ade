"""Heterogeneous drivers: each HDV draws a whole per-driver parameter vector from the model's
population (the per-driver fits on the training pairs, resources/hdv/<model>.json), seeded.

A DriverPopulation stands for "this model's drivers, drawn with this seed"; the simulator turns
it into per-follower (B, N) arrays at the start of a rollout (``draw``). Whole vectors are
drawn (with replacement), so the correlations between one driver's parameters are kept; the
settings that are one value per platoon (reaction time, anticipation) stay the base set's.
The same seed, platoon count and platoon length always give the same drivers.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from mixedplatoon.physics.hdv.base import HDVModelError


@dataclass(frozen=True)
class DriverPopulation:
    base: object  # the model's global parameter set (fixed fields come from it)
    names: tuple[str, ...]  # fitted fields
    values: np.ndarray  # (drivers, fields)
    seed: int = 0

    def draw(self, b: int, n: int):
        rng = np.random.default_rng((int(self.seed), b, n, 0x504F50))
        pick = rng.integers(0, self.values.shape[0], size=(b, n))
        return replace(self.base, **{name: self.values[pick, i]
                                     for i, name in enumerate(self.names)})


def load_population(model: str, base, seed: int = 0) -> DriverPopulation:
    from mixedplatoon.physics.hdv.registry import calibrated_file, get_model

    m = get_model(model)
    data = calibrated_file(m.name).get("population")
    where = f"resources/hdv/{m.name}.json"
    if not isinstance(data, dict) or not isinstance(data.get("params"), dict):
        raise HDVModelError(f"{where}: no per-driver population")
    known = {f.name for f in fields(m.params_type)}
    names = tuple(data["params"])
    if not names or any(k not in known for k in names):
        raise HDVModelError(f"{where}: population fields {names} are not {m.name} parameters")
    try:
        values = np.array([data["params"][k] for k in names], dtype=float).T
    except (TypeError, ValueError):
        raise HDVModelError(f"{where}: population values are not numbers") from None
    if values.ndim != 2 or values.shape[0] == 0 or not np.all(np.isfinite(values)):
        raise HDVModelError(f"{where}: population values must be finite numbers")
    pop = DriverPopulation(base, names, values, int(seed))
    pop.draw(1, 1)  # validates the fields against the model's checks
    return pop
