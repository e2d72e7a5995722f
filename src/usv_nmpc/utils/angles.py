"""Angle helpers shared by every layer."""
from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Angle(s) wrapped to (-pi, pi] (the range of atan2)."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)
