"""Position-tracking OCPs (thesis 3.4, Appendix A) built generically from a model's `Transition`.

The pose is added around whatever velocity model the Transition holds (control/pose.py), without
asking which model it is (only `Transition.structure` is read): "recursive" gives H stages with
output h = (x, y, cos psi, sin psi, u, v, r, F1, F2) (3.22), W = diag(Q, R), terminal h_x (3.21)
with W_e = Q_f (3.25); "condensed" one stage whose u is the whole plan, weighted by
blkdiag(I_H (x) diag(Q, R), Q_f) (3.30-3.31).

The weights are not compiled in: `PositionOcp.set_weights` sets W / W_e at run time, so one build
serves every map (star, S, a user's). acados options and builds are shared with the velocity
OCP (control/options.py, control/solver.py), codegen additions included.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..codegen.generate import SolverCode
from ..models.base import Transition
from . import acados_env, condensing
from .options import PositionOcpOptions
from .pose import NY, NY_X, PoseModel, pose_model
from .solver import (CompiledOcp, apply_acados_options, build_solver, condensed_cost, model_x0_source, rti_step_for,
                     set_stage_params, solver_key, stage_dims, weight_code)
from .weights import check_weights


def stage_weights(structure: str, H: int, Q, R, Qf, scale: float) -> list[np.ndarray]:
    """The W of each acados node: recursive [W]*H + [W_e]; condensed [blkdiag(I_H (x) W, Q_f)]."""
    W = scale * np.diag(np.concatenate([Q, R]))
    if structure == "recursive":
        return [W] * H + [np.diag(np.asarray(Qf, dtype=float))]
    return [np.diag(np.concatenate([scale * np.tile(np.concatenate([Q, R]), H), np.asarray(Qf, dtype=float)]))]


@dataclass
class PositionOcp(CompiledOcp):
    """A compiled position OCP; same call pattern as control.velocity_ocp.VelocityOcp (reset/prepare/solve)."""

    n_p: int  # condensed: length of [eta; histories] (0 for recursive)
    pose: PoseModel
    _weights: tuple | None = field(default=None, init=False, repr=False)
    _p: np.ndarray | None = field(default=None, init=False, repr=False)  # condensed EXTERNAL cost: its parameters
    _x0: np.ndarray | None = field(default=None, init=False, repr=False)  # the last prepared x0 (for `predicted`)

    @property
    def weights(self) -> tuple | None:
        """(Q, R, Qf) set on the solver, or None before the first `set_weights`."""
        return self._weights

    def set_weights(self, Q, R, Qf=None) -> None:
        """Stage W = diag(Q, R), terminal Q_f (recursive) or the stacked (3.30-3.31) (condensed)."""
        Q = check_weights(Q, NY_X, "Q")
        R = check_weights(R, 2, "R")
        Qf = Q if Qf is None else check_weights(Qf, NY_X, "Qf")
        if self._weights == (Q, R, Qf):
            return
        H, s = self.horizon, self.solver
        for i, w in enumerate(stage_weights(self.structure, H, Q, R, Qf, self.options.stage_cost_scale)):
            if self._p is not None:  # EXTERNAL cost: the diagonal rides in the parameters
                ny = w.shape[0]
                self._p[-1 - ny:-1] = np.diag(w)
            else:
                s.cost_set(i, "W", w)
        self._weights = (Q, R, Qf)

    def pose_state(self, eta) -> np.ndarray:
        """The pose part of x0: (x, y, cos psi, sin psi) (recursive) or (x, y, psi) (condensed)."""
        e = np.asarray(eta, dtype=float)[:3]
        if self.structure == "recursive":
            return np.array([e[0], e[1], np.cos(e[2]), np.sin(e[2])])
        return e

    def _rollout_guess(self, x0: np.ndarray, u_guess: np.ndarray | None) -> np.ndarray:
        """(H+1, nx) states of the model rolled out over the guess (zero thrust without one): the
        warm start when there is no previous trajectory to shift."""
        plan = np.zeros(2 * self.horizon) if u_guess is None else np.ravel(u_guess)
        return np.asarray(self.pose.rollout(x0, plan)[1])

    def prepare(self, x0: np.ndarray, ref: np.ndarray, u_guess: np.ndarray | None = None) -> None:
        """x0 = [pose_state(eta); the model's x0] (PositionController); ref (H+1, 7) = y_x^ref[k .. k+H]; u_guess (H, 2) warm start."""
        s, H = self.solver, self.horizon
        self._x0 = x0
        if self.io is not None:
            if self._iterate:  # set in the same C call as the RTI step (CompiledOcp.solve)
                self._pending = (x0, ref, u_guess, dict(shift=True, x0_guess=True))
            else:
                self._pending = (x0, ref, u_guess, dict(x_traj=self._rollout_guess(x0, u_guess)))
        elif self.structure == "recursive":
            s.set(0, "lbx", x0)
            s.set(0, "ubx", x0)
            yref = np.zeros(NY)
            for i in range(H):
                yref[:NY_X] = ref[i]
                s.set(i, "yref", yref)
            s.set(H, "yref", np.ascontiguousarray(ref[H]))
            if u_guess is not None:
                for i in range(H):
                    s.set(i, "u", u_guess[i])
            xg = self._x_guess
            if xg is None:
                xg = self._rollout_guess(x0, u_guess)
                for i in range(H + 1):
                    s.set(i, "x", xg[i])
            else:  # previous state trajectory shifted by one
                s.set(0, "x", x0)
                for i in range(1, H):
                    s.set(i, "x", xg[i + 1])
                s.set(H, "x", xg[H])
        else:
            yref = np.zeros(NY * H + NY_X)
            for i in range(H):
                yref[NY * i:NY * i + NY_X] = ref[i]
            yref[NY * H:] = ref[H]
            if self._p is not None:  # EXTERNAL cost: p = [x0; yref; w; slot]
                p, n = self._p, self.n_p
                p[:n], p[n:n + yref.size] = x0, yref
                s.set(0, "p", p)
            else:
                s.set(0, "p", x0)
                s.set(0, "yref", yref)
            if u_guess is not None:
                s.set(0, "u", np.ravel(u_guess))

    def predicted(self, x0: np.ndarray, plan: np.ndarray) -> np.ndarray:
        """(H+1, 6) predicted (x, y, psi, u, v, r) of a plan from x0 (for figures; not timed)."""
        out = self.pose.rollout(x0, np.ravel(plan))
        out = out[0] if isinstance(out, (tuple, list)) else out
        return np.asarray(out)


def build_position_ocp(transition: Transition, options: PositionOcpOptions, model_hash: str) -> PositionOcp:
    """Compile (or load from the shared cache) the position OCP for this model and these options."""
    options = options.bounded_for(None)  # bounds left unset (no model at hand): the Heron's Table 4.1
    H = options.horizon
    pm = pose_model(transition, H, options.ts)
    gn = options.gauss_newton
    # the C fast paths replace generated derivative code, so they need our Gauss-Newton generation
    step = pm.c_fun_jac if gn else None
    recursive = pm.structure == "recursive"
    options = (condensing.resolve(options, int(pm.x.shape[0]), 2, H) if recursive
               else condensing.resolve(options, 1, 2 * H, 1))  # one stage: nothing to choose
    mc = weight_code(transition, options)
    blocked = recursive and (step is not None or (gn and pm.weight_symbol is not None))
    wf = {"slot_index": 0, "weight_symbol": pm.weight_symbol if step is None else None,
          "weights_as_data": pm.linear is not None} if blocked else {}
    ext = None if recursive else condensed_cost(transition, mc, H, options.ts)
    n_p = (0 if pm.p is None else int(pm.p.shape[0])) + (2 * (NY * H + NY_X) + 1 if ext else 0)
    if ext:  # p = [eta; histories; yref; w; weight slot] (codegen/multistep.py)
        wf = {"slot_index": n_p - 1, "weights_as_data": True, "external_cost": ext}
    lin = pm.linear if recursive else None  # (Vx, Vu, Vx_e): outputs linear in the state
    # the sparsity of d x_next / d x from the architecture's form (the parametric one where there is one)
    xn = pm.x_next if pm.x_next_w is None else pm.x_next_w
    plan = condensing.output_plan(options, pm.x, xn, lin[0], lin[2], H) if lin is not None else None
    code = SolverCode(jacobian=pm.jac_xu, step_source=step,
                      x0=model_x0_source(transition, options, step is not None), gauss_newton=gn,
                      cond_alg=options.hpipm_cond_alg,
                      stage_io=stage_dims(options, H, int(pm.x.shape[0]), NY, NY_X) if recursive else None,
                      rti_step=rti_step_for(options, recursive), condensing=plan, **wf)
    key = solver_key("position", transition, options, model_hash, code, n_inner=pm.n_inner)
    # placeholders: the weights are set at run time (`set_weights`) and are not part of the key
    Q = np.ones(NY_X) if options.Q is None else np.asarray(options.Q)
    R = np.ones(2) if options.R is None else np.asarray(options.R)
    Qf = Q if options.terminal_weight is None else np.asarray(options.terminal_weight)

    def make_ocp(model_name):
        import casadi as ca

        at = acados_env.template()
        ocp = at.AcadosOcp()
        m = at.AcadosModel()
        m.name = model_name
        m.x, m.u = pm.x, pm.u
        m.disc_dyn_expr = pm.x_next if wf.get("weight_symbol") is None else pm.x_next_w
        if blocked:  # the weight slot (codegen/weights.py)
            m.p, ocp.parameter_values = ca.MX.sym("w_slot", 1), np.zeros(1)
        ocp.cost.cost_type = "NONLINEAR_LS"
        if pm.structure == "condensed" and not ext:
            m.cost_y_expr = pm.y
        Ws = stage_weights(pm.structure, H, Q, R, Qf, options.stage_cost_scale)
        if pm.structure == "recursive":
            if pm.linear is not None:
                ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
                ocp.cost.Vx, ocp.cost.Vu, ocp.cost.Vx_e = pm.linear
            else:
                ocp.cost.cost_type_e = "NONLINEAR_LS"
                m.cost_y_expr = pm.y
                m.cost_y_expr_e = pm.y_e
            ocp.cost.W, ocp.cost.W_e = Ws[0], Ws[-1]
            ocp.cost.yref, ocp.cost.yref_e = np.zeros(NY), np.zeros(NY_X)
            nu = 2
            ocp.constraints.x0 = np.zeros(pm.x.shape[0])
        elif ext:  # our C: the network's Jacobian once, the pose rolled out, the Gauss-Newton Hessian;
            # these expressions only tell acados_template the cost's kind
            m.p = ca.MX.sym("p", n_p)
            ocp.parameter_values = np.zeros(n_p)
            ocp.cost.cost_type = "EXTERNAL"
            m.cost_expr_ext_cost = 0.5 * ca.sumsqr(pm.u)
            m.cost_expr_ext_cost_custom_hess = ca.MX(2 * H + 1, 2 * H + 1)
            ocp.cost.cost_type_e = "LINEAR_LS"
            ocp.cost.Vx_e, ocp.cost.W_e, ocp.cost.yref_e = np.ones((1, 1)), np.zeros((1, 1)), np.zeros(1)
            nu = 2 * H
            ocp.constraints.x0 = np.zeros(1)
        else:
            m.p = pm.p
            ocp.parameter_values = np.zeros(pm.p.shape[0])
            ocp.cost.W = Ws[0]
            ocp.cost.yref = np.zeros(NY * H + NY_X)
            ocp.cost.cost_type_e = "LINEAR_LS"  # the terminal part is in the stage output: zero-weight dummy
            ocp.cost.Vx_e = np.ones((1, 1))
            ocp.cost.W_e = np.zeros((1, 1))
            ocp.cost.yref_e = np.zeros(1)
            nu = 2 * H
            ocp.constraints.x0 = np.zeros(1)
        ocp.model = m
        ocp.constraints.lbu, ocp.constraints.ubu = options.thrust_box(nu // 2)
        ocp.constraints.idxbu = np.arange(nu)
        apply_acados_options(ocp, options, H if recursive else 1, False)
        return ocp

    built = build_solver(key, make_ocp, options, code, pm.n_inner, transition.initial_state, mc.weights)
    if blocked:
        set_stage_params(built.handle.solver, H, np.array([float(built.slot)]))
    ocp = PositionOcp(pm.structure, H, int(pm.x.shape[0]), built.handle, options,
                      n_p=0 if pm.p is None else int(pm.p.shape[0]), pose=pm, compiled_x0=built.x0, io=built.io)
    if ext:
        ocp._p = np.zeros(n_p)
        ocp._p[-1] = float(built.slot)
    if options.Q is not None and options.R is not None:
        ocp.set_weights(options.Q, options.R, options.Qf)
    return ocp
