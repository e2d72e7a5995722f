"""A plant seen in a mission's frame: its first pose becomes the mission's start pose.

The built-in Heron is placed at a mission's start (`initial_eta`); a plugin boat starts wherever
its simulator puts it. Wrapping it moves and turns its poses (x, y, psi) rigidly so that the pose
at reset is the mission's start; body velocities and thrusts are unchanged.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .base import Observation
from .wrappers import PlantWrapper


class MissionFramePlant(PlantWrapper):
    def __init__(self, plant, start):
        super().__init__(plant)
        self.start = np.asarray(start, dtype=float).reshape(3)
        self._p0 = np.zeros(2)
        self._dpsi = 0.0

    def _map(self, eta) -> np.ndarray:
        eta = np.asarray(eta, dtype=float).reshape(3)
        c, s = math.cos(self._dpsi), math.sin(self._dpsi)
        d = eta[:2] - self._p0
        return np.array([self.start[0] + c * d[0] - s * d[1], self.start[1] + s * d[0] + c * d[1],
                         eta[2] + self._dpsi])

    def _obs(self, obs: Observation) -> Observation:
        if not isinstance(obs, Observation):
            return obs  # the loop's observation check reports it
        return dataclasses.replace(obs, eta=self._map(obs.eta), true_eta=self._map(obs.true_eta))

    def reset(self) -> Observation:
        obs = self.plant.reset()
        if isinstance(obs, Observation):
            ref = obs.true_eta if np.all(np.isfinite(obs.true_eta)) else obs.eta
            ref = np.asarray(ref, dtype=float).reshape(3)
            self._p0, self._dpsi = ref[:2].copy(), float(self.start[2] - ref[2])
        return self._obs(obs)

    def step(self, tau) -> Observation:
        return self._obs(self.plant.step(tau))

    def describe(self) -> dict:
        return {"wrapper": "MissionFramePlant", "start": [float(v) for v in self.start]}
