"""Heron thruster map: normalized /cmd_drive command <-> thrust [N] (thesis Table 4.1, heron.md).

The table is strictly increasing, so the piecewise-linear map has an exact piecewise-linear
inverse; a user of /cmd_drive who thinks in newtons goes through `thrust_to_command`.
"""
from __future__ import annotations

from bisect import bisect_right

import numpy as np

from ..config import CMD_TABLE, THRUST_TABLE

THRUST_CLAMP = 35.0  # the plugin clamps delivered thrust to [-35, 35] N (heron.md, "Thrusters")
CMD_LIMIT = 1.0  # /cmd_drive is clamped to [-1, 1] (heron.md, "Thrusters")

if not np.all(np.diff(CMD_TABLE) > 0) or not np.all(np.diff(THRUST_TABLE) > 0):
    raise RuntimeError("Table 4.1 must be strictly increasing in both columns to be invertible")

# Plain-float copies for the scalar fast path used inside the integrator.
_CMD = [float(c) for c in CMD_TABLE]
_THR = [float(t) for t in THRUST_TABLE]
_SLOPE = [(_THR[i + 1] - _THR[i]) / (_CMD[i + 1] - _CMD[i]) for i in range(len(_CMD) - 1)]
_LAST = len(_CMD) - 2


def _as_output(x: np.ndarray, like):
    """Return a Python float for scalar input, an array otherwise."""
    return float(x) if np.ndim(like) == 0 else x


def command_to_thrust(cmd):
    """Thrust [N] delivered for a normalized command (Table 4.1, linear interpolation).

    The command is clamped to [-1, 1] and the thrust to [-35, 35] N. Accepts a scalar or
    any array shape; returns a float for a scalar.
    """
    c = np.clip(np.asarray(cmd, dtype=float), -CMD_LIMIT, CMD_LIMIT)
    f = np.clip(np.interp(c, CMD_TABLE, THRUST_TABLE), -THRUST_CLAMP, THRUST_CLAMP)
    return _as_output(f, cmd)


def thrust_to_command(thrust):
    """Normalized command that yields `thrust` [N]: the inverse of Table 4.1.

    Piecewise-linear and monotonic; thrusts beyond [-19.88, 33.6] N map to -1 / +1.
    Accepts a scalar or any array shape; returns a float for a scalar.
    """
    f = np.asarray(thrust, dtype=float)
    c = np.interp(f, THRUST_TABLE, CMD_TABLE)
    return _as_output(c, thrust)


def command_to_thrust_scalar(c: float) -> float:
    """Scalar `command_to_thrust` in plain floats, for the integrator's inner loop."""
    if c >= CMD_LIMIT:
        c = CMD_LIMIT
    elif c <= -CMD_LIMIT:
        c = -CMD_LIMIT
    i = bisect_right(_CMD, c) - 1
    if i > _LAST:
        i = _LAST
    elif i < 0:
        i = 0
    f = _THR[i] + _SLOPE[i] * (c - _CMD[i])
    if f > THRUST_CLAMP:
        return THRUST_CLAMP
    if f < -THRUST_CLAMP:
        return -THRUST_CLAMP
    return f


__all__ = ["command_to_thrust", "thrust_to_command", "command_to_thrust_scalar", "THRUST_CLAMP"]
