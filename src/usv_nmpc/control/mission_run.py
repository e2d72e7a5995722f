"""Running a position mission to its end: `run_mission`, the one closed loop with a `MissionTask`."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .loop import run_loop
from .pose import NY_X
from .position_controller import PositionController
from .saturation import saturation


STATUSES = ("completed", "timeout", "stuck", "diverged")


@dataclass
class MissionRun:
    """One closed-loop mission, one row per update k (values at t_k; tau_k held over [t_k, t_k+Ts))."""

    mission: str
    model: str
    status: str  # one of STATUSES
    completion_s: float | None  # time the mission was completed; None otherwise
    t: np.ndarray
    eta: np.ndarray  # measured pose
    true_eta: np.ndarray
    nu: np.ndarray  # measured velocity
    true_nu: np.ndarray
    tau: np.ndarray
    ref: np.ndarray  # (N, 7) stage-0 output reference
    target: np.ndarray  # (N,) active waypoint index, or the arc length of the closest track point
    prep_s: np.ndarray
    solve_s: np.ndarray
    qp_status: np.ndarray
    failures: dict
    timing_ms: dict
    predictions: np.ndarray | None = None  # (N, H+1, 2) predicted (x, y) over the horizon
    message: str = ""
    weights: dict | None = None  # the Q, R, Qf flown and where they came from (control/weights.py)
    saturation: dict | None = None  # share of the updates with a thruster at a bound (control/saturation.py)

    def to_csv(self) -> str:
        cols = ["t", "x", "y", "psi", "x_true", "y_true", "psi_true", "u", "v", "r", "u_true", "v_true", "r_true",
                "F_left", "F_right", "x_ref", "y_ref", "cos_psi_ref", "sin_psi_ref", "u_ref", "v_ref", "r_ref",
                "target", "prep_ms", "solve_ms", "status"]
        rows = np.column_stack([self.t, self.eta, self.true_eta, self.nu, self.true_nu, self.tau, self.ref,
                                self.target, self.prep_s * 1e3, self.solve_s * 1e3, self.qp_status])
        return ",".join(cols) + "\n" + "\n".join(",".join(f"{v:.9g}" for v in r) for r in rows) + "\n"


def mission_weights(mission, model) -> dict:
    """The mission's Q, R, Qf as the position NMPC flies them for `model`'s boat: the thesis's kind
    (mission.thesis_weights) carried into the boat's units, SI ones as they are (weights.weights_record)."""
    from ..models.boat import model_boat
    from .weights import BoatUnits, weights_record

    Q, R, Qf = mission.Q, mission.R, mission.Qf
    if not mission.thesis_weights:
        return weights_record(Q, R, Q if Qf is None else Qf, "the mission's, given (SI)")
    units = BoatUnits.of(model_boat(model))
    Q, R, Qf = units.position_weights(Q, R, Qf)
    return weights_record(Q, R, Q if Qf is None else Qf,
                          "the mission's (thesis 4.6 kind), relative to the Heron's ranges, in the boat's units", units)


def _truth(true, measured) -> np.ndarray:
    """The plant's ground truth, or the measurement where it has none (a real boat reports NaN)."""
    true = np.asarray(true, dtype=float)
    return true if np.all(np.isfinite(true)) else np.asarray(measured, dtype=float)


class MissionTask:
    """A mission flown to its end: the position part of the one closed loop (control/loop.py).

    Stops as "completed", or "timeout" (past limits.time_limit_s, or no fresh odometry for
    limits.stuck_time_s), "stuck" (the progress measure -- distance to the active waypoint / arc
    length reached -- improved by less than limits.stuck_progress_m for limits.stuck_time_s) or
    "diverged" (a non-finite state or farther than limits.diverge_margin_m outside the map's
    bounding box)."""

    def __init__(self, mission, record_predictions: bool = True):
        self.mission, self.record_predictions = mission, record_predictions
        self.max_steps = None

    def start(self, controller, ts: float) -> None:
        m, lim = self.mission, self.mission.limits
        self.controller, self.ts, self.H = controller, ts, controller.horizon
        self.weights = mission_weights(m, controller.model)
        controller.set_weights(self.weights["Q"], self.weights["R"], self.weights["Qf"])
        self.tracker = m.tracker(ts, self.H)
        lo, hi = m.bounds()
        self.lo, self.hi = lo - lim.diverge_margin_m, hi + lim.diverge_margin_m
        self.rows: dict[str, list] = {k: [] for k in ("t", "eta", "true_eta", "nu", "true_nu", "tau", "ref", "target",
                                                      "pred")}
        self.stale_s = 0.0
        self.status, self.completion, self.message = None, None, ""
        self.best, self.best_t = -np.inf, 0.0
        self.max_steps = int(np.ceil(lim.time_limit_s / ts)) + 1
        self.k0 = len(controller.timing.prep)

    def on_stale(self, t, obs):
        if isinstance(obs.info, dict) and obs.info.get("plant_fault"):  # NaN / bad shape / time back (loop.py)
            return self._stop("diverged", f"unusable plant output: {obs.info['plant_fault']}")
        lim = self.mission.limits  # never act on stale state: zero thrust until fresh data returns
        self.stale_s += self.ts
        if self.stale_s > lim.stuck_time_s:
            self.status = "timeout"
            self.message = f"no fresh odometry for {self.stale_s:.1f} s ({obs.info.get('stale_reason')})"
            return None
        return np.zeros(2)

    def _stop(self, status: str, message: str = "", completion: float | None = None) -> None:
        self.status, self.message, self.completion = status, message, completion

    def act(self, controller, t, obs):
        lim, tracker, rows = self.mission.limits, self.tracker, self.rows
        eta = np.asarray(obs.eta, dtype=float)
        state = np.concatenate([eta, np.asarray(obs.nu, dtype=float), _truth(obs.true_eta, eta)])
        if not np.all(np.isfinite(state)) or np.any(eta[:2] < self.lo) or np.any(eta[:2] > self.hi):
            return self._stop("diverged", f"state {np.round(eta, 2).tolist()} non-finite or outside the map")
        tracker.update(t, eta)
        if tracker.done:
            return self._stop("completed", completion=t)
        if t >= lim.time_limit_s - 1e-9:
            return self._stop("timeout", f"not completed within {lim.time_limit_s:g} s")
        prog = tracker.progress(eta)
        if prog > self.best + lim.stuck_progress_m:
            self.best, self.best_t = prog, t
        elif t - self.best_t > lim.stuck_time_s:
            return self._stop("stuck", f"no progress for {lim.stuck_time_s:g} s")
        ref = tracker.reference(eta)
        tau = controller(obs.nu, eta, ref)
        rows["t"].append(t)
        rows["eta"].append(eta)
        rows["true_eta"].append(_truth(obs.true_eta, eta))
        rows["nu"].append(np.asarray(obs.nu, dtype=float))
        rows["true_nu"].append(_truth(obs.true_nu, obs.nu))
        rows["tau"].append(tau)
        rows["ref"].append(ref[0])
        rows["target"].append(float(tracker.active if hasattr(tracker, "active") else tracker.s))
        if self.record_predictions:  # outside the timed update
            p = controller.predicted()
            rows["pred"].append(np.full((self.H + 1, 2), np.nan) if p is None else p[:, :2])
        return tau

    def result(self, obs, t_start: float) -> MissionRun:
        """The run, with the final sample (where the mission ended) kept for the trajectory, without a new input."""
        rows, controller, H, k0 = self.rows, self.controller, self.H, self.k0
        rows["t"].append(float(obs.t) - t_start)
        rows["eta"].append(np.asarray(obs.eta, dtype=float))
        rows["true_eta"].append(_truth(obs.true_eta, obs.eta))
        rows["nu"].append(np.asarray(obs.nu, dtype=float))
        rows["true_nu"].append(_truth(obs.true_nu, obs.nu))
        rows["tau"].append(rows["tau"][-1] if rows["tau"] else np.zeros(2))
        rows["ref"].append(rows["ref"][-1] if rows["ref"] else np.full(NY_X, np.nan))
        rows["target"].append(rows["target"][-1] if rows["target"] else 0.0)
        n = len(controller.timing.prep) - k0
        prep = np.asarray(controller.timing.prep[k0:] + [0.0])
        solve = np.asarray(controller.timing.solve[k0:] + [0.0])
        qp = np.asarray(controller.statuses[k0:] + [0], dtype=float)
        timing = controller.timing.summary_ms() if n else {"mean": float("nan"), "max": float("nan"), "n": 0}
        if n:
            cpu = np.asarray(controller.cpu_s[-n:]) * 1e3
            timing.update({"cpu_mean": float(cpu[1:].mean() if n > 1 else cpu.mean()),
                           "cpu_max": float(cpu[1:].max() if n > 1 else cpu.max())})
        pred = None
        if self.record_predictions and rows["pred"]:
            pred = np.asarray(rows["pred"] + [np.full((H + 1, 2), np.nan)])
        stale = {"stale_s": self.stale_s} if self.stale_s else {}
        # every logged row is an update but the final one (the sample the mission ended at)
        sat = saturation(np.asarray(rows["tau"][:-1]).reshape(-1, 2), *controller.options.thrust_box())
        return MissionRun(mission=self.mission.name, model=controller.model.name, status=self.status,
                          completion_s=self.completion, t=np.asarray(rows["t"]), eta=np.asarray(rows["eta"]),
                          true_eta=np.asarray(rows["true_eta"]), nu=np.asarray(rows["nu"]),
                          true_nu=np.asarray(rows["true_nu"]), tau=np.asarray(rows["tau"]), ref=np.asarray(rows["ref"]),
                          target=np.asarray(rows["target"]), prep_s=prep, solve_s=solve, qp_status=qp,
                          failures=dict(controller.failures) | stale, timing_ms=timing, predictions=pred,
                          message=self.message, weights=self.weights, saturation=sat)


def run_mission(plant, controller: PositionController, mission, *, record_predictions: bool = True,
                progress: bool = False) -> MissionRun:
    """Fly `mission` (missions.WaypointMission / PathMission) with `controller` on `plant` until it is
    completed or stopped (`MissionTask`), in the one closed loop (control/loop.py)."""
    task = MissionTask(mission, record_predictions)
    obs, t_start = run_loop(plant, controller, task, progress=progress,
                            desc=f"{mission.name} / {controller.model.name}")
    return task.result(obs, t_start)
