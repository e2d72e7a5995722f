"""TwinBoat: a 45 kg twin-thruster boat in 3 DOF, the template for plugging your own simulator into usv-nmpc.

A plant needs `ts`, `reset()` and `step((F_left, F_right))` returning an Observation; `limits` is
optional but lets usv-nmpc scale excitation, normalization and NMPC bounds to the boat.
Full ahead (2 x 50 N) settles at u = 3.30 m/s, where X_u u + X_uu |u| u balances 100 N.
"""
import math

import numpy as np

from usv_nmpc.plant.base import Observation, PlantLimits, check_thrust

F_MAX = 50.0  # symmetric thrusters [N]


class TwinBoat:
    ts = 0.1  # sample time of step() [s]
    limits = PlantLimits(name="TwinBoat", F_left=(-F_MAX, F_MAX), F_right=(-F_MAX, F_MAX),
                         u=(-3.3, 3.3), v=(-1.43, 1.43), r=(-1.5, 1.5),  # steady-state extremes
                         hull_length=2.0, hull_beam=1.1)
    m, Iz, b2 = 45.0, 18.0, 0.45  # mass [kg], yaw inertia [kg m^2], thruster lever arm [m]
    X_u, X_uu, Y_v, Y_vv, N_r, N_rr = -10.0, -6.15, -25.0, -10.0, -12.0, -12.0  # damping (SNAME)
    Y_r, N_v = -4.0, -3.0  # cross damping: sway from yaw rate, yaw from sway
    lag = 0.15  # thruster time constant [s]

    def __init__(self, seed: int = 0, noise_std: float = 0.0, substeps: int = 10):
        self.seed, self.noise_std, self.substeps = seed, float(noise_std), int(substeps)
        self.reset()

    def _deriv(self, s, cmd):
        u, v, r, x, y, psi, fl, fr = s
        du = (self.m * v * r + self.X_u * u + self.X_uu * abs(u) * u + fl + fr) / self.m
        dv = (-self.m * u * r + self.Y_v * v + self.Y_vv * abs(v) * v + self.Y_r * r) / self.m
        dr = (self.N_r * r + self.N_rr * abs(r) * r + self.N_v * v + self.b2 * (fr - fl)) / self.Iz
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
        cmd = check_thrust(tau, -F_MAX, F_MAX)
        h, s = self.ts / self.substeps, self._s
        for _ in range(self.substeps):  # RK4
            k1 = self._deriv(s, cmd)
            k2 = self._deriv(s + 0.5 * h * k1, cmd)
            k3 = self._deriv(s + 0.5 * h * k2, cmd)
            k4 = self._deriv(s + h * k3, cmd)
            s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        t_cmd, self._s, self._k = round(self._k * self.ts, 9), s, self._k + 1
        return self._obs({"cmd_time": t_cmd, "thrust_delivered": s[6:8].copy()})
