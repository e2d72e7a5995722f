"""Velocity references of the thesis's tracking tasks (4.5.1-4.5.3), known in advance.

A `Reference` gives nu_ref(t) = (u_ref, v_ref, r_ref); the controller's window at t_k is
nu_ref(t_k + i Ts), i = 0..H (the future reference signal). Non-commanded components are 0 (4.5).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import TS

_AXIS = {"u": 0, "v": 1, "r": 2}


@dataclass(frozen=True)
class Sinusoid:
    """bias + amplitude sin(2 pi f t) on one velocity component, for t in [start, end)."""

    axis: str  # "u" (surge), "v" (sway), "r" (yaw rate)
    bias: float
    amplitude: float
    frequency: float  # [Hz]
    start: float = 0.0  # [s]
    end: float = float("inf")  # [s]


class Reference:
    """Piecewise sinusoidal velocity reference; components not covered are 0."""

    def __init__(self, pieces: list[Sinusoid], name: str = "reference"):
        for p in pieces:
            if p.axis not in _AXIS:
                raise ValueError(f"reference axis must be one of u, v, r; got {p.axis!r}")
        self.pieces = list(pieces)
        self.name = name

    def at(self, t) -> np.ndarray:
        """nu_ref at the times t (scalar or (N,)) -> (N, 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((t.size, 3))
        for p in self.pieces:
            m = (t >= p.start - 1e-9) & (t < p.end - 1e-9)
            out[m, _AXIS[p.axis]] = p.bias + p.amplitude * np.sin(2 * np.pi * p.frequency * t[m])
        return out

    def window(self, t_k: float, horizon: int, ts: float = TS) -> np.ndarray:
        """(H+1, 3): nu_ref(t_k), nu_ref(t_k + Ts), ..., nu_ref(t_k + H Ts)."""
        return self.at(t_k + ts * np.arange(horizon + 1))

    @property
    def axis(self) -> str:
        return self.pieces[0].axis if self.pieces else "u"


def constant(u: float = 0.0, v: float = 0.0, r: float = 0.0) -> Reference:
    return Reference([Sinusoid("u", u, 0.0, 0.0), Sinusoid("v", v, 0.0, 0.0), Sinusoid("r", r, 0.0, 0.0)], "constant")


def two_half(axis: str, duration: float, first: tuple[float, float, float], second: tuple[float, float, float],
             name: str) -> Reference:
    """(bias, amplitude, frequency) in the first half of the run, another in the second."""
    half = duration / 2
    return Reference([Sinusoid(axis, *first, start=0.0, end=half), Sinusoid(axis, *second, start=half)], name)


# The tasks of Section 4.5. (The thesis gives no run length; see experiments/velocity.py.)
def yaw_task(duration: float) -> Reference:
    """4.5.1: r_ref bias 0.6, amplitude 0.5, 0.3 Hz, then bias -0.6 (same amplitude and frequency)."""
    return two_half("r", duration, (0.6, 0.5, 0.3), (-0.6, 0.5, 0.3), "yaw")


def surge_task(duration: float) -> Reference:
    """4.5.2: u_ref bias 1.5, amplitude 0.75, 0.3 Hz, then bias -0.75, amplitude 0.75, 0.3 Hz."""
    return two_half("u", duration, (1.5, 0.75, 0.3), (-0.75, 0.75, 0.3), "surge")


def noisy_surge_task(duration: float | None = None) -> Reference:
    """4.5.3: u_ref bias 0.5, amplitude 2.0, 0.2 Hz."""
    return Reference([Sinusoid("u", 0.5, 2.0, 0.2)], "noisy-surge")


def noisy_yaw_task(duration: float | None = None) -> Reference:
    """4.5.3: r_ref bias 0, amplitude 1.5, 0.2 Hz."""
    return Reference([Sinusoid("r", 0.0, 1.5, 0.2)], "noisy-yaw")


def boat_scale(nu_min, nu_max) -> np.ndarray:
    """Per axis (u, v, r): the factor that carries the thesis's references from the Heron's Table 4.4
    ranges to another boat's, min(max_boat / max_Heron, min_boat / min_Heron), so a reference at a
    fraction of the Heron's range stays at most that fraction of the boat's on either side (1.0 on the Heron)."""
    from ..config import NU_MAX, NU_MIN

    lo, hi = np.asarray(nu_min, float), np.asarray(nu_max, float)
    k = np.minimum(hi / NU_MAX, np.where(lo < 0, lo / NU_MIN, hi / NU_MAX))
    if not np.all(np.isfinite(k) & (k > 0)):
        raise ValueError(f"velocity ranges {list(zip(lo, hi))} must hold 0 (min < 0 < max) to scale a reference")
    return k


def scaled(ref: Reference, scale) -> Reference:
    """The reference with each piece's bias and amplitude multiplied by its axis's factor (`boat_scale`)."""
    k = np.asarray(scale, float)
    if np.all(k == 1.0):
        return ref
    return Reference([Sinusoid(p.axis, p.bias * float(k[_AXIS[p.axis]]), p.amplitude * float(k[_AXIS[p.axis]]),
                               p.frequency, p.start, p.end) for p in ref.pieces], ref.name)
