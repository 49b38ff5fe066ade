"""The SUMO engine with the project's HDV models (Gipps, HDM, FVD moved through libsumo's
setSpeed by physics.hdv): the same trajectories as the internal engine, to rounding."""

import numpy as np
import pytest

pytest.importorskip("libsumo")

from mixedplatoon.controllers.linear import ConstantTimeGap  # noqa: E402
from mixedplatoon.engines import get_engine  # noqa: E402
from mixedplatoon.engines.internal import simulate  # noqa: E402
from mixedplatoon.physics.hdv import FVDParams, GippsParams, HDMParams  # noqa: E402
from mixedplatoon.physics.rollout import LeaderProfiles, SimulationOptions  # noqa: E402

# measured: max |dx| 1.6e-12 m, |dv| 3.5e-13 m/s over 1000 steps (rounding order only)
POS_TOL_M = 2e-11
SPEED_TOL_MPS = 5e-12


@pytest.mark.parametrize("params", [
    GippsParams(18.0, 1.5, 3.0, 3.3, 2.0, 1.2),
    HDMParams(17.0, 1.4, 1.5, 1.2, 1.8, 4.0, reaction_time_s=0.4, anticipated_vehicles=2,
              temporal_anticipation=True, gap_error_rel=0.05, inverse_ttc_error_per_s=0.01),
    FVDParams(7.0, 8.0, 0.12, 1.5, 0.5, 0.4),
], ids=["gipps", "hdm", "fvd"])
def test_sumo_moves_project_hdvs_like_the_internal_engine(params):
    t = np.arange(1000) * 0.1
    speeds = [12 + 3 * np.sin(2 * np.pi * t / 25), 9 + 2 * np.sin(2 * np.pi * t / 18 + 1)]
    lp = LeaderProfiles.from_speeds(speeds, initial_positions_m=[200.0, 150.0],
                                    lengths_m=[4.4, 5.0])
    opts = SimulationOptions(seed=4)
    ctrl = ConstantTimeGap()
    internal = simulate(lp, "1101", ctrl, params, opts)
    sumo = get_engine("sumo")(lp, "1101", ConstantTimeGap(), params, opts)
    assert sumo.extras["car_follow_model"] == "project"
    dx = np.max(np.abs(sumo.position - internal.position))
    dv = np.max(np.abs(sumo.speed - internal.speed))
    assert dx < POS_TOL_M and dv < SPEED_TOL_MPS, (dx, dv)
    assert np.array_equal(sumo.collision_step, internal.collision_step)
