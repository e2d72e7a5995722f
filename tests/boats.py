"""A test boat whose ranges differ strongly from the Heron's (the tests put tests/ on sys.path: plant
spec "boats:Catamaran").

Catamaran: 3 x the Heron's thrust per thruster (-59.64 / 100.8 N, Table 4.1 times 3), a quarter of its
yaw-rate range (0.37 rad/s at full differential thrust against the Heron's 1.50), a yaw time constant
of 1.6 s at rest (the Heron: 1.7 s), 3 x its mass and surge damping (top speed 2.85 m/s, the Heron
2.74), no actuation latency, a 0.1 s thruster lag. The same 3-DOF structure as the Heron (heron.md),
so the identified Fossen model fits it; its declared ranges are its steady-state extremes.
"""
from __future__ import annotations

import math

import numpy as np

from usv_nmpc.config import THRUST_MAX, THRUST_MIN
from usv_nmpc.plant.base import Observation, PlantLimits, check_thrust

F_MIN, F_MAX = 3.0 * THRUST_MIN, 3.0 * THRUST_MAX  # -59.64 / 100.8 N per thruster


class Catamaran:
    ts = 0.1  # sample time of step() [s]
    limits = PlantLimits(name="Catamaran", F_left=(F_MIN, F_MAX), F_right=(F_MIN, F_MAX),
                         u=(-1.92, 2.85), v=(-1.0, 1.0), r=(-0.375, 0.375), hull_length=3.0, hull_beam=1.8)
    m, Iz, b2 = 90.0, 150.0, 0.5  # mass [kg], yaw inertia [kg m^2], thruster lever arm [m]
    X_u, X_uu, Y_v, Y_vv, N_r, N_rr = -45.0, -9.0, -60.0, -30.0, -96.0, -320.0  # damping (SNAME signs)
    lag = 0.1  # thruster time constant [s]

    def __init__(self, seed: int = 0, noise_std: float = 0.0, substeps: int = 10):
        self.seed, self.noise_std, self.substeps = seed, float(noise_std), int(substeps)
        self.reset()

    def _deriv(self, s, cmd):
        u, v, r, x, y, psi, fl, fr = s
        du = (self.m * v * r + self.X_u * u + self.X_uu * abs(u) * u + fl + fr) / self.m
        dv = (-self.m * u * r + self.Y_v * v + self.Y_vv * abs(v) * v) / self.m
        dr = (self.N_r * r + self.N_rr * abs(r) * r + self.b2 * (fr - fl)) / self.Iz
        c, sn = math.cos(psi), math.sin(psi)
        return np.array([du, dv, dr, c * u - sn * v, sn * u + c * v, r,
                         (cmd[0] - fl) / self.lag, (cmd[1] - fr) / self.lag])

    def _obs(self, info):
        nu = self._s[:3] + self._rng.normal(0.0, self.noise_std, 3) if self.noise_std > 0 else self._s[:3].copy()
        return Observation(t=round(self._k * self.ts, 9), nu=nu, eta=self._s[3:6].copy(),
                           true_nu=self._s[:3].copy(), true_eta=self._s[3:6].copy(), info=info)

    def reset(self) -> Observation:
        self._k, self._s = 0, np.zeros(8)  # (u, v, r, x, y, psi, F_left, F_right)
        self._rng = np.random.default_rng(self.seed)
        return self._obs({})

    def step(self, tau) -> Observation:
        cmd = check_thrust(tau, F_MIN, F_MAX)
        h, s = self.ts / self.substeps, self._s
        for _ in range(self.substeps):  # RK4
            k1 = self._deriv(s, cmd)
            k2 = self._deriv(s + 0.5 * h * k1, cmd)
            k3 = self._deriv(s + 0.5 * h * k2, cmd)
            k4 = self._deriv(s + h * k3, cmd)
            s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        t_cmd, self._s, self._k = round(self._k * self.ts, 9), s, self._k + 1
        return self._obs({"cmd_time": t_cmd})
