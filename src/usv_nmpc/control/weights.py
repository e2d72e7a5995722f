"""Validation of diagonal cost weights, shared by the OCP options and the missions."""
from __future__ import annotations

import numpy as np


def check_weights(v, n: int, name: str) -> tuple[float, ...]:
    """n finite non-negative weights (the diagonal of Q, R or Q_f) as a tuple, or a ValueError naming them."""
    arr = np.asarray(v, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be {n} finite weights >= 0 (a diagonal), got {v!r}")
    return tuple(float(x) for x in arr)
