"""Finding Eclipse SUMO: libsumo (the optional extra ``sumo``) and its binaries."""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import sys
from pathlib import Path
from typing import Any


class SumoNotAvailableError(ImportError):
    """eclipse-sumo / libsumo are not installed (optional extra `sumo`)."""


def import_libsumo() -> Any:
    """The libsumo module, or SumoNotAvailableError naming the extra."""
    try:
        # libsumo prints a pyarrow version warning on import; it does not concern us.
        with contextlib.redirect_stdout(io.StringIO()):
            import libsumo
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise SumoNotAvailableError(
            "the SUMO engine needs eclipse-sumo and libsumo: pip install 'mixedplatoon[sumo]' "
            f"(import failed: {exc})"
        ) from exc
    return libsumo


def sumo_available() -> bool:
    """True if libsumo imports and the netconvert binary is found."""
    try:
        import_libsumo()
        binary_path("netconvert")
    except ImportError:
        return False
    return True


def require_sumo() -> None:
    """Raise SumoNotAvailableError (one line, naming the extra) unless libsumo imports and
    netconvert is found: called before any work is done or any folder is made."""
    import_libsumo()
    binary_path("netconvert")


def binary_path(name: str) -> str:
    """Path of a SUMO binary: $SUMO_HOME/bin, the eclipse-sumo wheel, the venv, then PATH."""
    candidates = []
    if os.environ.get("SUMO_HOME"):
        candidates.append(Path(os.environ["SUMO_HOME"]) / "bin" / name)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            import sumo as sumo_wheel  # the eclipse-sumo wheel

        candidates.append(Path(sumo_wheel.SUMO_HOME) / "bin" / name)
    except ImportError:
        pass
    candidates.append(Path(sys.executable).parent / name)
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return str(c)
    found = shutil.which(name)
    if found:
        return found
    raise SumoNotAvailableError(
        f"SUMO binary {name!r} not found (looked in {', '.join(map(str, candidates))} and PATH): "
        "pip install 'mixedplatoon[sumo]' or set SUMO_HOME"
    )
