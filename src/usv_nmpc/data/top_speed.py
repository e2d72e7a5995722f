"""A boat's top speed, measured: both thrusters at their upper bound until the surge speed settles.

The position missions state their speed as a fraction of it (the thesis's S map flies at 2.5 m/s,
91 % of the Heron's 2.74 m/s, heron.md). Only for simulators: it drives the boat full ahead.
"""
from __future__ import annotations

import numpy as np

from ..plant.base import check_observation, plant_limits

RUN_S = 30.0  # [s] full ahead; the Heron settles within ~15 s (time constant ~3 s), the twinboat in ~5 s
SETTLE_S = 2.0  # [s] the top speed is the mean surge speed over the last SETTLE_S


def measure_top_speed(plant, duration: float = RUN_S) -> dict:
    """{"top_speed": m/s, "thrust": [F_left, F_right] N, "duration_s", "settled": bool} on a fresh plant."""
    lim = plant_limits(plant)
    if lim is None:
        raise ValueError("the plant declares no thrust limits: its top speed cannot be measured at full ahead; "
                         "give the missions' u_ref in m/s")
    tau = lim.tau_max.astype(float)
    obs = plant.reset()
    check_observation(obs)
    n = int(round(duration / plant.ts))
    u = np.empty(n)
    for k in range(n):
        obs = plant.step(tau)
        check_observation(obs, step=k)
        u[k] = obs.true_nu[0] if getattr(obs, "true_nu", None) is not None and np.isfinite(obs.true_nu[0]) \
            else obs.nu[0]
    tail = u[-max(1, int(round(SETTLE_S / plant.ts))):]
    return {"top_speed": float(tail.mean()), "thrust": tau.tolist(), "duration_s": duration,
            "settled": bool(np.ptp(tail) < 0.01 * max(abs(tail.mean()), 1e-6))}
