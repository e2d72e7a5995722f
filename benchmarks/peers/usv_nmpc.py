"""usv-nmpc's velocity controller as shipped, behind the peers' call.

All calls into the project's control API are in `make_controller` and `_solver` (its controller
is being refactored: re-point them here).
"""
from __future__ import annotations

import numpy as np

from usv_nmpc.experiments.peers.plain_acados import solver_stats


def make_controller(model, H: int, qp_solver: str = "FULL_CONDENSING_HPIPM", cond_N: int | None = None,
                    sqp: bool = False, tight: bool = False):
    """The project's RtiController with the thesis's default options (only the QP solver varied);
    sqp + tight: a full SQP to 1e-10 (the converged reference for do-mpc's first thrust)."""
    from usv_nmpc.control.controller import RtiController
    from usv_nmpc.control.options import VelocityOcpOptions

    if cond_N is not None:
        raise ValueError("usv-nmpc's VelocityOcpOptions has no qp_solver_cond_N (acados's default N is used)")
    extra = {"tol": 1e-10, "sqp_max_iter": 100} if tight else {}
    return RtiController(model, VelocityOcpOptions(horizon=H, qp_solver=qp_solver, **extra), sqp=sqp)


def _solver(controller):
    return controller.ocp.solver


def options(controller) -> dict:
    o = controller.options
    return {"Q": list(o.Q), "R": list(o.R), "Qf": list(o.terminal_weight), "stage_cost_scale": o.stage_cost_scale,
            "thrust_min": o.thrust_min, "thrust_max": o.thrust_max, "qp_solver": o.qp_solver,
            "qp_solver_iter_max": o.qp_solver_iter_max}


class UsvNmpc:
    """tau = peer(nu, ref_window), reset(), stats() like the other peers."""

    name = "usv-nmpc"

    def __init__(self, model, H: int, qp_solver: str = "FULL_CONDENSING_HPIPM", cond_N: int | None = None):
        self.controller = make_controller(model, H, qp_solver, cond_N)
        self.horizon = H
        self.options = options(self.controller)
        self.build_seconds = float(self.controller.build_seconds)

    def reset(self) -> None:
        self.controller.reset()

    def __call__(self, nu, ref_window) -> np.ndarray:
        return self.controller(nu, ref_window)

    def last_plan(self) -> np.ndarray:
        """(H, 2) thrust plan of the last update."""
        return self.controller.plan

    def stats(self) -> dict:
        return solver_stats(_solver(self.controller))

    @property
    def failures(self) -> int:
        return int(self.controller.failure_count)
