"""Cost weights: validation, and the thesis's weights carried into another boat's units.

The thesis tuned its weights on the Heron, in SI units (Section 4.5: Q = 1e4 on (u, v, r),
R = 0.5 on each thrust; 4.6: each map's own). Read in the spirit of Bryson's rule, a weight is the
inverse square of an acceptable size of its output, and those sizes are the Heron's ranges: Table 4.4's
velocities and Table 4.1's thrusts. On another boat the same weights relative to its own ranges are

    Q_i' = Q_i / k_i^2,   R_j' = R_j / k_j^2,

with k the factor that carries a Heron range to the boat's, per axis: for (u, v, r) the factor the
velocity references are scaled by (`references.boat_scale`, so a tracking error at a fraction of the
reference weighs what it weighs on the Heron), for each thruster the same rule on Table 4.1,
min(max_boat / 33.6 N, min_boat / -19.88 N) (the thrust a boat can give in both directions, as a
multiple of the Heron's). On the Heron every k is exactly 1: the thesis's numbers, bit for bit.
The position outputs x, y (the map's metres) and cos psi, sin psi (no unit) keep their weights.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import THRUST_MAX, THRUST_MIN

# Section 4.5: the velocity NMPC's weights on the Heron (Table 4.4 velocities, Table 4.1 thrusts).
THESIS_VELOCITY_Q = (1e4, 1e4, 1e4)  # (u, v, r)
THESIS_VELOCITY_R = (0.5, 0.5)  # (F_left, F_right)


def check_weights(v, n: int, name: str) -> tuple[float, ...]:
    """n finite non-negative weights (the diagonal of Q, R or Q_f) as a tuple, or a ValueError naming them."""
    arr = np.asarray(v, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be {n} finite weights >= 0 (a diagonal), got {v!r}")
    return tuple(float(x) for x in arr)


def thrust_scale(tau_min, tau_max) -> np.ndarray:
    """Per thruster: min(max_boat / max_Heron, min_boat / min_Heron) against Table 4.1 (1.0 on the Heron)."""
    lo = np.broadcast_to(np.asarray(tau_min, float), (2,))
    hi = np.broadcast_to(np.asarray(tau_max, float), (2,))
    k = np.minimum(hi / THRUST_MAX, np.where(lo < 0, lo / THRUST_MIN, hi / THRUST_MAX))
    if not np.all(np.isfinite(k) & (k > 0)):
        raise ValueError(f"thrust ranges {list(zip(lo, hi))} must have a positive maximum to scale the weights")
    return k


@dataclass(frozen=True)
class BoatUnits:
    """Factors k from the Heron's ranges to a boat's: velocities (u, v, r) and thrusts (F_left, F_right)."""

    velocity: tuple[float, float, float] = (1.0, 1.0, 1.0)
    thrust: tuple[float, float] = (1.0, 1.0)
    boat: str = "Clearpath Heron"

    @classmethod
    def of(cls, boat) -> "BoatUnits":
        """The factors of a models.boat.BoatRecord (its velocity and thrust ranges)."""
        from .references import boat_scale

        lo = np.array([r[0] for r in boat.thrust])
        hi = np.array([r[1] for r in boat.thrust])
        return cls(tuple(float(x) for x in boat_scale(boat.nu_min, boat.nu_max)),
                   tuple(float(x) for x in thrust_scale(lo, hi)), boat.name)

    @property
    def is_identity(self) -> bool:
        return all(k == 1.0 for k in self.velocity + self.thrust)

    @staticmethod
    def _scaled(w, k) -> tuple[float, ...] | None:
        if w is None:
            return None
        k = np.asarray(k, float)
        if np.all(k == 1.0):
            return tuple(float(x) for x in w)  # exactly the given numbers
        return tuple(float(x) for x in np.asarray(w, float) / k ** 2)

    def velocity_weights(self, Q, R, Qf=None) -> tuple:
        """(Q, R, Qf) of the velocity OCP on (u, v, r) and (F_left, F_right) in this boat's units."""
        return self._scaled(Q, self.velocity), self._scaled(R, self.thrust), self._scaled(Qf, self.velocity)

    def position_weights(self, Q, R, Qf=None) -> tuple:
        """(Q, R, Qf) of the position OCP on (x, y, cos psi, sin psi, u, v, r) and the thrusts."""
        k = (1.0, 1.0, 1.0, 1.0) + self.velocity
        return self._scaled(Q, k), self._scaled(R, self.thrust), self._scaled(Qf, k)

    def to_dict(self) -> dict:
        return {"boat": self.boat, "velocity": list(self.velocity), "thrust": list(self.thrust)}


def weights_record(Q, R, Qf, source: str, units: BoatUnits | None = None) -> dict:
    """What metrics.json says about the weights a run used."""
    out = {"Q": list(Q), "R": list(R), "Qf": None if Qf is None else list(Qf), "source": source}
    if units is not None:
        out["factors"] = units.to_dict()
    return out
