"""Calibration of HDV car-following models on recorded car-following pairs (training split).

pooled_idm: the historic pooled IDM fit (`calibrate-idm`, resources/idm_calibrated.json).
fit: every model of physics.hdv, a global fit and per-driver fits, vectorised over drivers.
field: the field's and a model's dampening, spectra and errors on pairs and chains.
"""

from mixedplatoon.calibration.pooled_idm import (
    DEFAULT_BOUNDS,
    DELTA,
    OBJECTIVE,
    PARAM_NAMES,
    CalibrationResult,
    PairBatch,
    calibrate,
    evaluate,
    gap_rmse,
    pair_batch,
    params_from_vector,
    result_json,
    simulate_gaps,
    write_calibrated,
)

__all__ = [
    "DEFAULT_BOUNDS", "DELTA", "OBJECTIVE", "PARAM_NAMES", "CalibrationResult", "PairBatch",
    "calibrate", "evaluate", "gap_rmse", "pair_batch", "params_from_vector", "result_json",
    "simulate_gaps", "write_calibrated",
]
