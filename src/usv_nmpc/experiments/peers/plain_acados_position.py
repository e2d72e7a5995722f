"""The position OCP in plain acados: the reference peer the study times beside ours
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

from .plain_acados import PlainPeer, build_solver, nls_ocp

NP = 4  # (x, y, cos psi, sin psi)


def _pose_ocp(tr, H: int, opts: dict, Q, R, Qf, name: str, Ts: float):
    import casadi as ca

    from ...control import acados_env
    from ...control.pose import midpoint_pose_cs

    at = acados_env.template()
    nx = tr.x.shape[0]
    f = ca.Function("f", [tr.x, tr.u], [tr.x_next])
    g = ca.Function("g", [tr.x], [tr.nu])
    X, U = ca.MX.sym("x_pos", NP + nx), ca.MX.sym("tau", 2)
    pose, xin = X[:NP], X[NP:]
    x1 = f(xin, U)
    m = at.AcadosModel()
    m.name = name
    m.x, m.u = X, U
    m.disc_dyn_expr = ca.vertcat(midpoint_pose_cs(pose, g(xin), g(x1), Ts), x1)
    m.cost_y_expr = ca.vertcat(pose, g(xin), U)
    m.cost_y_expr_e = ca.vertcat(pose, g(xin))
    ocp = nls_ocp(m, H, (Q, R, Qf), NP + nx, opts, Ts)
    step = ca.Function("step", [X, U], [m.disc_dyn_expr])
    return ocp, step


def _build(model, tr, H, opts, Q, R, Qf, Ts):
    """(solver, CasADi step) through plain_acados's cached build, with the position OCP."""
    _, step = _pose_ocp(tr, H, opts, Q, R, Qf, "ppos_step", Ts)
    solver, _, _ = build_solver(model, tr, H, opts, Ts,
                                make_ocp=lambda name: _pose_ocp(tr, H, opts, Q, R, Qf, name, Ts)[0],
                                key_extra={"position": 1, "Q": list(Q), "R": list(R), "Qf": list(Qf)})
    return solver, step


class PlainAcadosPosition(PlainPeer):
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
        self._histories(model, opts)

    def _rollout(self, x0, plan):
        xs = [np.asarray(x0, float)]
        for i in range(self.horizon):
            xs.append(np.asarray(self.step(xs[-1], plan[i]), float).ravel())
        return np.array(xs)

    def __call__(self, nu, eta, ref) -> np.ndarray:
        s, H = self.solver, self.horizon
        nu, eta, ref = np.asarray(nu, float).reshape(3), np.asarray(eta, float).reshape(3), np.asarray(ref, float)
        inner = self._encode(nu)
        x0 = np.concatenate([[eta[0], eta[1], np.cos(eta[2]), np.sin(eta[2])], inner])
        self._set_problem(x0, ref)
        guess = self._shifted_plan()
        if guess is None:
            guess = np.zeros((H, 2))
        for i in range(H):
            s.set(i, "u", guess[i])
        if self.x_traj is None:  # no previous solution: the model rolled out over the guess
            xg = self._rollout(x0, guess)
            for i in range(H + 1):
                s.set(i, "x", xg[i])
        else:
            self._set_shifted_states(x0)
        status = s.solve()
        plan = self._read_stages()
        if status != 0 or not np.all(np.isfinite(plan)):
            self.failures += 1
            plan = guess
            s.reset()
            self.x_traj = None
        return self._apply(plan)
