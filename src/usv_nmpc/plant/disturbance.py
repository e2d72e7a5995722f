"""Environmental disturbances for the built-in Heron: tau_wind + tau_wave of thesis eq. (2.3).

The thesis runs had none (heron.md, "Rigid body"), so everything here defaults to zero and the
plant skips it entirely. Three simple, documented pieces can be switched on:

- Ocean current: a world-frame (ENU) velocity V_c(t) = V_0 + A sin(2 pi t / T). It enters the
  damping through the relative velocity nu_r = nu - R(psi)^T V_c (irrotational current, zero added
  mass, so the rigid-body Coriolis keeps the absolute nu; Fossen 2011 eq. 10.1); the kinematics
  and the odometry use the absolute (over-ground) velocity. With no thrust the boat ends up
  drifting with the current.
- Wind: a constant world-frame force (F_x, F_y) and yaw moment N, rotated into the body frame at
  every evaluation (so its body-frame components change as the boat turns).
- Wave drift: a slowly varying zero-mean world-frame force and yaw moment, each a sum of
  `wave_components` sinusoids with random frequencies (periods within `wave_period_range`) and
  random phases drawn from a seeded generator; amplitudes are scaled so each channel has the
  requested standard deviation. A sum of sinusoids is a smooth function of time, so the result
  does not depend on the integrator's step layout.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _finite_pair(name: str, value) -> tuple[float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"Disturbance.{name} must be two finite numbers (world x, y), got {value!r}")
    return float(arr[0]), float(arr[1])


@dataclass(frozen=True)
class Disturbance:
    """Current, wind and wave-drift settings; all zero (off) by default, as in the thesis runs."""

    current_velocity: tuple[float, float] = (0.0, 0.0)  # mean current, world ENU [m/s]; thesis eq. 2.3 has none
    current_amplitude: tuple[float, float] = (0.0, 0.0)  # amplitude of its slow sinusoidal variation [m/s]
    current_period: float = 120.0  # period of that variation [s]; slow compared with the boat (~2 s)
    wind_force: tuple[float, float] = (0.0, 0.0)  # constant wind force, world ENU [N] (tau_wind)
    wind_moment: float = 0.0  # constant wind yaw moment [N m], counter-clockwise positive
    wave_force_std: float = 0.0  # std of the wave-drift force per world axis [N] (tau_wave)
    wave_moment_std: float = 0.0  # std of the wave-drift yaw moment [N m]
    wave_period_range: tuple[float, float] = (8.0, 60.0)  # periods of the drift components [s]: slow drift
    wave_components: int = 8  # sinusoids per channel; enough for an irregular-looking signal
    seed: int | None = None  # wave-drift seed; None derives it from the plant's seed

    def __post_init__(self):
        object.__setattr__(self, "current_velocity", _finite_pair("current_velocity", self.current_velocity))
        object.__setattr__(self, "current_amplitude", _finite_pair("current_amplitude", self.current_amplitude))
        object.__setattr__(self, "wind_force", _finite_pair("wind_force", self.wind_force))
        lo, hi = _finite_pair("wave_period_range", self.wave_period_range)
        if not (0.0 < lo <= hi):
            raise ValueError(f"Disturbance.wave_period_range must satisfy 0 < min <= max [s], got {(lo, hi)}")
        object.__setattr__(self, "wave_period_range", (lo, hi))
        for name in ("current_period",):
            val = float(getattr(self, name))
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"Disturbance.{name} must be a positive number of seconds, got {val}")
        for name in ("wind_moment", "wave_force_std", "wave_moment_std"):
            val = float(getattr(self, name))
            if not math.isfinite(val):
                raise ValueError(f"Disturbance.{name} must be finite, got {val}")
        if self.wave_force_std < 0 or self.wave_moment_std < 0:
            raise ValueError(
                f"Disturbance wave std must be >= 0, got force {self.wave_force_std}, "
                f"moment {self.wave_moment_std}"
            )
        if int(self.wave_components) < 1:
            raise ValueError(f"Disturbance.wave_components must be >= 1, got {self.wave_components}")

    @property
    def active(self) -> bool:
        """True when any part is non-zero; an inactive disturbance costs nothing in the plant."""
        return any(
            (
                any(self.current_velocity),
                any(self.current_amplitude),
                any(self.wind_force),
                self.wind_moment != 0.0,
                self.wave_force_std > 0.0,
                self.wave_moment_std > 0.0,
            )
        )

    def realize(self, rng: np.random.Generator | int) -> "DisturbanceField":
        """Draw the wave-drift components; `self.seed`, when set, takes precedence over `rng`."""
        if self.seed is not None:
            rng = np.random.default_rng(self.seed)
        elif not isinstance(rng, np.random.Generator):
            rng = np.random.default_rng(rng)
        return DisturbanceField(self, rng)


class DisturbanceField:
    """One realization of a Disturbance: world-frame current and force as functions of time."""

    def __init__(self, cfg: Disturbance, rng: np.random.Generator):
        self.cfg = cfg
        self._v0x, self._v0y = cfg.current_velocity
        self._ax, self._ay = cfg.current_amplitude
        self._w_cur = 2.0 * math.pi / cfg.current_period
        self._fx, self._fy = cfg.wind_force
        self._nz = float(cfg.wind_moment)
        k = int(cfg.wave_components)
        lo, hi = cfg.wave_period_range
        # Frequencies uniform in [1/hi, 1/lo] per channel (x force, y force, yaw moment).
        freq = rng.uniform(1.0 / hi, 1.0 / lo, size=(3, k))
        self._omega = 2.0 * math.pi * freq
        self._phase = rng.uniform(0.0, 2.0 * math.pi, size=(3, k))
        # Each sinusoid of amplitude a has variance a^2/2; k of them with random phases: k a^2 / 2.
        scale = math.sqrt(2.0 / k)
        self._amp = np.array([cfg.wave_force_std, cfg.wave_force_std, cfg.wave_moment_std]) * scale
        self._waves = bool(cfg.wave_force_std > 0 or cfg.wave_moment_std > 0)

    def __call__(self, t: float) -> tuple[float, float, float, float, float]:
        """(V_x, V_y, F_x, F_y, N) at time t: current [m/s] and force [N, N m], world ENU."""
        s = math.sin(self._w_cur * t)
        vx = self._v0x + self._ax * s
        vy = self._v0y + self._ay * s
        fx, fy, nz = self._fx, self._fy, self._nz
        if self._waves:
            w = np.sin(self._omega * t + self._phase).sum(axis=1) * self._amp
            fx += float(w[0])
            fy += float(w[1])
            nz += float(w[2])
        return vx, vy, fx, fy, nz


__all__ = ["Disturbance", "DisturbanceField"]
