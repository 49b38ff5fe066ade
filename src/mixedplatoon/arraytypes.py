"""Array types of the package's annotations: SI quantities as float arrays, or a plain float
where a function takes either (numpy broadcasts them alike)."""

from __future__ import annotations

from typing import Any, TypeAlias

import numpy.typing as npt

FloatArray: TypeAlias = npt.NDArray[Any]  # an array of SI values (m, s, m/s, m/s^2)
ArrayLike: TypeAlias = float | npt.NDArray[Any]  # a float or an array of them
