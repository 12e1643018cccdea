"""Array type aliases for annotations (numpy ships its own types: numpy.typing).

One place for them, so that every package annotates arrays the same way.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

#: Any float64 array (shapes are in the docstrings and comments).
FloatArray: TypeAlias = npt.NDArray[np.float64]
#: A bool array (masks, flags per sub-UAV).
BoolArray: TypeAlias = npt.NDArray[np.bool_]
#: An integer index array.
IntArray: TypeAlias = npt.NDArray[np.intp]

__all__ = ["BoolArray", "FloatArray", "IntArray"]
