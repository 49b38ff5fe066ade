"""Intelligent Driver Model (Treiber, Hennecke, Helbing 2000) for HDVs (docs/spec.md §11):
re-exported from physics.hdv.idm, the model's one home (its parameters, presets, equations and
record), under the names the package has always imported from here."""

# the names and their list live in physics.hdv.idm (its __all__), once
from mixedplatoon.physics.hdv.idm import *  # noqa: F403
from mixedplatoon.physics.hdv.idm import __all__ as __all__
