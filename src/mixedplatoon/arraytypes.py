"""Array types of the package's annotations: SI quantities as float64 arrays, or anything numpy
turns into one."""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

FloatArray: TypeAlias = npt.NDArray[np.float64]  # an array of SI values (m, s, m/s, m/s^2)
ArrayLike: TypeAlias = npt.ArrayLike  # a float, a sequence or an array, converted with asarray
