"""The position NMPC: the velocity NMPC's RTI update (control/controller.py) around the position OCP."""
from __future__ import annotations

import numpy as np

from ..models.base import Transition
from .controller import RtiController
from .options import PositionOcpOptions
from .pose import NY_X
from .position_ocp import PositionOcp, build_position_ocp


class PositionController(RtiController):
    """Position NMPC around one predictor; call it with each new measurement.

    controller = PositionController(model, PositionOcpOptions())
    controller.set_weights(Q, R, Qf)
    tau = controller(obs.nu, obs.eta, ref_window)  # ref_window (H+1, 7) = y_x^ref[k .. k+H]

    The update itself (histories, warm start, timing, fallback to the shifted previous plan on a
    QP failure or a non-finite solution) is `RtiController`'s; only the OCP and x0 differ:
    x0 = [eta; Transition.initial_state(histories)].
    """

    ref_width = NY_X

    def __init__(self, model, options: PositionOcpOptions | None = None, transition: Transition | None = None):
        self._pose = np.zeros(3)
        super().__init__(model, options or PositionOcpOptions(), transition=transition)
        inner = self.model_x0  # the compiled x0 map, if any (RtiController)
        self._init_state = lambda nu_hist, tau_hist: np.concatenate(
            [self.ocp.pose_state(self._pose), np.asarray(inner(nu_hist, tau_hist), dtype=float).ravel()])

    def _build_ocp(self, sqp: bool) -> PositionOcp:
        if sqp:
            raise ValueError("the position NMPC runs SQP_RTI only")
        return build_position_ocp(self.transition, self.options, self.model.artifact_hash())

    def _x0_prefix(self) -> np.ndarray | None:
        # without an iterate to shift, the warm start is a rollout of the model (PositionOcp.prepare)
        if not self.ocp._iterate:
            return None
        self._x0_args = (self._pose.copy(), self._nu_hist.copy(), self._tau_hist.copy())  # for `predicted`
        self.ocp._x0 = None
        return self.ocp.pose_state(self._pose)

    def set_weights(self, Q, R, Qf=None) -> None:
        self.ocp.set_weights(Q, R, Qf)

    @property
    def cpu_s(self) -> list[float]:
        """CPU time of each update [s] (on a shared machine wall time includes waiting): RtiController's."""
        return self.timing.cpu

    def cpu_summary_ms(self, skip: int = 1) -> dict:
        c = np.asarray(self.cpu_s[skip:] or self.cpu_s) * 1e3
        return {"cpu_mean": float(c.mean()), "cpu_max": float(c.max())} if c.size else {}

    def __call__(self, nu_measured, eta_measured, ref_window) -> np.ndarray:
        if self.ocp.weights is None:
            raise ValueError("position NMPC: no cost weights set; call set_weights(Q, R, Qf) (a mission brings "
                             "its own) or give PositionOcpOptions(Q=..., R=...)")
        eta = np.asarray(eta_measured, dtype=float).reshape(3)
        nu = np.asarray(nu_measured, dtype=float).reshape(3)
        if not np.all(np.isfinite(eta)):
            nu = np.full(3, np.nan)  # no usable pose: RtiController's bad-measurement path keeps the plan
        else:
            self._pose = eta
        return super().__call__(nu, ref_window)

    def predicted(self) -> np.ndarray | None:
        """(H+1, 6) predicted (x, y, psi, u, v, r) of the current plan from the last x0 (for figures)."""
        if self._plan is None:
            return None
        x0 = self.ocp._x0
        if x0 is None:  # the last update ran in one C call: x0 from the same pose and histories
            if getattr(self, "_x0_args", None) is None:
                return None
            pose, nu_hist, tau_hist = self._x0_args
            x0 = np.concatenate([self.ocp.pose_state(pose), np.asarray(self.model_x0(nu_hist, tau_hist), float).ravel()])
        return self.ocp.predicted(x0, self._plan)
