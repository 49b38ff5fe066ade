"""Data files shipped with the package (data slice, split, calibrated IDM)."""
