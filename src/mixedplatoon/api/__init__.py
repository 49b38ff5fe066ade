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

from mixedplatoon.api import base, field_data, learning, platoons, studies
from mixedplatoon.api.base import *  # noqa: F403
from mixedplatoon.api.field_data import *  # noqa: F403
from mixedplatoon.api.learning import *  # noqa: F403
from mixedplatoon.api.platoons import *  # noqa: F403
from mixedplatoon.api.studies import *  # noqa: F403

# each part lists its public names once, in its own __all__
__all__: list[str] = []
__all__ += base.__all__
__all__ += field_data.__all__
__all__ += learning.__all__
__all__ += platoons.__all__
__all__ += studies.__all__
