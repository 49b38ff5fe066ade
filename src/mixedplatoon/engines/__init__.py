"""Simulation engines with one signature: the internal numpy engine and Eclipse SUMO.

Both are called as ``engine(leaders, topology, cav_controller, hdv_params, options=None,
car_follow_model="IDM")`` and return a `physics.rollout.Rollout`. SUMO is optional (extra
``sumo``) and imported only when asked for.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib import import_module

ENGINES = {
    "internal": "mixedplatoon.engines.internal:simulate_internal",
    "sumo": "mixedplatoon.engines.sumo:simulate_sumo",
}


def get_engine(name: str) -> Callable:
    """The simulate function of engine ``name`` ("internal" or "sumo")."""
    key = name.strip().lower()
    if key not in ENGINES:
        raise ValueError(f"unknown engine {name!r}: use one of {', '.join(ENGINES)}")
    module, attr = ENGINES[key].split(":")
    return getattr(import_module(module), attr)


def check_engine(name: str) -> Callable:
    """get_engine(name), and for SUMO also check that libsumo and netconvert are there (a
    SumoNotAvailableError naming the `sumo` extra otherwise)."""
    fn = get_engine(name)
    if name.strip().lower() == "sumo":
        from mixedplatoon.engines.sumo import require_sumo

        require_sumo()
    return fn


__all__ = ["ENGINES", "check_engine", "get_engine"]
