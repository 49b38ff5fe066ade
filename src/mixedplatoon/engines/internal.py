"""The internal numpy engine behind the engine signature shared with `engines.sumo`."""

from __future__ import annotations

from collections.abc import Sequence

from mixedplatoon.physics.idm import IDMParams
from mixedplatoon.physics.rollout import (
    Controller,
    LeaderProfiles,
    Rollout,
    SimulationOptions,
    simulate,
)


def simulate_internal(
    leaders: LeaderProfiles,
    topology: Sequence[int] | str,
    cav_controller: Controller | None,
    hdv_params: IDMParams,
    options: SimulationOptions | None = None,
    car_follow_model: str = "IDM",
    record: bool = True,
) -> Rollout:
    """`physics.rollout.simulate` with the SUMO engine's signature (HDVs: IDM only)."""
    if car_follow_model != "IDM":
        raise ValueError(
            f"the internal engine drives HDVs by IDM only, not {car_follow_model!r}; "
            "use the sumo engine for SUMO's other car-following models"
        )
    rollout = simulate(leaders, topology, cav_controller, hdv_params, options, record=record)
    rollout.extras["engine"] = "internal"
    return rollout
