"""HDV car-following models, one file each (idm, gipps, hdm, fvd), selected by name through
the registry. Every model: a frozen parameter dataclass with units in its field names, a scalar
reference implementation, a batched vehicle-major stepper (base.HDVStepper) and its equilibrium
gap, used for the initial state."""

from mixedplatoon.physics.hdv.base import HDVModelError
from mixedplatoon.physics.hdv.fvd import FVDParams
from mixedplatoon.physics.hdv.gipps import GippsParams
from mixedplatoon.physics.hdv.hdm import HDMParams
from mixedplatoon.physics.hdv.registry import (
    DEFAULT_MODEL,
    MODEL_NAMES,
    equilibrium_gap,
    get_model,
    hdv_preset,
    make_stepper,
    model_of,
    params_from_dict,
    resolve_hdv,
)

__all__ = [
    "DEFAULT_MODEL", "FVDParams", "GippsParams", "HDMParams", "HDVModelError", "MODEL_NAMES",
    "equilibrium_gap", "get_model", "hdv_preset", "make_stepper", "model_of",
    "params_from_dict", "resolve_hdv",
]
