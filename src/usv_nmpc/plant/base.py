"""The plant interface every experiment drives: a built-in Heron, a ROS-bridged boat, or yours.

Modelled on gymnasium's reset/step: `reset()` returns the first observation, `step(tau)` holds
the thrusts [N] for one sample time and returns the newest odometry. A plant may declare its
`limits` (a `PlantLimits`): thrust bounds per thruster, expected velocity ranges, hull size.
"""
from __future__ import annotations

import math
import reprlib
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..config import THRUST_MAX, THRUST_MIN, TS
from ..utils.errors import DataError


@dataclass(frozen=True)
class Observation:
    """What the controller sees at one sample, plus the truth kept for metrics."""

    t: float  # time stamp of the newest odometry sample [s]
    nu: np.ndarray  # measured body velocities (u, v, r) [m/s, m/s, rad/s], noise included
    eta: np.ndarray  # measured pose (x, y, psi) [m, m, rad], world ENU
    true_nu: np.ndarray  # noise-free velocities (NaN where the plant cannot know them)
    true_eta: np.ndarray  # noise-free pose
    info: dict = field(default_factory=dict)  # plant-specific extras (e.g. stale-data flags)


def _range(owner: str, name: str, value, required: bool) -> tuple[float, float] | None:
    if value is None:
        if required:
            raise ValueError(f"{owner}.{name} is required: (min, max)")
        return None
    try:
        lo, hi = (float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name} must be two numbers (min, max), got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"{owner}.{name} must be finite with min < max, got ({lo}, {hi})")
    return (lo, hi)


@dataclass(frozen=True)
class PlantLimits:
    """What a boat can do, declared by the boat: everything downstream reads its bounds from here.

    Thrust bounds are per thruster [N]; the velocity ranges (surge u [m/s], sway v [m/s], yaw
    rate r [rad/s]) are the expected operating ranges (used for normalization and task scaling),
    optional as a whole; the hull size [m] is for drawing only.
    """

    name: str  # the boat, as reports name it
    F_left: tuple[float, float]  # (min, max) thrust of thruster 1, left [N]
    F_right: tuple[float, float]  # (min, max) thrust of thruster 2, right [N]
    u: tuple[float, float] | None = None  # expected surge range [m/s]
    v: tuple[float, float] | None = None  # expected sway range [m/s]
    r: tuple[float, float] | None = None  # expected yaw-rate range [rad/s]
    hull_length: float | None = None  # overall length [m]
    hull_beam: float | None = None  # overall beam [m]

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"PlantLimits.name must be a non-empty string, got {self.name!r}")
        for key in ("F_left", "F_right", "u", "v", "r"):
            object.__setattr__(self, key, _range("PlantLimits", key, getattr(self, key), key.startswith("F_")))
        given = [k for k in ("u", "v", "r") if getattr(self, k) is not None]
        if given and len(given) != 3:
            raise ValueError(f"PlantLimits: give all three velocity ranges (u, v, r) or none, got only {given}")
        for key in ("hull_length", "hull_beam"):
            val = getattr(self, key)
            if val is not None:
                val = float(val)
                if not (math.isfinite(val) and val > 0):
                    raise ValueError(f"PlantLimits.{key} must be a positive length in m, got {val}")
                object.__setattr__(self, key, val)

    @property
    def tau_min(self) -> np.ndarray:
        """(F_left, F_right) lower bounds [N]."""
        return np.array([self.F_left[0], self.F_right[0]])

    @property
    def tau_max(self) -> np.ndarray:
        """(F_left, F_right) upper bounds [N]."""
        return np.array([self.F_left[1], self.F_right[1]])

    @property
    def has_velocity_ranges(self) -> bool:
        return self.u is not None

    @property
    def nu_min(self) -> np.ndarray | None:
        """(u, v, r) lower ends of the expected ranges, or None when the boat declares none."""
        return None if self.u is None else np.array([self.u[0], self.v[0], self.r[0]])

    @property
    def nu_max(self) -> np.ndarray | None:
        return None if self.u is None else np.array([self.u[1], self.v[1], self.r[1]])

    def to_dict(self) -> dict:
        """Plain JSON data (ranges as [min, max] lists, absent ones as null)."""
        out: dict[str, Any] = {"name": self.name}
        for key in ("F_left", "F_right", "u", "v", "r"):
            val = getattr(self, key)
            out[key] = None if val is None else [val[0], val[1]]
        out["hull_length"] = self.hull_length
        out["hull_beam"] = self.hull_beam
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "PlantLimits":
        """Inverse of to_dict; an unknown key or a bad value raises ValueError naming it."""
        if not isinstance(d, dict):
            raise ValueError(f"plant limits must be a JSON object, got {type(d).__name__}")
        known = {"name", "F_left", "F_right", "u", "v", "r", "hull_length", "hull_beam"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"plant limits: unknown key(s) {unknown}; expected {sorted(known)}")
        missing = sorted({"name", "F_left", "F_right"} - set(d))
        if missing:
            raise ValueError(f"plant limits: missing key(s) {missing}")
        return cls(**d)


@runtime_checkable
class Plant(Protocol):
    """Anything with these members can be identified and controlled by usv-nmpc.

    Optional members: `limits` (a PlantLimits, attribute or property; read it with
    `plant_limits(plant)`) and `close()`.
    """

    ts: float  # sample time of step() [s]

    def reset(self) -> Observation: ...

    def step(self, tau) -> Observation: ...


def plant_limits(plant) -> PlantLimits | None:
    """The limits a plant declares, or None when it declares none (downstream derives them from data)."""
    lim = getattr(plant, "limits", None)
    if callable(lim) and not isinstance(lim, PlantLimits):
        lim = lim()
    if lim is None or isinstance(lim, PlantLimits):
        return lim
    if isinstance(lim, dict):
        return PlantLimits.from_dict(lim)
    raise ValueError(f"{type(plant).__name__}.limits must be a PlantLimits (or None), got {type(lim).__name__}")


def check_thrust(tau, lo=THRUST_MIN, hi=THRUST_MAX) -> np.ndarray:
    """Validate a (F_left, F_right) command in newtons; raise a ValueError that names the problem.

    `lo` / `hi` are one bound for both thrusters or a (left, right) pair each.
    """
    try:
        arr = np.asarray(tau, dtype=float)
    except (TypeError, ValueError, OverflowError):  # text, complex, ragged, a 400-digit integer
        raise ValueError(f"thrust command must be two numbers (F_left, F_right) in N, "
                         f"got {reprlib.repr(tau)}") from None
    if arr.shape != (2,):
        raise ValueError(
            f"thrust command must have shape (2,) = (F_left, F_right) in N, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"thrust command must be finite, got {arr.tolist()}")
    lo_a = np.broadcast_to(np.asarray(lo, dtype=float), (2,))
    hi_a = np.broadcast_to(np.asarray(hi, dtype=float), (2,))
    bad = (arr < lo_a - 1e-9) | (arr > hi_a + 1e-9)
    if np.any(bad):
        names = ("F_left", "F_right")
        if np.ndim(lo) == 0 and np.ndim(hi) == 0:
            which = ", ".join(f"{names[i]}={arr[i]:.4g} N" for i in np.flatnonzero(bad))
            raise ValueError(f"thrust command outside [{lo}, {hi}] N: {which}")
        which = ", ".join(f"{names[i]}={arr[i]:.4g} N outside [{lo_a[i]:g}, {hi_a[i]:g}] N"
                          for i in np.flatnonzero(bad))
        raise ValueError(f"thrust command out of range: {which}")
    return arr


def check_observation(obs, step: int | None = None, prev_t: float | None = None) -> None:
    """Raise PlantOutputError if a plant's observation is unusable: wrong type or shape, NaN, time going back.

    `step` is the step index for the message (None = the observation from reset()); `prev_t` the
    previous observation's time stamp. A repeated time stamp (a stale sample) is allowed.
    """
    where = "reset()" if step is None else f"step {step}"
    if not isinstance(obs, Observation):
        raise PlantOutputError(f"plant {where} returned {type(obs).__name__}, expected an Observation")
    try:
        t = float(obs.t)
    except (TypeError, ValueError):
        raise PlantOutputError(f"plant {where}: time stamp t={obs.t!r} is not a number") from None
    if not math.isfinite(t):
        raise PlantOutputError(f"plant {where}: time stamp t={t} is not finite")
    for name in ("nu", "eta"):
        arr = np.asarray(getattr(obs, name), dtype=float)
        if arr.shape != (3,):
            raise PlantOutputError(f"plant {where}: {name} must have shape (3,), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise PlantOutputError(f"plant {where}: {name} is not finite: {arr.tolist()}")
    if prev_t is not None and t < prev_t - 1e-9:
        raise PlantOutputError(f"plant {where}: time stamp went backwards, t={t:.6g} s after t={prev_t:.6g} s")


class PlantOutputError(DataError):
    """A plant handed back something unusable (NaN, wrong shape, time going backwards)."""


__all__ = ["Observation", "Plant", "PlantLimits", "PlantOutputError", "plant_limits", "check_thrust",
           "check_observation", "TS"]
