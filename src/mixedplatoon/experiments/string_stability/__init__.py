"""Frequency-domain string stability: sinusoidal leader sweeps in one batched rollout.

For each controller, B = n_frequencies platoons run at once, platoon b behind a leader whose
speed is v_eq + A_b sin(2 pi f_b t) (amplitude ramped in smoothly). After a warm-up, each
vehicle's acceleration is fitted by least squares on [cos, sin, 1] at the forcing frequency
over a common analysis window, which gives its amplitude and phase; the empirical gains are

- cumulative (head to vehicle i): |A_i(f)| / |A_0(f)|, vehicle 0 = the platoon leader;
- link (predecessor to vehicle i): |A_i(f)| / |A_{i-1}(f)|.

A platoon is called string stable when max_f of every link gain is <= 1 + tolerance
(L2 predecessor-follower string stability); the cumulative gain is reported too.

Analytic references (docs/string_stability.md): every controller here is, around equilibrium,
a linear law a = f_s ds + f_v dv + f_dv d(v_p - v) + f_a a_p[k - d], with
G(s) = (f_a s^2 e^{-s d h} + f_dv s + f_s) / (s^2 + (f_dv - f_v) s + f_s) in continuous time and,
for this simulator's ballistic update (X = P A, V = Q A, P = h^2 (z + 1) / (2 (z - 1)^2),
Q = h / (z - 1)), exactly G(z) = (f_s P + f_dv Q + f_a z^-d) / (1 + f_s P + (f_dv - f_v) Q).
"""

from __future__ import annotations

from mixedplatoon.experiments.string_stability.outputs import (
    gains_frame,
    summary_table,
    write_outputs,
)
from mixedplatoon.experiments.string_stability.report import (
    REPORT_CONTROLLERS,
    TITLE,
    run,
)
from mixedplatoon.experiments.string_stability.sweep import (
    DEFAULT_CONTROLLERS,
    DEFAULT_TOLERANCE,
    DISTORTION_NOTE,
    FALLBACK_IDM,
    MIN_RELATIVE_AMPLITUDE,
    ControllerSpec,
    SweepConfig,
    SweepResult,
    fit_sinusoid,
    frequency_sweep,
    resolve_spec,
    run_sweeps,
    sinusoidal_leaders,
)
from mixedplatoon.experiments.string_stability.theory import (
    LinearLaw,
    idm_linearisation,
    linear_law,
)

__all__ = [
    "ControllerSpec", "DEFAULT_CONTROLLERS", "DEFAULT_TOLERANCE", "DISTORTION_NOTE",
    "FALLBACK_IDM", "LinearLaw", "MIN_RELATIVE_AMPLITUDE", "REPORT_CONTROLLERS",
    "SweepConfig", "SweepResult", "TITLE", "fit_sinusoid", "frequency_sweep", "gains_frame",
    "idm_linearisation", "linear_law", "resolve_spec", "run", "run_sweeps",
    "sinusoidal_leaders", "summary_table", "write_outputs",
]
