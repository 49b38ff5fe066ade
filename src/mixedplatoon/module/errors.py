"""Errors and names of the module contract (the bottom of the module package)."""

from __future__ import annotations

MODULE_FORMAT = "mixedplatoon-module-v1"
# Observation layouts. 'accels' was called 'v2' before; the old name is still read (cards
# written before the rename) and means the same layout. Reward variants (env.reward) have their
# own names: the reward 'v2' is not this layout.
OBS_VARIANTS = ("paper", "accels")
LEGACY_OBS_VARIANTS = {"v2": "accels"}
ACTION_VARIANTS = ("direct", "direct-capped", "residual-ctgff")


class ModuleError(ValueError):
    """A module size, file, card or state that cannot be used (names the file and field)."""


class ObservationError(ModuleError):
    """An unknown observation variant or inconsistent state arrays."""


class ActionError(ModuleError):
    """An unknown action variant or invalid gains."""


class CardError(ModuleError):
    """A model card field that is missing, of the wrong type or out of range."""


class ActionCardError(CardError, ActionError):
    """A card's action law (action_variant, action_gains) that cannot be used."""
