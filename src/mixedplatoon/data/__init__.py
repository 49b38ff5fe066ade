"""Field data: loaders (set A, set B, raw NGSIM, plain pair CSV), validation, extraction,
the fixed train/held-out split and the slice shipped inside the package."""

from mixedplatoon.data.model import DataError, FieldPlatoon, VehicleTrack

__all__ = ["DataError", "FieldPlatoon", "VehicleTrack"]
