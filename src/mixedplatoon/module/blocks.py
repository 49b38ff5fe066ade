"""Extra observation blocks: the extension point of the observation layout.

A block appends ``size(k)`` columns after the layout variant's own columns. It is named in the
model card (``obs_extra``), so a card that names a block this package does not know is refused
(module.card). A block is stateful per decision (e.g. a history of the module leader's
acceleration): ``start(n_rows, k)`` returns its state at reset, ``fill(state, out, quantities)``
writes its columns of one step into ``out`` (n_rows, size(k)), and ``reset_rows(state, mask)``
clears the rows of episodes that restart. ``quantities`` is a dict of (B, k) float arrays
'speed', 'gap', 'dv', 'dd', 'prev_accel' (each CAV's latest acceleration) and (B,)
'leader_accel', SI units, 'step' (steps since the episode / run start: scalar, per row
or None when unknown) and 'v2x_ahead' (module.v2x: the connected vehicle ahead's speed,
latest acceleration and spacing to the subsystem leader, (B,) each, or None).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mixedplatoon.module.errors import ObservationError


@dataclass(frozen=True)
class ObservationBlock:
    name: str
    size: Callable[[int], int]
    start: Callable[[int, int], Any]
    fill: Callable[[Any, np.ndarray, dict], None]
    reset_rows: Callable[[Any, np.ndarray], None]
    doc: str = ""


BLOCKS: dict[str, ObservationBlock] = {}


def register_block(block: ObservationBlock) -> ObservationBlock:
    """Make ``block`` available to layouts and cards under ``block.name``."""
    BLOCKS[block.name] = block
    return block


def get_block(name: str) -> ObservationBlock:
    if isinstance(name, str) and name not in BLOCKS and name.startswith("leader_history:"):
        from mixedplatoon.module.history import HistorySpec  # parametrised: H and spacing

        return register_block(ObservationBlock(**HistorySpec.from_block_name(name).block_parts()))
    if name == "v2x_ahead" and name not in BLOCKS:
        from mixedplatoon.module.v2x import block_parts  # the V2X option (module.v2x)

        return register_block(ObservationBlock(**block_parts()))
    try:
        return BLOCKS[name]
    except (KeyError, TypeError):
        known = ", ".join(sorted(BLOCKS)) or "none registered"
        raise ObservationError(f"unknown observation block {name!r} (known: {known})") from None
