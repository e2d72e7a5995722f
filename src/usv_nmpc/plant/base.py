"""The plant interface every experiment drives: a built-in Heron, a ROS-bridged boat, or yours.

Modelled on gymnasium's reset/step: `reset()` returns the first observation, `step(tau)` holds
the thrusts [N] for one sample time and returns the newest odometry.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..config import THRUST_MAX, THRUST_MIN, TS


@dataclass(frozen=True)
class Observation:
    """What the controller sees at one sample, plus the truth kept for metrics."""

    t: float  # time stamp of the newest odometry sample [s]
    nu: np.ndarray  # measured body velocities (u, v, r) [m/s, m/s, rad/s], noise included
    eta: np.ndarray  # measured pose (x, y, psi) [m, m, rad], world ENU
    true_nu: np.ndarray  # noise-free velocities (NaN where the plant cannot know them)
    true_eta: np.ndarray  # noise-free pose
    info: dict = field(default_factory=dict)  # plant-specific extras (e.g. stale-data flags)


@runtime_checkable
class Plant(Protocol):
    """Anything with these members can be identified and controlled by usv-nmpc."""

    ts: float  # sample time of step() [s]

    def reset(self) -> Observation: ...

    def step(self, tau) -> Observation: ...


def check_thrust(tau, lo: float = THRUST_MIN, hi: float = THRUST_MAX) -> np.ndarray:
    """Validate a (F_left, F_right) command in newtons; raise a ValueError that names the problem."""
    arr = np.asarray(tau, dtype=float)
    if arr.shape != (2,):
        raise ValueError(
            f"thrust command must have shape (2,) = (F_left, F_right) in N, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"thrust command must be finite, got {arr.tolist()}")
    bad = (arr < lo - 1e-9) | (arr > hi + 1e-9)
    if np.any(bad):
        names = ("F_left", "F_right")
        which = ", ".join(f"{names[i]}={arr[i]:.4g} N" for i in np.flatnonzero(bad))
        raise ValueError(f"thrust command outside [{lo}, {hi}] N: {which}")
    return arr


__all__ = ["Observation", "Plant", "check_thrust", "TS"]
