"""Saturation of a closed-loop run: how often a thruster sat at a bound of the NMPC.

Where a thruster is at its bound, the command is set by the boat, not by the predictor: a run
that saturates most of the time measures the thrusters. The share counts the updates at which
either thruster is within SATURATION_BAND of its range from a bound the NMPC used; updates the
loop skipped (a stale observation: zero thrust, no solve) are left out.
"""
from __future__ import annotations

import numpy as np

SATURATION_BAND = 0.01  # "at a bound": within 1 % of the thruster's range from it
MEASURES_THE_THRUSTERS = 0.5  # a run saturated for more than this share measures the thrusters, not the model


def saturation(tau, lo, hi, band: float = SATURATION_BAND, keep=None) -> dict:
    """{"share", "left", "right", "updates", "band"} of the thrusts tau (N, 2) [N] against the bounds lo, hi
    (one value or a (left, right) pair each); keep (N,) bool selects the updates that count."""
    tau = np.asarray(tau, float).reshape(-1, 2)
    if keep is not None:
        tau = tau[np.asarray(keep, bool)]
    lo = np.broadcast_to(np.asarray(lo, float), (2,))
    hi = np.broadcast_to(np.asarray(hi, float), (2,))
    if not np.all(hi > lo):
        raise ValueError(f"thrust bounds must satisfy min < max, got [{lo.tolist()}, {hi.tolist()}] N")
    if not 0.0 <= band < 0.5:
        raise ValueError(f"saturation band must be a fraction in [0, 0.5), got {band}")
    margin = band * (hi - lo)
    near = (tau <= lo + margin) | (tau >= hi - margin)
    n = len(tau)
    frac = (lambda a: float(np.mean(a)) if n else float("nan"))  # noqa: E731
    return {"share": frac(near.any(axis=1)), "left": frac(near[:, 0]), "right": frac(near[:, 1]), "updates": int(n),
            "band": float(band)}


def run_saturation(tau, status, thrust_box, stale_status: int | None = None) -> dict:
    """`saturation` of a run's applied thrusts with the NMPC's (lbu, ubu), without its stale updates."""
    lo, hi = thrust_box
    keep = None if stale_status is None else np.asarray(status) != stale_status
    return saturation(tau, lo, hi, keep=keep)


__all__ = ["MEASURES_THE_THRUSTERS", "SATURATION_BAND", "run_saturation", "saturation"]
