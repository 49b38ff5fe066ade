"""The typed Python API: simulate a platoon, evaluate a module or a controller, run a study,
reproduce the paper, train, calibrate, export, and read the field data.

``import mixedplatoon`` re-exports these names (``controllers`` as ``controller_records``:
``mixedplatoon.controllers`` is the controllers package).

    import mixedplatoon as mp

    run = mp.simulate("0110", "synthetic:brake", "ctg")
    run.vehicles[1].dampening_ratio            # per-vehicle indexes, typed
    ev = mp.evaluate(1, leaders="heldout", baselines=["ctg-ff"])
    ev.baselines["ctg-ff"].platoon["running_cost"]

Results are frozen dataclasses: ``simulate`` / ``evaluate`` give ``.vehicles`` (one
``VehicleIndexes`` per vehicle), ``.to_dict()`` (the JSON the commands write) and
``.to_frame()`` (a pandas table); the runs (``run_experiment``, ``reproduce``, ``train``, ...)
give the paths they wrote and their numbers.

The command line is a layer over these functions: every `mixedplatoon` command reads its
options, calls one of them, prints and writes files (`mixedplatoon simulate` calls
``simulate``, `mixedplatoon evaluate` ``evaluate``, `mixedplatoon experiment NAME`
``run_experiment``, ...), so the same inputs give the same numbers here and there. The API
imports nothing of the command line. Bad input raises ``ApiError`` (a ValueError) with the
one-line message the CLI prints.

Parts: base (ApiError, the Literal types), platoons (simulate, evaluate, listings), studies
(experiments, reproduce, baseline tuning), learning (train, export, HDV calibration),
field_data (the shipped data, user files).
"""

from __future__ import annotations

from mixedplatoon.api.base import ApiError, Engine, Role, Strategy, Units
from mixedplatoon.api.field_data import (
    DataCheck,
    LeaderRow,
    Source,
    Split,
    build_data_slice,
    check_data_file,
    data_summary,
    export_leaders,
    list_leaders,
)
from mixedplatoon.api.learning import (
    ONNX_CHECK_TOLERANCE_MPS2,
    HdvFit,
    HdvSensitivity,
    HdvValidation,
    IdmCalibration,
    OnnxExport,
    TrainingLeaders,
    TrainingRun,
    calibrate_idm,
    export_module,
    fit_hdv_models,
    hdv_sensitivity,
    screen_hdv_populations,
    train,
    train_grid,
    validate_hdv_models,
)
from mixedplatoon.api.platoons import (
    Evaluation,
    Section,
    SimulationResult,
    VehicleIndexes,
    controller_names,
    controller_spec,
    controllers,
    default_controllers,
    evaluate,
    hdv_models,
    hdv_spec,
    idm_presets,
    load_leaders,
    module_size,
    simulate,
    simulate_default_controller,
)
from mixedplatoon.api.studies import (
    ExperimentRun,
    ReproduceRun,
    Tuning,
    check_latency_json,
    experiment_help,
    experiment_names,
    experiment_parameters,
    is_sweep,
    reproduce,
    rerender_report,
    run_experiment,
    tunable_baselines,
    tune_baselines,
)

__all__ = [
    "ONNX_CHECK_TOLERANCE_MPS2", "ApiError", "DataCheck", "Engine", "Evaluation",
    "ExperimentRun", "HdvFit", "HdvSensitivity", "HdvValidation", "IdmCalibration",
    "LeaderRow", "OnnxExport", "ReproduceRun", "Role", "Section", "SimulationResult", "Source",
    "Split", "Strategy", "TrainingLeaders", "TrainingRun", "Tuning", "Units", "VehicleIndexes",
    "build_data_slice", "calibrate_idm", "check_data_file", "check_latency_json",
    "controller_names", "controller_spec", "controllers", "data_summary",
    "default_controllers", "evaluate", "experiment_help", "experiment_names",
    "experiment_parameters", "export_leaders", "export_module", "fit_hdv_models", "hdv_models",
    "hdv_sensitivity", "hdv_spec", "idm_presets", "is_sweep", "list_leaders", "load_leaders",
    "module_size", "rerender_report", "reproduce", "run_experiment", "screen_hdv_populations",
    "simulate", "simulate_default_controller", "train", "train_grid", "tunable_baselines",
    "tune_baselines", "validate_hdv_models",
]
