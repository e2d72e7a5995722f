"""The pose around a velocity model (thesis 3.4): midpoint kinematics (3.23-3.24) and the MX
augmentation of a `Transition` into the position OCP's model (`pose_model`).

- "recursive" (Fossen x = nu, Seq2Seq x = [nu, h, c]): x_pos = [pose; x] with the heading carried
  as (cos psi, sin psi) (`midpoint_pose_cs`, the same update): the outputs h_x = (x, y, cos psi,
  sin psi, nu) are linear in the state and, when nu(x) is linear, the cost is LINEAR_LS. A
  model's own Jacobian (hooks.jacobian) is composed with the pose kinematics by the chain rule;
  a model's C step (hooks) gives the whole stage as one C function (codegen.pose_step).
- "condensed" (MS-MLP): the pose is rolled out over nu_horizon(x, plan) with (3.24); the stage
  output stacks y[k .. k+H-1] (3.29) and h_x(eta_{k+H}, nu_{k+H}) (3.31); the state
  [eta; histories] is the parameter p, the acados state a 1-D dummy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..codegen import sources
from ..codegen.pose_step import NP, pose_step_c_source
from ..config import TS
from ..models.base import Transition
from .options import NY_X
from .solver import linear_output

NY = NY_X + 2  # h: h_x plus F1, F2 (eq. 3.22)
__all__ = ["NP", "NY", "NY_X", "PoseModel", "midpoint_pose", "midpoint_pose_cs", "pose_model"]


def midpoint_pose(eta, nu0, nu1, ts: float):
    """eta+ = eta + ts R(psi_avg) nu_avg with nu_avg = (nu0 + nu1)/2, psi_avg = psi + ts r_avg / 2.

    Works on CasADi expressions and on NumPy (3,) arrays alike.
    """
    import casadi as ca

    numeric = isinstance(eta, np.ndarray)
    cos, sin = (np.cos, np.sin) if numeric else (ca.cos, ca.sin)
    ua, va, ra = (0.5 * (nu0[i] + nu1[i]) for i in range(3))
    psa = eta[2] + 0.5 * ts * ra
    c, s = cos(psa), sin(psa)
    out = (eta[0] + ts * (c * ua - s * va), eta[1] + ts * (s * ua + c * va), eta[2] + ts * ra)
    return np.array(out, dtype=float) if numeric else ca.vertcat(*out)


def midpoint_pose_cs(p, nu0, nu1, ts: float):
    """(3.23-3.24) with the heading carried as (cos psi, sin psi): p = (x, y, c, s).

    psi_avg = psi + a and psi+ = psi + 2a with a = ts r_avg / 2 become rotations of (c, s) by a
    and 2a: the same update, and the outputs h_x = (x, y, c, s, nu) are then linear in the state.
    """
    import casadi as ca

    ua, va, ra = (0.5 * (nu0[i] + nu1[i]) for i in range(3))
    a = 0.5 * ts * ra
    ca_, sa = ca.cos(a), ca.sin(a)
    c2, s2 = ca.cos(2 * a), ca.sin(2 * a)
    c, s = p[2], p[3]
    cm, sm = c * ca_ - s * sa, s * ca_ + c * sa
    return ca.vertcat(p[0] + ts * (cm * ua - sm * va), p[1] + ts * (sm * ua + cm * va), c * c2 - s * s2, s * c2 + c * s2)


def output_hx(eta, nu):
    """h_x (3.21) = (x, y, cos psi, sin psi, nu) from a pose (x, y, psi) and a velocity (MX)."""
    import casadi as ca

    return ca.vertcat(eta[0], eta[1], ca.cos(eta[2]), ca.sin(eta[2]), nu)


@dataclass
class PoseModel:
    """The Transition with the pose added: CasADi pieces of the position OCP."""

    structure: str
    x: object  # acados state (recursive: [eta; x]; condensed: 1-D dummy)
    u: object  # tau (recursive) or the plan in R^{2H} (condensed)
    p: object | None  # condensed: [eta; histories]
    x_next: object
    y: object  # stage output
    y_e: object | None  # terminal output (recursive)
    jac_xu: object | None  # custom d x_next / d [x; u] (recursive, when the model gives one)
    n_inner: int  # size of the model's own x
    rollout: object  # casadi Function: (x0 or p, plan (2H,)) -> predicted poses and velocities (H+1, 6)
    linear: tuple | None = None  # (Vx, Vu, Vx_e) when the outputs are linear in the state (LINEAR_LS)
    # (function_name) -> C source of the whole step + Jacobian (codegen.pose_step), when the
    # Transition offers its C step (hooks, codegen.sources) and nu(x) is linear; else None (MX path)
    c_fun_jac: object | None = None
    # the MX path of a parametric model (hooks.parametric): x_next with its parameters as the MX input
    # weight_symbol (the compiled solver reads them as data); x_next above holds their values
    x_next_w: object | None = None
    weight_symbol: object | None = None


def pose_model(tr: Transition, horizon: int, ts: float = TS, *, model_step=None, in_place: bool = True) -> PoseModel:
    """Augment a Transition with the midpoint pose propagation; see the module docstring.

    model_step: the model's C step (default: from its hooks, codegen.sources.model_step_source);
    in_place: it writes its Jacobian into the pose step's columns (see codegen.pose_step)."""
    import casadi as ca

    nx = tr.x.shape[0]
    if tr.structure == "recursive":
        if tr.u.shape[0] != 2 or tr.nu.shape[0] != 3:
            raise ValueError(f"{tr.name}: recursive Transition needs u in R^2 and nu(x) in R^3, "
                             f"got {tr.u.shape}, {tr.nu.shape}")
        f = ca.Function("f_model", [tr.x, tr.u], [tr.x_next])
        g = ca.Function("nu_of_x", [tr.x], [tr.nu])
        X = ca.MX.sym("x_pos", NP + nx)  # [x, y, cos psi, sin psi; model state]
        U = ca.MX.sym("tau", 2)
        pose, xin = X[:NP], X[NP:]
        x1 = f(xin, U)
        nu0, nu1 = g(xin), g(x1)
        x_next = ca.vertcat(midpoint_pose_cs(pose, nu0, nu1, ts), x1)
        hx = ca.vertcat(pose, nu0)
        jac_xu = None
        jac = tr.hooks.jacobian
        if jac is not None:  # chain rule around the model's own Jacobian
            Fj = ca.Function("jac_model", [tr.x, tr.u], [jac])
            Gj = ca.Function("jac_nu", [tr.x], [ca.jacobian(tr.nu, tr.x)])
            e_s, n0_s, n1_s = ca.MX.sym("e", NP), ca.MX.sym("n0", 3), ca.MX.sym("n1", 3)
            m = midpoint_pose_cs(e_s, n0_s, n1_s, ts)
            Dm = ca.Function("jac_pose", [e_s, n0_s, n1_s],
                             [ca.jacobian(m, e_s), ca.jacobian(m, n0_s), ca.jacobian(m, n1_s)])
            J = Fj(xin, U)
            Jx, Ju = J[:, :nx], J[:, nx:]
            De, D0, D1 = Dm(pose, nu0, nu1)
            G1 = ca.mtimes(D1, Gj(x1))
            top = ca.horzcat(De, ca.mtimes(D0, Gj(xin)) + ca.mtimes(G1, Jx), ca.mtimes(G1, Ju))
            bottom = ca.horzcat(ca.MX(nx, NP), Jx, Ju)
            jac_xu = ca.vertcat(top, bottom)
        # numeric rollout of a plan (warm starts and drawn predictions)
        step = ca.Function("pos_step", [X, U], [x_next])
        plan = ca.MX.sym("plan", 2 * horizon)
        xs = [X]
        for i in range(horizon):
            xs.append(step(xs[-1], plan[2 * i:2 * i + 2]))
        rows = [ca.vertcat(xk[0], xk[1], ca.atan2(xk[3], xk[2]), g(xk[NP:])).T for xk in xs]
        rollout = ca.Function("pos_rollout", [X, plan], [ca.vertcat(*rows), ca.horzcat(*xs).T])
        Vnu = linear_output(tr.nu, tr.x, tr.u)  # nu(x) linear (Fossen, Seq2Seq): LINEAR_LS outputs
        lin = None
        if Vnu is not None:
            Vx = np.zeros((NY, NP + nx))
            Vx[:NP, :NP] = np.eye(NP)
            Vx[NP:NY_X, NP:] = Vnu
            Vu = np.zeros((NY, 2))
            Vu[NY_X:] = np.eye(2)
            lin = (Vx, Vu, Vx[:NY_X].copy())
        model_c = sources.model_step_source(tr.hooks) if model_step is None else model_step
        c_step = None
        if model_c is not None and Vnu is not None:
            def c_step(name, _model_c=model_c, _V=Vnu.copy(), _ts=float(ts), _direct=in_place):
                return pose_step_c_source(name, _model_c, _V, _ts, in_place=_direct)
        x_next_w = theta = None
        par = tr.hooks.parametric
        if c_step is None and par is not None and jac is None:
            theta = par.symbol
            x1w = ca.Function("f_model_w", [tr.x, tr.u, theta], [par.x_next])(xin, U, theta)
            x_next_w = ca.vertcat(midpoint_pose_cs(pose, nu0, g(x1w), ts), x1w)
        return PoseModel("recursive", X, U, None, x_next, ca.vertcat(hx, U), hx, jac_xu, nx, rollout, lin, c_step,
                         x_next_w, theta)

    if tr.structure == "condensed":
        H = horizon
        if tr.horizon is not None and tr.horizon != H:
            raise ValueError(f"{tr.name} was trained for H = {tr.horizon}; the OCP asks for H = {H}")
        if tr.nu_horizon is None or tr.nu_horizon.shape[0] != 3 * H or tr.u.shape[0] != 2 * H:
            raise ValueError(f"{tr.name}: condensed Transition needs u in R^{2 * H} and nu_horizon in R^{3 * H}")
        fh = ca.Function("nu_horizon", [tr.x, tr.u], [tr.nu_horizon])
        g = ca.Function("nu_k", [tr.x], [tr.nu])
        P = ca.MX.sym("eta_hist", 3 + nx)
        plan = ca.MX.sym("plan", 2 * H)
        eta, hist = P[:3], P[3:]
        nus = [g(hist)]
        nh = fh(hist, plan)
        nus += [nh[3 * i:3 * i + 3] for i in range(H)]
        etas = [eta]
        for i in range(H):
            etas.append(midpoint_pose(etas[-1], nus[i], nus[i + 1], ts))
        ys = [ca.vertcat(output_hx(etas[i], nus[i]), plan[2 * i:2 * i + 2]) for i in range(H)]
        y = ca.vertcat(*ys, output_hx(etas[H], nus[H]))
        dummy = ca.MX.sym("x", 1)
        rows = [ca.vertcat(etas[i], nus[i]).T for i in range(H + 1)]
        rollout = ca.Function("pos_rollout", [P, plan], [ca.vertcat(*rows)])
        return PoseModel("condensed", dummy, plan, P, dummy, y, None, None, nx, rollout)
    raise ValueError(f"unknown Transition.structure {tr.structure!r}; expected 'recursive' or 'condensed'")
