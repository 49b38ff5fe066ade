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
EXTRA_PACKAGES = {
    "rl": "torch, stable-baselines3",
    "sumo": "eclipse-sumo, libsumo",
    "ray": "ray",
    "onnx": "onnx, onnxruntime",
    "numba": "numba",
}


class MissingExtraError(ImportError):
    """Optional extras that the asked-for work needs are not installed."""

    def __init__(self, extra: str | tuple[str, ...], what: str = "this command",
                 detail: str = ""):
        extras = (extra,) if isinstance(extra, str) else tuple(extra)
        self.extra = extras[0]
        self.extras = extras
        names = " and ".join(f"`{e}`" for e in extras)
        packages = "; ".join(EXTRA_PACKAGES.get(e, e) for e in extras)
        msg = (f"{what} needs the {names} extra{'s' if len(extras) > 1 else ''} ({packages}): "
               f"pip install 'mixedplatoon[{','.join(extras)}]'")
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


def require(*modules: str, what: str) -> None:
    """Import each module, or raise one MissingExtraError naming every missing extra."""
    import importlib

    missing: list[str] = []
    for module in modules:
        try:
            importlib.import_module(module)
        except ImportError:
            extra = EXTRA_OF_MODULE.get(module.split(".")[0])
            if extra is None:
                raise
            if extra not in missing:
                missing.append(extra)
    if missing:
        raise MissingExtraError(tuple(missing), what)
