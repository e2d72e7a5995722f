"""Min-max scaling to [-1, 1] from known physical limits (thesis eqs. 4.3-4.6, Table 4.4)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import NU_MAX, NU_MIN, TAU_MAX, TAU_MIN


@dataclass(frozen=True)
class MinMaxScaler:
    """z~ = (z - mu) / sigma with mu the centre and sigma the half-range of [z_min, z_max]."""

    lo: tuple[float, ...]
    hi: tuple[float, ...]

    def __post_init__(self):
        lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
        if lo.shape != hi.shape or np.any(hi <= lo):
            raise ValueError(f"normalization limits need lo < hi elementwise, got lo={self.lo}, hi={self.hi}")

    @property
    def mu(self) -> np.ndarray:  # eq. (4.3)
        return (np.asarray(self.hi) + np.asarray(self.lo)) / 2.0

    @property
    def sigma(self) -> np.ndarray:  # eq. (4.3)
        return (np.asarray(self.hi) - np.asarray(self.lo)) / 2.0

    def normalize(self, z):  # eq. (4.5)
        return (np.asarray(z, float) - self.mu) / self.sigma

    def denormalize(self, z_tilde):  # eq. (4.6)
        return np.asarray(z_tilde, float) * self.sigma + self.mu

    def to_dict(self) -> dict:
        return {"lo": list(map(float, self.lo)), "hi": list(map(float, self.hi))}

    @classmethod
    def from_dict(cls, d: dict) -> "MinMaxScaler":
        return cls(tuple(d["lo"]), tuple(d["hi"]))


@dataclass(frozen=True)
class Normalization:
    """The pair of scalers every learned model carries: velocities and thrusts."""

    nu: MinMaxScaler = MinMaxScaler(tuple(NU_MIN), tuple(NU_MAX))  # Table 4.4 (u, v, r)
    tau: MinMaxScaler = MinMaxScaler(tuple(TAU_MIN), tuple(TAU_MAX))  # Table 4.4 (F1, F2)

    def to_dict(self) -> dict:
        return {"nu": self.nu.to_dict(), "tau": self.tau.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalization":
        return cls(MinMaxScaler.from_dict(d["nu"]), MinMaxScaler.from_dict(d["tau"]))
