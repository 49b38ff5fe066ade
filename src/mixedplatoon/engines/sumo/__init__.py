"""Eclipse SUMO as a second simulation engine (reference for the project's physics).

`simulate_sumo` has the semantics and output of `physics.rollout.simulate`: the same initial
equilibrium, the leader replayed from its profile, HDVs driven by SUMO's own car-following model
(IDM by default), CAVs driven every step by the given mixedplatoon Controller, and the same
(B, T, V) arrays in a `Rollout`. SUMO runs through libsumo (one simulation per process) with the
ballistic update, so with IDM it reproduces the internal engine to rounding (see docs/sumo.md).

Mapping (docs/spec.md §4, §11):
- road: B separate single-lane straight edges (one per platoon) written by netconvert into a
  temporary directory, long enough for the longest trajectory; platoons never interact, so one
  SUMO step advances all B platoons and the controller sees the same batched Observation;
- SUMO options: --step-length dt, --step-method.ballistic, --collision.action warn,
  --collision.mingap-factor 0, --time-to-teleport -1;
- insertion at the exact initial state: departPos (front bumper), departSpeed,
  insertionChecks="none"; every vehicle exists after the first simulationStep();
- IDM vType: minGap = s0, tau = T, accel = a, decel = b, delta, maxSpeed = v0, stepping = dt
  (one IDM sub-step), sigma 0, speedFactor 1, speedDev 0, emergencyDecel = max(-a_min, b)
  (SUMO's clamp of the braking = the internal engine's a_min clip whenever b <= -a_min);
- leader and CAVs: speedMode 0 and setSpeed(v') every step, v' = the leader's next speed, or
  max(0, v + a dt) from the CAV's command by kinematics.bounded_ballistic_step, so SUMO's
  ballistic update x' = x + (v + v') dt / 2 equals the internal one. A leader that ends a step
  off its profile's position (rounding drift, or positions that are not the ballistic integral
  of the speeds) is put back by moveTo.
- HDVs of the other models of physics.hdv (Gipps, HDM, FVD): SUMO's models are not the same
  equations (Krauss is Gipps-like but not Gipps 1981 with its delay line), so these HDVs are
  moved like the CAVs: speedMode 0 and setSpeed(v') every step, with the command of the
  project's batched stepper on the platoon state SUMO reports (``car_follow_model`` is then
  "project" in ``rollout.extras``).
"""

from __future__ import annotations

from mixedplatoon.engines.sumo.discovery import (
    SumoNotAvailableError,
    binary_path,
    import_libsumo,
    require_sumo,
    sumo_available,
)
from mixedplatoon.engines.sumo.engine import SumoPlatoons, simulate_sumo
from mixedplatoon.engines.sumo.scenario import CAR_FOLLOW_MODELS

__all__ = ["CAR_FOLLOW_MODELS", "SumoNotAvailableError", "SumoPlatoons", "binary_path",
           "import_libsumo", "require_sumo", "simulate_sumo", "sumo_available"]
