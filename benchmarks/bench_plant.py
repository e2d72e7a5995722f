"""Wall time of the built-in Heron plant over the thesis training length (764.1 s = 7641 steps).

Prints the time and real-time factor of the default plant (0.05 s latency), the ideal plant
(no latency), the plant with every disturbance on, and a naive numpy RK4 of the same equations
(run on a tenth of the length and scaled per step) as the baseline of the ratio. The naive run
also checks that both implementations agree.

    .venv/bin/python benchmarks/bench_plant.py
"""
from __future__ import annotations

import time

import numpy as np

from usv_nmpc.config import CMD_TABLE, THRUST_TABLE, TS
from usv_nmpc.plant import Disturbance, HeronParams, HeronPlant

N_STEPS = 7641  # thesis 4.2: 764.1 s of training data at Ts = 0.1 s


def thrust_sequence(n: int, seed: int = 0) -> np.ndarray:
    """Event-like (sinusoid / constant / break) thrusts [N] in the plant's range."""
    rng = np.random.default_rng(seed)
    out = np.zeros((n, 2))
    k = 0
    while k < n:
        d = int(rng.integers(20, 120))
        t = np.arange(d) * TS
        kind = rng.integers(3)
        if kind == 0:
            f = rng.uniform(0.05, 0.5)
            a = rng.uniform(5, 20)
            b = rng.uniform(0, 12)
            seg = np.stack([b + a * np.sin(2 * np.pi * f * t), b + a * np.sin(2 * np.pi * f * t + 1.0)], 1)
        elif kind == 1:
            seg = np.tile(rng.uniform(-19.88, 33.6, 2), (d, 1))
        else:
            seg = np.zeros((d, 2))
        m = min(d, n - k)
        out[k:k + m] = np.clip(seg[:m], -19.88, 33.6)
        k += m
    return out


def run_plant(plant: HeronPlant, taus: np.ndarray):
    plant.reset()
    t = time.perf_counter()
    nus = np.empty((len(taus), 3))
    for k, tau in enumerate(taus):
        nus[k] = plant.step(tau).true_nu
    return time.perf_counter() - t, nus


def naive_numpy(taus: np.ndarray, p: HeronParams, latency: float) -> tuple[float, np.ndarray]:
    """Straightforward numpy-array RK4 of the same chain (latency a multiple of the substep)."""
    n_sub = int(round(TS / p.substep))
    h = TS / n_sub
    lag_sub = int(round(latency / h))
    cmds = np.clip(np.interp(taus, THRUST_TABLE, CMD_TABLE), -1, 1)
    m, iz, b = p.m, p.Iz, p.half_beam

    def f(s, q):
        u, v, r, x, y, psi = s[:6]
        c = np.clip(s[6:8], -1, 1)
        fl, fr = np.clip(np.interp(c, CMD_TABLE, THRUST_TABLE), -35, 35)
        R = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
        M = np.array([m, m, iz])
        C = np.array([m * v * r, -m * u * r, 0.0])
        D = np.array([p.X_u * u + p.X_uu * abs(u) * u, p.Y_v * v + p.Y_vv * abs(v) * v,
                      p.N_r * r + p.N_rr * abs(r) * r])
        tau = np.array([fl + fr, 0.0, b * (fr - fl)])
        dnu = (C + D + tau) / M
        return np.concatenate([dnu, R @ s[:3], (q - s[6:8]) / p.thruster_time_constant])

    s = np.zeros(8)
    nus = np.empty((len(taus), 3))
    t = time.perf_counter()
    for k in range(len(taus)):
        for i in range(n_sub):
            j = k * n_sub + i - lag_sub  # substep index of the command in effect
            q = cmds[j // n_sub] if j >= 0 else np.zeros(2)
            k1 = f(s, q)
            k2 = f(s + 0.5 * h * k1, q)
            k3 = f(s + 0.5 * h * k2, q)
            k4 = f(s + h * k3, q)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        nus[k] = s[:3]
    return time.perf_counter() - t, nus


def main() -> None:
    taus = thrust_sequence(N_STEPS)
    sim_s = N_STEPS * TS
    t_def, nu_def = run_plant(HeronPlant(), taus)
    t_ideal, _ = run_plant(HeronPlant(latency=0.0), taus)
    dist = Disturbance(current_velocity=(0.2, -0.1), current_amplitude=(0.05, 0.05),
                       wind_force=(3.0, 1.0), wind_moment=0.2, wave_force_std=2.0, wave_moment_std=0.3)
    t_dist, _ = run_plant(HeronPlant(disturbance=dist, noise_std=0.1), taus)
    n_naive = N_STEPS // 10
    t_naive, nu_naive = naive_numpy(taus[:n_naive], HeronParams(), latency=0.05)
    t_naive_full = t_naive * N_STEPS / n_naive
    agree = float(np.max(np.abs(nu_naive - nu_def[:n_naive])))

    print(f"simulated time: {sim_s:.1f} s ({N_STEPS} steps of {TS} s, RK4 substep {HeronParams().substep} s)")
    print(f"default plant (latency 0.05 s): {t_def:.3f} s wall, real-time factor {sim_s / t_def:.0f}x")
    print(f"ideal plant (latency 0):        {t_ideal:.3f} s wall, ratio default/ideal {t_def / t_ideal:.2f}")
    print(f"all disturbances + noise:       {t_dist:.3f} s wall, ratio disturbed/default {t_dist / t_def:.2f}")
    print(f"naive numpy RK4 baseline:       {t_naive:.3f} s for {n_naive} steps -> {t_naive_full:.1f} s "
          f"scaled to {N_STEPS}; speed-up of the plant {t_naive_full / t_def:.1f}x")
    # The naive version does not split substeps at the kinks of Table 4.1, so it is less accurate.
    print(f"max |nu_plant - nu_naive| over the baseline run: {agree:.2e} (naive: no knot splitting)")


if __name__ == "__main__":
    main()
