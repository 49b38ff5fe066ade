"""Optional extras of the package and the one-line message for a missing one.

The core install (`pip install -e .`) runs the shipped experiments; training, SUMO, Ray and
ONNX export need an extra each. A missing extra is reported as
``<what> needs the `rl` extra: pip install 'mixedplatoon[rl]'``.
"""

from __future__ import annotations

# top-level import name -> extra that installs it
EXTRA_OF_MODULE: dict[str, str] = {
    "torch": "rl",
    "stable_baselines3": "rl",
    "libsumo": "sumo",
    "sumolib": "sumo",
    "sumo": "sumo",
    "traci": "sumo",
    "ray": "ray",
    "onnx": "onnx",
    "onnxruntime": "onnx",
    "numba": "numba",
}
EXTRA_PURPOSE = {
    "rl": "training (PyTorch, Stable-Baselines3)",
    "sumo": "the SUMO engine (eclipse-sumo, libsumo)",
    "ray": "Ray scale-out",
    "onnx": "ONNX export (onnx, onnxruntime)",
    "numba": "the compiled backend of the module decision (numba)",
}


class MissingExtraError(ImportError):
    """An optional extra that the asked-for work needs is not installed."""

    def __init__(self, extra: str, what: str = "this command", detail: str = ""):
        self.extra = extra
        msg = (f"{what} needs the `{extra}` extra ({EXTRA_PURPOSE.get(extra, extra)}): "
               f"pip install 'mixedplatoon[{extra}]'")
        super().__init__(msg + (f" ({detail})" if detail else ""))


def extra_for(exc: BaseException) -> str | None:
    """The extra whose absence caused ``exc`` (an ImportError), or None."""
    if isinstance(exc, MissingExtraError):
        return exc.extra
    if not isinstance(exc, ImportError):
        return None
    name = (getattr(exc, "name", None) or "").split(".")[0]
    if name in EXTRA_OF_MODULE:
        return EXTRA_OF_MODULE[name]
    text = str(exc)
    for module, extra in EXTRA_OF_MODULE.items():
        if f"'{module}'" in text or f"mixedplatoon[{extra}]" in text:
            return extra
    return None


def require(module: str, what: str) -> None:
    """Import ``module`` or raise MissingExtraError naming its extra."""
    import importlib

    try:
        importlib.import_module(module)
    except ImportError as exc:
        extra = EXTRA_OF_MODULE.get(module.split(".")[0])
        if extra is None:
            raise
        raise MissingExtraError(extra, what) from exc
