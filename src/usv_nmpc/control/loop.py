"""The one closed loop at Ts = 0.1 s: measure, update the controller, apply, log (thesis 2.2.5, 3.3).

`run_loop` drives a plant with a controller; what a kind of run adds (its reference, what it
logs, when it ends) is a `LoopTask`. Velocity tracking (`run_closed_loop`, `VelocityTracking`)
is one; a position mission (control/mission_run.py) another. A stale observation (a plant's
info["stale"]: odometry stopped, link down) is never acted on: the task decides what to log and
the loop applies zero thrust. The garbage collector is off in the loop: no collector pauses
inside timed updates (reference counting still frees).
"""
from __future__ import annotations

import gc
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..config import TS
from ..utils.progress import progress_bar

STALE_STATUS = -2  # status column of an update skipped on a stale observation (plant.rosbridge)


def is_stale(obs) -> bool:
    return isinstance(obs.info, dict) and bool(obs.info.get("stale"))


class LoopTask(Protocol):
    """What one kind of closed-loop run adds to `run_loop`."""

    max_steps: int | None  # for the progress bar

    def start(self, controller, ts: float) -> None:
        """Before the plant is reset (the controller has been reset)."""

    def act(self, controller, t: float, obs) -> np.ndarray | None:
        """A fresh observation at t [s from the start]: the thrust to apply, or None to stop."""

    def on_stale(self, t: float, obs) -> np.ndarray | None:
        """A stale observation: the thrust to apply (zero), or None to stop."""


def run_loop(plant, controller, task: LoopTask, *, progress: bool = False, desc: str = "closed loop"):
    """Drive `plant` with `controller` until the task stops; returns (last observation, plant time
    of the first observation: a remote boat's clock does not start at 0)."""
    ts = float(getattr(plant, "ts", TS))
    controller.reset()
    task.start(controller, ts)
    obs = _checked(plant.reset(), None, None, ts, controller)
    t_start = float(obs.t)
    bar = progress_bar(total=task.max_steps, desc=desc, unit="step", enabled=progress)
    gc_was_enabled = gc.isenabled()
    gc.disable()
    k = 0
    try:
        while True:
            t = float(obs.t) - t_start
            tau = task.on_stale(t, obs) if is_stale(obs) else task.act(controller, t, obs)
            if tau is None:
                break
            obs = _checked(plant.step(tau), k, float(obs.t), ts, controller)
            k += 1
            bar.update(1)
    finally:
        if gc_was_enabled:
            gc.enable()
        bar.close()
    return obs, t_start


def _checked(obs, step, prev_t, ts: float, controller):
    """The plant's observation, or, when it is unusable (NaN, wrong shape, time going backwards:
    plant.base.check_observation), a stale stand-in (zero thrust) and one more controller.failures["plant_fault"]."""
    from ..plant.base import Observation, PlantOutputError, check_observation

    try:
        check_observation(obs, step=step, prev_t=prev_t)
        return obs
    except PlantOutputError as exc:
        controller.failures["plant_fault"] = controller.failures.get("plant_fault", 0) + 1
        nan = np.full(3, np.nan)
        t = (prev_t + ts) if prev_t is not None else 0.0
        return Observation(t=t, nu=nan, eta=nan.copy(), true_nu=nan.copy(), true_eta=nan.copy(),
                           info={"stale": True, "plant_fault": str(exc)})


@dataclass
class ClosedLoopLog:
    """Everything a run produced, one row per update k (t_k, measured/true nu_k, tau_k, ref_k)."""

    t: np.ndarray
    nu: np.ndarray  # measured
    true_nu: np.ndarray
    eta: np.ndarray
    tau: np.ndarray  # applied over [t_k, t_k + Ts)
    ref: np.ndarray  # nu_ref(t_k)
    prep_s: np.ndarray
    solve_s: np.ndarray
    status: np.ndarray
    failures: dict
    timing_ms: dict
    stale_steps: int = 0  # updates skipped (zero thrust) because the plant flagged its observation stale

    def to_csv(self) -> str:
        cols = ["t", "u", "v", "r", "u_true", "v_true", "r_true", "x", "y", "psi", "F_left", "F_right",
                "u_ref", "v_ref", "r_ref", "prep_ms", "solve_ms", "status"]
        rows = np.column_stack([self.t, self.nu, self.true_nu, self.eta, self.tau, self.ref,
                                self.prep_s * 1e3, self.solve_s * 1e3, self.status])
        lines = [",".join(cols)]
        for r in rows:
            lines.append(",".join(f"{v:.9g}" for v in r))
        return "\n".join(lines) + "\n"


class VelocityTracking:
    """Velocity-reference tracking for `duration` s: the task of `run_closed_loop`."""

    def __init__(self, reference, duration: float):
        self.reference, self.duration = reference, float(duration)
        self.max_steps = None

    def start(self, controller, ts: float) -> None:
        self.ts, self.H = ts, controller.horizon
        self.n = self.max_steps = int(round(self.duration / ts))
        self.k = 0
        self.stale_steps = 0
        self.rows: dict[str, list] = {k: [] for k in ("t", "nu", "true_nu", "eta", "tau", "ref", "prep", "solve",
                                                      "status")}
        self.controller = controller

    def _log(self, t, obs, window, tau, prep, solve, status) -> np.ndarray:
        r = self.rows
        for k, v in (("t", t), ("nu", obs.nu), ("true_nu", obs.true_nu), ("eta", obs.true_eta), ("tau", tau),
                     ("ref", window[0]), ("prep", prep), ("solve", solve), ("status", status)):
            r[k].append(v)
        self.k += 1
        return tau

    def act(self, controller, t, obs):
        if self.k >= self.n:
            return None
        window = self.reference.window(t, self.H, self.ts)
        tau = controller(obs.nu, window)
        return self._log(t, obs, window, tau, controller.timing.prep[-1], controller.timing.solve[-1],
                         controller.statuses[-1])

    def on_stale(self, t, obs):
        if self.k >= self.n:
            return None
        self.stale_steps += 1  # no fresh state: never act on it -- zero thrust, no solve
        return self._log(t, obs, self.reference.window(t, self.H, self.ts), np.zeros(2), 0.0, 0.0, STALE_STATUS)

    def result(self) -> ClosedLoopLog:
        r, c = self.rows, self.controller
        return ClosedLoopLog(
            t=np.asarray(r["t"]), nu=np.asarray(r["nu"]), true_nu=np.asarray(r["true_nu"]), eta=np.asarray(r["eta"]),
            tau=np.asarray(r["tau"]), ref=np.asarray(r["ref"]), prep_s=np.asarray(r["prep"]),
            solve_s=np.asarray(r["solve"]), status=np.asarray(r["status"]), failures=dict(c.failures),
            timing_ms=c.timing.summary_ms(), stale_steps=self.stale_steps)


def run_closed_loop(plant, controller, reference, duration: float, progress: bool = False) -> ClosedLoopLog:
    """Drive `plant` with `controller` (an RtiController) for `duration` s.

    reference: a `references.Reference` (callable window(t_k, H) -> (H+1, 3) and at(t) -> (N, 3)).
    """
    task = VelocityTracking(reference, duration)
    run_loop(plant, controller, task, progress=progress, desc="closed loop")
    return task.result()
