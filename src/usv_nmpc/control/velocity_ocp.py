"""Velocity-tracking OCPs (thesis 3.3, Appendix A) built from a model's `Transition`, solved by acados.

One builder per predictor structure, chosen by `Transition.structure`:

- "recursive" (Fossen x = nu; Seq2Seq x = [nu, h, c]): H stages of DISCRETE dynamics
  x_{i+1} = x_next(x_i, u_i), stage output y_i = [nu(x_i); tau_i] with W = diag(Q, R), terminal
  y_H = nu(x_H) with W_e = Q_f (eq. 3.5). nu(x) linear in x -> LINEAR_LS (Appendix A),
  otherwise NONLINEAR_LS.
- "condensed" (MS-MLP): acados needs N >= 1 stage, so the OCP has one stage whose u is the whole
  thrust plan in R^{2H} and whose output is y = [nu_horizon(hist, u); u] (eq. 3.20, NONLINEAR_LS).
  The histories enter as the parameter p (set once per update) rather than as a constant state,
  so acados differentiates only with respect to the plan; the state is a 1-D dummy.
  The last predicted step nu_{k+H} is weighted by Q_f (= Q by default, so eq. 3.20 exactly).

Cost scaling: acados multiplies each stage cost by its time step and the terminal cost by 1, so
with the usual tf = H Ts the stages weigh Ts against the terminal cost. We set unit time steps
(tf = N; Ts lives in the discrete models) and put that factor into W explicitly as
`stage_cost_scale` (default Ts, what the thesis's acados set-up computed; 1.0 is eq. 3.5 literally),
which also covers the one-stage condensed form.

Generated code (codegen/): with GAUSS_NEWTON no exact Hessians are compiled (the dynamics go
through acados's generic extension point, codegen/dynamics.py); a model's `Transition.hooks` may give its own Jacobian (compiled instead of
CasADi's AD), a hand-written C step + Jacobian for the hot per-stage call (the Seq2Seq: ~7 us
instead of ~40 us per stage) and a C x0 map; HPIPM's full condensing uses `hpipm_cond_alg`
("N3-nx2" by default, cheaper for nx = 67, nu = 2); x0, references and warm start go in one
custom_update call. Without hooks, CasADi's AD and code generation are used.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import numpy as np

from ..codegen.generate import SolverCode
from ..codegen.multistep import velocity_cost_sources
from ..models.base import Transition
from . import acados_env, condensing
from .options import VelocityOcpOptions
from .solver import (CompiledOcp, apply_acados_options, build_solver, linear_output, model_x0_source, rti_step_for,
                     set_stage_params, solver_key, stage_dims, weight_code, weight_fields)


@dataclass
class VelocityOcp(CompiledOcp):
    """A compiled velocity OCP and the few calls the closed loop makes on it."""

    n_hist: int  # condensed: length of the history parameter (0 for recursive)
    sqp: bool = False  # a full SQP solve (for the converged reference), not RTI
    _p: np.ndarray | None = field(default=None, init=False, repr=False)  # condensed EXTERNAL cost: its parameters

    def prepare(self, x0: np.ndarray, ref: np.ndarray, u_guess: np.ndarray | None = None) -> None:
        """x0 (nx,) or history (n_hist,); ref (H+1, 3) = nu_ref[k .. k+H]; u_guess (H, 2) warm start."""
        s = self.solver
        H = self.horizon
        if self.io is not None:
            warm = u_guess is not None
            # set in the same C call as the RTI step (CompiledOcp.solve)
            self._pending = (x0, ref, u_guess, dict(shift=warm and self._iterate, x0_guess=warm))
        elif self.structure == "recursive":
            s.set(0, "lbx", x0)
            s.set(0, "ubx", x0)
            yref = np.zeros(5)
            for i in range(H):
                yref[:3] = ref[i]
                s.set(i, "yref", yref)
            s.set(H, "yref", ref[H])
            if u_guess is not None:
                xg = self._x_guess
                for i in range(H):
                    s.set(i, "u", u_guess[i])
                s.set(0, "x", x0)
                if xg is not None:  # previous state trajectory shifted by one
                    for i in range(1, H):
                        s.set(i, "x", xg[i + 1])
                    s.set(H, "x", xg[H])
        elif self._p is not None:  # EXTERNAL cost: the references ride in the parameters
            p, n = self._p, self.n_hist
            p[:n] = x0
            p[n:n + 3 * H] = ref[1:].ravel()
            s.set(0, "p", p)
            if u_guess is not None:
                s.set(0, "u", u_guess.ravel())
        else:
            s.set(0, "p", x0)
            s.set(0, "yref", np.concatenate([ref[1:].ravel(), np.zeros(2 * H)]))
            if u_guess is not None:
                s.set(0, "u", u_guess.ravel())

    def predicted_nu(self) -> np.ndarray | None:
        """Recursive only: the state trajectory of the last solve (H+1, nx); call it before the next prepare."""
        return self.states()


def build_velocity_ocp(transition: Transition, options: VelocityOcpOptions, model_hash: str,
                       sqp: bool = False) -> VelocityOcp:
    """Compile (or load from the cache) the velocity OCP for this model and these options."""
    options = options.bounded_for(None)  # bounds left unset (no model at hand): the Heron's Table 4.1
    if transition.structure == "recursive":
        return _build_recursive(transition, options, model_hash, sqp)
    if transition.structure == "condensed":
        return _build_condensed(transition, options, model_hash, sqp)
    raise ValueError(f"unknown Transition.structure {transition.structure!r}; expected 'recursive' or 'condensed'")


def _build_recursive(tr: Transition, options: VelocityOcpOptions, model_hash: str, sqp: bool) -> VelocityOcp:
    import casadi as ca

    x, u = tr.x, tr.u
    nx, nu_dim = x.shape[0], u.shape[0]
    if nu_dim != 2 or tr.nu.shape[0] != 3:
        raise ValueError(f"{tr.name}: recursive Transition needs u in R^2 and nu(x) in R^3, got {u.shape}, {tr.nu.shape}")
    H = options.horizon
    options = condensing.resolve(options, nx, nu_dim, H)
    Vnu = linear_output(tr.nu, x, u)
    gn = options.gauss_newton
    # the C step covers value + Jacobian only, not the exact Hessian's code
    mc = weight_code(tr, options)
    blocked = mc.step is not None or mc.parametric is not None  # the model's numbers in a weight block
    par = tr.hooks.parametric
    # the sparsity of d x_next / d x from the architecture's form (the parametric one where there is one)
    plan = condensing.output_plan(options, x, tr.x_next if par is None else par.x_next,
                                  None if Vnu is None else np.vstack([Vnu, np.zeros((2, nx))]), Vnu, H,
                                  sqp)  # outputs [nu; tau]: Vx, Vx_e
    code = SolverCode(jacobian=tr.hooks.jacobian, step_source=mc.step,
                      x0=model_x0_source(tr, options, mc.step is not None), gauss_newton=gn,
                      cond_alg=options.hpipm_cond_alg, stage_io=stage_dims(options, H, nx, 5, 3),
                      rti_step=rti_step_for(options, True), condensing=plan, **weight_fields(mc, Vnu is not None))
    key = solver_key("velocity", tr, options, model_hash, code, sqp, nx=nx,
                     cost="LINEAR_LS" if Vnu is not None else "NONLINEAR_LS")

    def make_ocp(model_name):
        at = acados_env.template()
        ocp = at.AcadosOcp()
        m = at.AcadosModel()
        m.name = model_name
        m.x, m.u = x, u
        m.disc_dyn_expr = tr.x_next if code.weight_symbol is None else tr.hooks.parametric.x_next
        if blocked:  # the weight slot (codegen/weights.py)
            m.p, ocp.parameter_values = ca.MX.sym("w_slot", 1), np.zeros(1)
        ocp.model = m
        W = options.stage_cost_scale * np.diag(np.concatenate([options.Q, options.R]))
        We = np.diag(options.terminal_weight)
        if Vnu is not None:
            ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
            Vx = np.zeros((5, nx))
            Vx[:3] = Vnu
            Vu = np.zeros((5, 2))
            Vu[3:, :] = np.eye(2)
            ocp.cost.Vx, ocp.cost.Vu, ocp.cost.Vx_e = Vx, Vu, Vnu.copy()
        else:
            ocp.cost.cost_type = ocp.cost.cost_type_e = "NONLINEAR_LS"
            m.cost_y_expr = ca.vertcat(tr.nu, u)
            m.cost_y_expr_e = tr.nu
        ocp.cost.W, ocp.cost.W_e = W, We
        ocp.cost.yref, ocp.cost.yref_e = np.zeros(5), np.zeros(3)
        ocp.constraints.lbu, ocp.constraints.ubu = options.thrust_box()
        ocp.constraints.idxbu = np.array([0, 1])
        ocp.constraints.x0 = np.zeros(nx)
        apply_acados_options(ocp, options, H, sqp)
        return ocp

    built = build_solver(key, make_ocp, options, code, nx, tr.initial_state, mc.weights)
    if blocked:
        set_stage_params(built.handle.solver, H, np.array([float(built.slot)]))
    return VelocityOcp("recursive", H, nx, built.handle, options, n_hist=0, sqp=sqp, compiled_x0=built.x0,
                       io=built.io)


def _build_condensed(tr: Transition, options: VelocityOcpOptions, model_hash: str, sqp: bool) -> VelocityOcp:
    import casadi as ca

    H = options.horizon
    if tr.horizon is not None and tr.horizon != H:
        raise ValueError(f"{tr.name} was trained for H = {tr.horizon}; the OCP asks for H = {H}")
    if tr.nu_horizon is None or tr.nu_horizon.shape[0] != 3 * H or tr.u.shape[0] != 2 * H:
        raise ValueError(f"{tr.name}: condensed Transition needs u in R^{2 * H} and nu_horizon in R^{3 * H}")
    n_hist = tr.x.shape[0]
    options = condensing.resolve(options, 1, 2 * H, 1)  # one stage: nothing to choose (N3-nx2)
    ms = weight_code(tr, options)
    ext = None if ms.multistep is None else partial(velocity_cost_sources, stages=("initial", "path"),
                                                    kernel=ms.multistep, n_hist=n_hist)
    n_p = n_hist + (10 * H + 1 if ext else 0)  # EXTERNAL cost: p = [histories; yref; w; weight slot]
    code = SolverCode(gauss_newton=options.gauss_newton, cond_alg=options.hpipm_cond_alg, external_cost=ext,
                      **({"slot_index": n_p - 1, "weights_as_data": True} if ext else {}))
    key = solver_key("velocity", tr, options, model_hash, code, sqp, n_hist=n_hist)
    q = options.stage_cost_scale * np.tile(np.asarray(options.Q, float), H)
    q[-3:] = options.terminal_weight  # nu_{k+H} is the terminal output of eq. (3.5)
    w = np.concatenate([q, options.stage_cost_scale * np.tile(np.asarray(options.R, float), H)])

    def make_ocp(model_name):
        at = acados_env.template()
        ocp = at.AcadosOcp()
        m = at.AcadosModel()
        m.name = model_name
        hist = ca.MX.sym("hist", n_p)
        plan = ca.MX.sym("plan", 2 * H)
        dummy = ca.MX.sym("x", 1)
        m.x, m.u, m.p = dummy, plan, hist
        m.disc_dyn_expr = dummy  # the histories are constant over the one stage
        if ext:  # our C (the network's Jacobian once, the Gauss-Newton Hessian J^T diag(w) J); these
            # expressions only tell acados_template the cost's kind
            ocp.cost.cost_type = "EXTERNAL"
            m.cost_expr_ext_cost = 0.5 * ca.sumsqr(plan)
            m.cost_expr_ext_cost_custom_hess = ca.MX(2 * H + 1, 2 * H + 1)
        else:
            f = ca.Function(f"{model_name}_horizon", [tr.x, tr.u], [tr.nu_horizon])
            m.cost_y_expr = ca.vertcat(f(hist, plan), plan)
            ocp.cost.cost_type = "NONLINEAR_LS"
            ocp.cost.W = np.diag(w)
            ocp.cost.yref = np.zeros(5 * H)
        ocp.model = m
        ocp.cost.cost_type_e = "LINEAR_LS"  # nothing left at the terminal node: a zero-weight dummy
        ocp.cost.Vx_e = np.ones((1, 1))
        ocp.cost.W_e = np.zeros((1, 1))
        ocp.cost.yref_e = np.zeros(1)
        ocp.constraints.lbu, ocp.constraints.ubu = options.thrust_box(H)  # plan = [tau_0; tau_1; ...]
        ocp.constraints.idxbu = np.arange(2 * H)
        ocp.constraints.x0 = np.zeros(1)
        ocp.parameter_values = np.zeros(n_p)
        apply_acados_options(ocp, options, 1, sqp)
        return ocp

    built = build_solver(key, make_ocp, options, code, 0, tr.initial_state, ms.weights)
    ocp = VelocityOcp("condensed", H, 1, built.handle, options, n_hist=n_hist, sqp=sqp)
    if ext:
        ocp._p = np.concatenate([np.zeros(n_hist + 5 * H), w, [float(built.slot)]])
    return ocp
