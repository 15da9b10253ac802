"""Array aliases. The verifier core uses numpy (float64) only; torch stays in ``learning`` and ``networks.torch``.

Shapes are written in the docstrings: ``(..., n)`` for a batch of boxes or points of dimension ``n``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]
IndexArray = npt.NDArray[np.intp]
"""Positions into an array, as numpy's index functions (``flatnonzero``, ``argsort``) return them."""
