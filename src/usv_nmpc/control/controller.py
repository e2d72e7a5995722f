"""The real-time NMPC update at Ts = 0.1 s (thesis 2.2.5, 3.3, Appendix A): `RtiController`
around one predictor and a compiled OCP (velocity here; the position NMPC subclasses it)."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..models.base import Predictor, Transition
from .options import VelocityOcpOptions
from .velocity_ocp import VelocityOcp, build_velocity_ocp

_EMPTY = np.zeros(0)


@dataclass
class UpdateTiming:
    """Per-update wall times [s], and the calling thread's CPU time of each update [s]
    (time.thread_time: leaves out preemptions by other processes on a shared machine)."""

    prep: list = field(default_factory=list)
    solve: list = field(default_factory=list)
    cpu: list = field(default_factory=list)

    def summary_ms(self, skip: int = 1) -> dict:
        """Mean/max in ms; the first `skip` updates (cold start, page faults) are left out."""
        p = np.asarray(self.prep[skip:] or self.prep) * 1e3
        s = np.asarray(self.solve[skip:] or self.solve) * 1e3
        if p.size == 0:
            return {"mean": float("nan"), "median": float("nan"), "max": float("nan"), "prep_mean": float("nan"),
                    "prep_max": float("nan"), "solve_mean": float("nan"), "solve_max": float("nan"), "n": 0}
        tot = p + s
        c = np.asarray(self.cpu[skip:] or self.cpu) * 1e3
        cpu = {"cpu_mean": float(c.mean()), "cpu_median": float(np.median(c)), "cpu_max": float(c.max())} \
            if c.size == tot.size else {}
        # The median shows the solver without the 10-100 ms preemptions a shared machine adds to mean and max.
        return {"mean": float(tot.mean()), "median": float(np.median(tot)), "max": float(tot.max()),
                "prep_mean": float(p.mean()),
                "prep_max": float(p.max()), "solve_mean": float(s.mean()), "solve_max": float(s.max()),
                "n": int(tot.size), **cpu}


class RtiController:
    """Velocity NMPC around one predictor; call it with each new measurement.

    controller = RtiController(model, VelocityOcpOptions(horizon=20))
    controller.reset()
    tau = controller(obs.nu, ref_window)  # ref_window (H+1, 3) = nu_ref[k .. k+H]

    Per update: x0 = the compiled x0 map of the OCP when it has one (e.g. the Seq2Seq encoder in
    C), else Transition.initial_state(nu_hist, tau_hist); the reference window; the warm start =
    previous solution shifted by one; one SQP_RTI step. A QP failure (status != 0) or a non-finite
    solution never reaches the thrusters: the shifted previous plan is applied instead (zero thrust
    if there is none) and the event is counted. A recursive OCP with the one-call stage I/O does x0
    (its compiled map), references, warm start, the step and the clipped plan in one C call
    (codegen/stage_io.py, op "update") whenever the solver holds the last plan it computed; after
    a fallback the warm start is the fallback plan, set from Python.
    """

    def __init__(self, model: Predictor, options: VelocityOcpOptions | None = None, sqp: bool = False,
                 transition: Transition | None = None):
        self.options = (options or VelocityOcpOptions()).bounded_for(model)  # thrust bounds: the model's boat
        self._box = self.options.thrust_box()
        H = self.options.horizon
        self.model = model
        self.transition = transition if transition is not None else model.transition(H)
        self.ocp: VelocityOcp = self._build_ocp(sqp)
        self.horizon = H
        self.n_vel = max(1, int(getattr(model, "vel_history", 1)))
        self.n_thr = max(0, int(getattr(model, "thrust_history", 0)))
        # the model's x0: compiled into the OCP's solver when it offers one, else the Transition's own
        self.model_x0 = self.ocp.compiled_x0 or self.transition.initial_state
        self._init_state = self.model_x0
        self._ok_status = (0, 2) if sqp else (0,)  # a full SQP may stop at its iteration limit (2) usefully
        self.reset()

    ref_width = 3  # columns of the reference window (position NMPC: 7, control/position_controller.py)

    def _build_ocp(self, sqp: bool):
        """The compiled OCP the loop drives (a subclass may build another one with the same calls)."""
        return build_velocity_ocp(self.transition, self.options, self.model.artifact_hash(), sqp=sqp)

    @property
    def build_seconds(self) -> float:
        return self.ocp.handle.seconds

    def reset(self) -> None:
        self.ocp.reset()
        self._nu_hist: np.ndarray | None = None
        self._tau_hist = np.zeros((self.n_thr, 2))
        self._plan: np.ndarray | None = None
        self._last_tau = np.zeros(2)
        self.failures = {"qp_status": 0, "non_finite": 0, "bad_measurement": 0}
        self._solved = False  # the last plan is the solver's own (its iterate is what a warm start shifts)
        self.timing = UpdateTiming()
        self.statuses: list[int] = []

    @property
    def failure_count(self) -> int:
        return sum(self.failures.values())

    def _fallback(self) -> np.ndarray:
        """The previous plan shifted by one step (zero thrust if there is none)."""
        if self._plan is None:
            return np.zeros((self.horizon, 2))
        return np.concatenate((self._plan[1:], self._plan[-1:]))

    def _push(self, tau: np.ndarray) -> None:
        if self.n_thr:
            self._tau_hist[:-1] = self._tau_hist[1:]
            self._tau_hist[-1] = tau
        self._last_tau = tau

    def _x0_prefix(self) -> np.ndarray | None:
        """What goes before the compiled x0 map's output in the OCP state (the position NMPC: the
        pose), or None when the update cannot take the one-call path (see `_one_call`)."""
        return _EMPTY

    def _one_call(self, ref: np.ndarray) -> tuple[int, np.ndarray] | None:
        """(status, plan) of the update in one C call, or None when it does not apply (no stage I/O,
        or the warm start is not the solver's own last plan)."""
        ocp = self.ocp
        if ocp.io is None or (self._plan is not None and not self._solved):
            return None
        prefix = self._x0_prefix()
        if prefix is None:
            return None
        warm = self._plan is not None
        if ocp.compiled_x0 is not None:
            return ocp.update(prefix, ref, self._nu_hist, self._tau_hist, warm=warm)
        # no compiled map: x0 (the OCP's whole initial state) from Python
        return ocp.update(np.asarray(self._init_state(self._nu_hist, self._tau_hist), dtype=float).ravel(), ref,
                          warm=warm)

    def __call__(self, nu_measured, ref_window) -> np.ndarray:
        """One update: returns (F_left, F_right) [N] to hold for the next Ts."""
        t0, c0 = time.perf_counter(), time.thread_time()
        nu = np.asarray(nu_measured, dtype=float).reshape(3)
        ref = np.asarray(ref_window, dtype=float)
        if ref.shape != (self.horizon + 1, self.ref_width):
            raise ValueError(f"reference window must be (H+1, {self.ref_width}) = ({self.horizon + 1}, "
                             f"{self.ref_width}), got {ref.shape}")
        a, b, c = nu.tolist()
        if not math.isfinite(a + b + c):
            # no usable measurement: keep the plan, never feed NaN to the solver
            self.failures["bad_measurement"] += 1
            plan = self._fallback()
            self._plan = plan
            self._solved = False
            self.timing.prep.append(time.perf_counter() - t0)
            self.timing.solve.append(0.0)
            self.timing.cpu.append(time.thread_time() - c0)
            self.statuses.append(-1)
            self._push(plan[0])
            return plan[0].copy()
        hist = self._nu_hist
        if hist is None:  # start: pad with the first measurement (and zero thrust)
            self._nu_hist = np.tile(nu, (self.n_vel, 1))
        else:
            hist[:-1] = hist[1:]
            hist[-1] = nu
        t1 = time.perf_counter()
        done = self._one_call(ref)
        if done is None:
            x0 = np.asarray(self._init_state(self._nu_hist, self._tau_hist), dtype=float).ravel()
            guess = None if self._plan is None else np.concatenate((self._plan[1:], self._plan[-1:]))
            self.ocp.prepare(x0, ref, guess)
            t1 = time.perf_counter()
            status, plan = self.ocp.solve()
        else:
            status, plan = done  # clipped to the box in C
        t2 = time.perf_counter()
        self.statuses.append(status)
        solved = self._solved = status in self._ok_status and math.isfinite(plan.sum())  # a NaN or inf anywhere
        if not solved:
            self.failures["qp_status" if status not in self._ok_status else "non_finite"] += 1
            plan = self._fallback()
            self.ocp.reset()  # drop a possibly corrupted iterate; the next warm start is the fallback plan
            self.ocp.forget_states()
        if done is None or not solved:  # QP bounds hold up to solver tolerance; the plant checks them exactly
            lo, hi = self._box
            plan = np.minimum(np.maximum(plan, lo), hi)
        self._plan = plan
        tau = plan[0].copy()
        self._push(tau)
        timing = self.timing
        timing.prep.append(t1 - t0)
        timing.solve.append(t2 - t1)
        timing.cpu.append(time.thread_time() - c0)
        return tau

    @property
    def plan(self) -> np.ndarray | None:
        return None if self._plan is None else self._plan.copy()
