"""Measurement noise and actuation latency for any plant, as wrappers (disturbances wrap the
environment, as in safe-control-gym); and `disturbed_plant`, which gives a plant spec its noise,
latency and water current the way the plant does them best.

- `MeasurementNoise(plant, std, seed)`: zero-mean Gaussian noise on the measured (u, v, r) (and on
  every odometry sample in info["odom"]), seeded, drawn again from the start at every reset();
  true_nu is left as it is.
- `ActuationLatency(plant, latency)`: each command reaches the plant `latency` seconds after it was
  issued. A latency of n whole steps delays it by n steps (zero thrust before the first arrives). A
  wrapper can only hold one thrust per step, so a fractional latency n Ts + d is the time-weighted
  mean of the two commands that share the step, (d / Ts) tau_{k-n-1} + (1 - d / Ts) tau_{k-n}: the
  impulse each step delivers is the one the delayed command gives, the switch inside the step is not
  (a plant that switches inside its own integrator, as the built-in Heron does, is exact).

`disturbed_plant` uses a plant's own settings where its factory takes them (`noise_std`, `latency`,
for the water current `disturbance` (the built-in Heron) or `current` (a (V_x, V_y) world-frame
velocity [m/s]: how a plugin declares one)), so the built-in Heron keeps its exact behaviour (its
latency switches inside its integrator, its noise has its own seeded stream); a plant without them
gets the wrappers. A current has no generic form (it acts on the hydrodynamics): a plant that takes
none cannot be given one.
"""
from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np

from .base import Observation, plant_limits


class PlantWrapper:
    """Passes everything through to the wrapped plant; subclasses change reset / step."""

    def __init__(self, plant):
        self.plant = plant

    @property
    def ts(self) -> float:
        return self.plant.ts

    @property
    def limits(self):
        return plant_limits(self.plant)

    @property
    def inner(self):
        """The plant under every wrapper."""
        p = self.plant
        return p.inner if isinstance(p, PlantWrapper) else p

    def close(self) -> None:
        getattr(self.plant, "close", lambda: None)()

    def describe(self) -> dict:
        return {"wrapper": type(self).__name__}


class MeasurementNoise(PlantWrapper):
    """Gaussian noise of std `std` (one value, or (u, v, r) [m/s, m/s, rad/s]) on the measured velocities."""

    def __init__(self, plant, std, seed: int = 0):
        super().__init__(plant)
        arr = np.broadcast_to(np.asarray(std, float), (3,)).copy()
        if not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f"noise std must be finite and >= 0 (one value or u, v, r), got {std!r}")
        self.std, self.seed = arr, int(seed)
        self._rng = np.random.default_rng(self.seed)

    def _noisy(self, obs):
        if not isinstance(obs, Observation):
            return obs  # the caller's observation check reports it
        info = obs.info
        rows = info.get("odom") if isinstance(info, dict) else None
        if rows is not None and len(rows):
            rows = np.array(rows, dtype=float)
            rows[:, 1:4] += self._rng.standard_normal((len(rows), 3)) * self.std
            info = dict(info, odom=rows)
            nu = rows[-1, 1:4].copy()
        else:
            nu = np.asarray(obs.nu, float) + self._rng.standard_normal(3) * self.std
        return dataclasses.replace(obs, nu=nu, info=info)

    def reset(self) -> Observation:
        self._rng = np.random.default_rng(self.seed)
        return self._noisy(self.plant.reset())

    def step(self, tau) -> Observation:
        return self._noisy(self.plant.step(tau))

    def describe(self) -> dict:
        return {"wrapper": "MeasurementNoise", "std": self.std.tolist(), "seed": self.seed}


class ActuationLatency(PlantWrapper):
    """Commands delayed by `latency` [s] (see the module docstring for a latency that is not whole steps)."""

    def __init__(self, plant, latency: float):
        super().__init__(plant)
        latency = float(latency)
        if not (math.isfinite(latency) and latency >= 0.0):
            raise ValueError(f"latency must be a finite number of seconds >= 0, got {latency}")
        self.latency = latency
        steps = latency / float(plant.ts)
        self.steps = int(math.floor(steps + 1e-9))
        frac = steps - self.steps
        self.fraction = 0.0 if frac < 1e-9 else float(frac)  # share of the step the older command still holds
        self._queue: deque = deque()

    def reset(self) -> Observation:
        # nothing commanded before t = 0: zero thrust until the first command arrives
        self._queue = deque([np.zeros(2)] * (self.steps + (1 if self.fraction else 0)))
        return self.plant.reset()

    def step(self, tau) -> Observation:
        self._queue.append(np.asarray(tau, dtype=float).copy())
        old = self._queue.popleft()
        if self.fraction:
            new = self._queue[0]
            applied = self.fraction * old + (1.0 - self.fraction) * new
        else:
            applied = old
        return self.plant.step((float(applied[0]), float(applied[1])))

    def describe(self) -> dict:
        return {"wrapper": "ActuationLatency", "latency_s": self.latency, "steps": self.steps,
                "fraction": self.fraction}


def wrappers_of(plant) -> list[dict]:
    """The wrappers around a plant, outermost first (empty for a bare plant)."""
    out = []
    while isinstance(plant, PlantWrapper):
        out.append(plant.describe())
        plant = plant.plant
    return out


def disturbed_plant(spec: str = "builtin", args=None, *, seed: int = 0, noise_std=0.0, latency: float | None = None,
                    current: tuple[float, float] | None = None, **defaults):
    """The plant of `spec` (plant/factory.py make_plant) with measurement noise, actuation latency and a water
    current: the plant's own settings where its factory takes them, else the wrappers (module docstring).

    latency None leaves the plant's own (the Heron: 0.05 s); current None or (0, 0): none. A current for a
    plant that takes none raises ValueError. Other `defaults` (initial_eta, ...) go to make_plant.
    """
    from .disturbance import Disturbance
    from .factory import factory_parameters, make_plant

    user = dict(args or {}) if not isinstance(args, (list, tuple)) else None
    if user is None:
        from .factory import parse_plant_args

        user = parse_plant_args(args)
    if str(spec).strip().startswith("ws://"):  # a real boat: its noise and latency are its own (make_plant refuses others)
        return make_plant(spec, user, **defaults, noise_std=noise_std, latency=latency)
    takes = factory_parameters(spec)
    native = lambda name: takes is None or name in takes  # noqa: E731  (unknown: let the factory decide)
    kw = dict(defaults, seed=seed)
    wrap_noise = wrap_latency = None
    sigma = np.asarray(noise_std, float)
    if np.any(sigma > 0):
        if native("noise_std"):
            kw["noise_std"] = noise_std
        else:
            wrap_noise = noise_std
    elif native("noise_std"):
        kw["noise_std"] = noise_std
    if latency is not None:
        if native("latency"):
            kw["latency"] = float(latency)
        elif float(latency) > 0.0:
            wrap_latency = float(latency)
    if current is not None and any(float(c) for c in current):
        cur = (float(current[0]), float(current[1]))
        if takes is not None and "disturbance" in takes:
            kw["disturbance"] = Disturbance(current_velocity=cur)
        elif takes is not None and "current" in takes:
            kw["current"] = cur
        else:
            raise ValueError(f"plant {spec!r} takes no water current (a plugin declares one with a `current` "
                             "setting: the world-frame (V_x, V_y) in m/s)")
    plant = make_plant(spec, user, **kw)
    if wrap_latency is not None:
        plant = ActuationLatency(plant, wrap_latency)
    if wrap_noise is not None:
        plant = MeasurementNoise(plant, wrap_noise, seed)
    return plant


__all__ = ["PlantWrapper", "MeasurementNoise", "ActuationLatency", "disturbed_plant", "wrappers_of"]
