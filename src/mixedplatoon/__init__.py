"""mixedplatoon: cooperative longitudinal control of CAVs in mixed platoons (Shi et al.).

Tiers, dependencies flowing downward only (docs/development.md, "Layout"):
    interface (cli -> commands -> api) -> studies -> learning -> data -> simulation
        -> foundation

The typed Python API (mixedplatoon.api; every command of the CLI is a layer over it) is
re-exported here and imported on first use, so ``import mixedplatoon`` (and the CLI's --help)
stays light: ``mixedplatoon.simulate``, ``evaluate``, ``run_experiment``, ``reproduce``,
``load_leaders``, ``hdv_models``, ``controller_records`` (api.controllers: the name
``mixedplatoon.controllers`` is the controllers package) and the result classes; training,
export, calibration and the field data are in ``mixedplatoon.api`` (``mixedplatoon.train`` is
the training package).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

__version__ = "0.1.0"

if TYPE_CHECKING:
    from mixedplatoon.api import ApiError as ApiError
    from mixedplatoon.api import Evaluation as Evaluation
    from mixedplatoon.api import ExperimentRun as ExperimentRun
    from mixedplatoon.api import ReproduceRun as ReproduceRun
    from mixedplatoon.api import Section as Section
    from mixedplatoon.api import SimulationResult as SimulationResult
    from mixedplatoon.api import VehicleIndexes as VehicleIndexes
    from mixedplatoon.api import controllers as controller_records
    from mixedplatoon.api import evaluate as evaluate
    from mixedplatoon.api import hdv_models as hdv_models
    from mixedplatoon.api import load_leaders as load_leaders
    from mixedplatoon.api import reproduce as reproduce
    from mixedplatoon.api import run_experiment as run_experiment
    from mixedplatoon.api import simulate as simulate

_API = ("ApiError", "Evaluation", "ExperimentRun", "ReproduceRun", "Section",
        "SimulationResult", "VehicleIndexes", "controller_records", "evaluate", "hdv_models",
        "load_leaders", "reproduce", "run_experiment", "simulate")
__all__ = ["ApiError", "Evaluation", "ExperimentRun", "ReproduceRun", "Section",
           "SimulationResult", "VehicleIndexes", "__version__", "controller_records", "evaluate",
           "hdv_models", "load_leaders", "reproduce", "run_experiment", "simulate"]


def __getattr__(name: str) -> object:
    if name in _API:
        from mixedplatoon import api

        return getattr(api, "controllers" if name == "controller_records" else name)
    raise AttributeError(f"module 'mixedplatoon' has no attribute {name!r}")
