"""The position OCP in plain acados (issue #14): the reference peer the study times beside ours
(Table 4.10) and benchmarks/bench_peers.py --position imports.

The plain-acados position OCP is written as a user of acados_template writes it (as the thesis did):
state [x, y, cos psi, sin psi; model state], the model's MX step and the midpoint pose update
(3.23-3.24) as `disc_dyn_expr`, NONLINEAR_LS on h = (x, y, cos psi, sin psi, nu, F1, F2) (3.22)
with W = diag(Q, R) per stage and W_e = diag(Qf), tf = H Ts (acados weighs each stage by Ts),
SQP_RTI / GAUSS_NEWTON / FULL_CONDENSING_HPIPM, the ctypes AcadosOcpSolver, per-stage `set` calls,
the encoder in NumPy. Warm start: the previous solution shifted by one; without one (the first
update), the model rolled out over zero thrust, which is what usv-nmpc's position OCP starts from.
Recursive models only (Fossen, Seq2Seq, GRU); the task: the star map (4.6.1) from its start, noiseless.
"""
from __future__ import annotations

import time

import numpy as np

from .plain_acados import STATS, build_solver

NP = 4  # (x, y, cos psi, sin psi)


def _pose_ocp(tr, H: int, opts: dict, Q, R, Qf, name: str, Ts: float):
    import casadi as ca

    from ..control import acados_env
    from ..control.pose import midpoint_pose_cs

    at = acados_env.template()
    nx = tr.x.shape[0]
    f = ca.Function("f", [tr.x, tr.u], [tr.x_next])
    g = ca.Function("g", [tr.x], [tr.nu])
    X, U = ca.MX.sym("x_pos", NP + nx), ca.MX.sym("tau", 2)
    pose, xin = X[:NP], X[NP:]
    x1 = f(xin, U)
    ocp = at.AcadosOcp()
    m = at.AcadosModel()
    m.name = name
    m.x, m.u = X, U
    m.disc_dyn_expr = ca.vertcat(midpoint_pose_cs(pose, g(xin), g(x1), Ts), x1)
    m.cost_y_expr = ca.vertcat(pose, g(xin), U)
    m.cost_y_expr_e = ca.vertcat(pose, g(xin))
    ocp.model = m
    ocp.dims.N = H
    ocp.cost.cost_type = ocp.cost.cost_type_e = "NONLINEAR_LS"
    ocp.cost.W = np.diag(np.concatenate([Q, R]))
    ocp.cost.W_e = np.diag(Qf)
    ocp.cost.yref, ocp.cost.yref_e = np.zeros(9), np.zeros(7)
    ocp.constraints.lbu = np.full(2, opts["thrust_min"])
    ocp.constraints.ubu = np.full(2, opts["thrust_max"])
    ocp.constraints.idxbu = np.arange(2)
    ocp.constraints.x0 = np.zeros(NP + nx)
    so = ocp.solver_options
    so.tf = H * Ts
    so.integrator_type = "DISCRETE"
    so.nlp_solver_type = "SQP_RTI"
    so.hessian_approx = "GAUSS_NEWTON"
    so.qp_solver = opts["qp_solver"]
    so.qp_solver_iter_max = int(opts.get("qp_solver_iter_max", 50))
    so.print_level = 0
    step = ca.Function("step", [X, U], [m.disc_dyn_expr])
    return ocp, step


def _build(model, tr, H, opts, Q, R, Qf, Ts):
    """(solver, CasADi step) through plain_acados's cached build, with the position OCP."""
    _, step = _pose_ocp(tr, H, opts, Q, R, Qf, "ppos_step", Ts)
    solver, _, _ = build_solver(model, tr, H, opts, Ts,
                                make_ocp=lambda name: _pose_ocp(tr, H, opts, Q, R, Qf, name, Ts)[0],
                                key_extra={"position": 1, "Q": list(Q), "R": list(R), "Qf": list(Qf)})
    return solver, step


class PlainAcadosPosition:
    """tau = peer(nu, eta, ref_window (H+1, 7)), reset(), stats(), last_plan()."""

    def __init__(self, model, H: int, opts: dict, weights, Ts: float):
        self.tr = model.transition(H)
        if self.tr.structure != "recursive":
            raise ValueError(f"{model.name}: the position peer takes recursive models only")
        self.horizon, self.Ts = H, Ts
        self.nx = NP + self.tr.x.shape[0]
        Q, R, Qf = (np.asarray(w, float) for w in weights)
        t0 = time.perf_counter()
        self.solver, self.step = _build(model, self.tr, H, dict(opts), Q, R, Qf, Ts)
        self.build_seconds = time.perf_counter() - t0
        self.n_vel = max(1, int(getattr(model, "vel_history", 1)))
        self.n_thr = max(0, int(getattr(model, "thrust_history", 0)))
        self.lo, self.hi = (np.broadcast_to(np.asarray(opts[k], float), (2,)).copy()
                            for k in ("thrust_min", "thrust_max"))
        self.reset()

    def reset(self) -> None:
        self.solver.reset()
        self.nu_hist, self.tau_hist = None, np.zeros((self.n_thr, 2))
        self.plan = self.x_traj = None
        self.failures = 0

    def _rollout(self, x0, plan):
        xs = [np.asarray(x0, float)]
        for i in range(self.horizon):
            xs.append(np.asarray(self.step(xs[-1], plan[i]), float).ravel())
        return np.array(xs)

    def __call__(self, nu, eta, ref) -> np.ndarray:
        s, H = self.solver, self.horizon
        nu, eta, ref = np.asarray(nu, float).reshape(3), np.asarray(eta, float).reshape(3), np.asarray(ref, float)
        self.nu_hist = np.tile(nu, (self.n_vel, 1)) if self.nu_hist is None else \
            np.vstack([self.nu_hist[1:], nu[None, :]])
        inner = np.asarray(self.tr.initial_state(self.nu_hist, self.tau_hist), float).ravel()  # NumPy encoder
        x0 = np.concatenate([[eta[0], eta[1], np.cos(eta[2]), np.sin(eta[2])], inner])
        s.set(0, "lbx", x0)
        s.set(0, "ubx", x0)
        for i in range(H):
            s.set(i, "yref", np.concatenate([ref[i], np.zeros(2)]))
        s.set(H, "yref", ref[H])
        guess = np.zeros((H, 2)) if self.plan is None else np.vstack([self.plan[1:], self.plan[-1:]])
        for i in range(H):
            s.set(i, "u", guess[i])
        if self.x_traj is None:  # no previous solution: the model rolled out over the guess
            xg = self._rollout(x0, guess)
            for i in range(H + 1):
                s.set(i, "x", xg[i])
        else:
            s.set(0, "x", x0)
            for i in range(1, H):
                s.set(i, "x", self.x_traj[i + 1])
            s.set(H, "x", self.x_traj[H])
        status = s.solve()
        plan = np.array([s.get(i, "u") for i in range(H)])
        self.x_traj = np.array([s.get(i, "x") for i in range(H + 1)])
        if status != 0 or not np.all(np.isfinite(plan)):
            self.failures += 1
            plan = guess
            s.reset()
            self.x_traj = None
        self.plan = np.clip(plan, self.lo, self.hi)
        tau = self.plan[0].copy()
        if self.n_thr:
            self.tau_hist = np.vstack([self.tau_hist[1:], tau[None, :]])
        return tau

    def last_plan(self) -> np.ndarray:
        return self.plan.copy()

    def stats(self) -> dict:
        return {k: float(np.ravel(self.solver.get_stats(k))[0]) for k in STATS}
