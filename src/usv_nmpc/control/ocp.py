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

Derivatives: with GAUSS_NEWTON the dynamics/cost Hessians are never evaluated, so we generate
them as structural zeros (less code to compile). If `Transition.extra["jacobian"]` holds an MX
expression of d x_next / d [x; u] (nx x (nx + nu), in the Transition's own symbols), it is used
instead of CasADi's AD of x_next (e.g. the analytic LSTM-cell Jacobian, see models/lstm_jacobian.py).
If `Transition.extra["c_fun_jac"]` is a callable `(function_name) -> C source`, that C (CasADi's
generated-code ABI, dense arguments: (x, u, p) -> (x_next, (d x_next / d [u; x])^T)) replaces the
CasADi code of the hot function, the dynamics value + Jacobian evaluated at every stage of every
RTI step (e.g. models/lstm_jacobian.decoder_c_source, ~7 us instead of ~40 us per stage for the
Seq2Seq). The source is part of the solver cache key.

Condensing: acados always builds HPIPM's full condensing with algorithm "N2-nx3" (a Riccati-like
recursion, O(N nx^3)); for the Seq2Seq (nx = 67, nu = 2) the "N3-nx2" variant (O(N^2 nx^2 nu))
is cheaper. acados 0.2 has no option for it, so the generated solver C gets one call to
HPIPM's d_cond_qp_arg_set_cond_alg before the solver memory is created (`hpipm_cond_alg`).
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np

from ..config import THRUST_MAX, THRUST_MIN, TS
from ..models.base import Transition
from . import acados_env, stage_io
from .weights import check_weights


@dataclass
class VelocityOcpOptions:
    """Settings of the velocity NMPC; defaults are the thesis's."""

    horizon: int = 20  # H [steps of Ts]: 5, 12, 20 in Table 4.6; 20 for the noisy runs (4.5.3)
    Q: Sequence[float] = (1e4, 1e4, 1e4)  # (u, v, r) tracking weights, Section 4.5
    R: Sequence[float] = (0.5, 0.5)  # (F_left, F_right) effort weights, Section 4.5
    Qf: Sequence[float] | None = None  # terminal weight; None -> Q (eq. 3.5 leaves it to tuning)
    # Stage costs weigh Ts against the terminal cost, as acados does with the usual tf = H Ts (its
    # Lagrange term is integrated over each time step); 1.0 gives eq. (3.5) literally. The thesis ran
    # acados, so this is what its numbers came from; the position NMPC does the same.
    stage_cost_scale: float = TS
    thrust_min: float = THRUST_MIN  # -19.88 N, Table 4.1 (both thrusters, eq. 3.8)
    thrust_max: float = THRUST_MAX  # 33.6 N, Table 4.1
    nlp_solver_type: str = "SQP_RTI"  # one SQP step per update (2.2.5, Appendix A)
    hessian_approx: str = "GAUSS_NEWTON"  # 2.2.5, Appendix A
    qp_solver: str = "FULL_CONDENSING_HPIPM"  # 2.2.5, Appendix A
    nlp_solver_max_iter: int = 1  # Appendix A (only read by "SQP", e.g. the converged reference solve)
    qp_solver_iter_max: int = 50  # acados default; HPIPM IPM iterations per QP
    tol: float = 1e-4  # stopping tolerance of a full "SQP" solve (not used by RTI); cost scale is Q ~ 1e4
    sqp_max_iter: int = 30  # iteration cap of the converged reference solve (benchmark only)
    qp_solver_cond_ric_alg: int = 1  # HPIPM condensing Riccati: 1 square-root (acados default), 0 classical
    hpipm_cond_alg: int = 1  # HPIPM full condensing: 0 "N2-nx3" (acados's fixed choice), 1 "N3-nx2" (cheaper for nx >> nu)
    hpipm_mode: str = "BALANCE"  # acados default; HPIPM IPM tuning (SPEED_ABS, SPEED, BALANCE, ROBUST)
    ext_fun_compile_flags: str = "-O2"  # C flags of the generated model/cost code (acados default)
    use_cython: bool = True  # Cython wrapper: ~1 us per set/get instead of ~9 us (ctypes)
    # recursive OCPs: x0, references and warm start in one C call per update (control/stage_io.py)
    # instead of ~4H + 5 wrapper calls (~0.1 ms at H = 20); False keeps the Python set/get path
    c_stage_io: bool = True

    def __post_init__(self):
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"horizon must be a positive integer number of steps, got {self.horizon!r}")
        self.horizon = int(self.horizon)
        for name, n in (("Q", 3), ("R", 2), ("Qf", 3)):
            if getattr(self, name) is not None:
                setattr(self, name, check_weights(getattr(self, name), n, name))
        if not self.stage_cost_scale > 0:
            raise ValueError(f"stage_cost_scale must be > 0, got {self.stage_cost_scale!r}")
        if self.hpipm_cond_alg not in (0, 1):
            raise ValueError(f"hpipm_cond_alg must be 0 (N2-nx3) or 1 (N3-nx2), got {self.hpipm_cond_alg!r}")
        if self.hpipm_mode not in ("SPEED_ABS", "SPEED", "BALANCE", "ROBUST"):
            raise ValueError(f"hpipm_mode must be SPEED_ABS, SPEED, BALANCE or ROBUST, got {self.hpipm_mode!r}")
        if not self.thrust_min < self.thrust_max:
            raise ValueError(f"thrust bounds must satisfy min < max, got [{self.thrust_min}, {self.thrust_max}] N")

    @property
    def terminal_weight(self) -> tuple[float, ...]:
        return tuple(self.Q if self.Qf is None else self.Qf)

    def solver_key(self) -> dict:
        """The options that change the compiled solver (not use_cython, which only picks a wrapper)."""
        d = asdict(self)
        d["Qf"] = self.terminal_weight
        d.pop("use_cython")
        d.pop("c_stage_io")  # only the recursive builders compile it; their keys carry it themselves
        return d


# ------------------------------------------------------------------------------------------
# code generation with our derivative functions


def _gen_discrete_dynamics(jac_xu, c_fun_jac=None, c_initial_state=None):
    """Replacement for acados_template's discrete-dynamics code generation (same function names).

    c_fun_jac: optional callable (function_name) -> C source of `<name>_dyn_disc_phi_fun_jac`
    (CasADi ABI, see the module docstring) written instead of CasADi's code for that function.
    c_initial_state: optional callable (function_name) -> C source of `<name>_initial_state`, appended
    to that file (the template's Makefile compiles a fixed list of sources) and called by
    `CInitialState` in the preparation.
    """
    import casadi as ca

    def generate(model, opts):
        x, u, p = model.x, model.u, model.p
        phi = model.disc_dyn_expr
        nx, nu = x.shape[0], u.shape[0]
        if jac_xu is None:
            jac_ux_T = ca.jacobian(phi, ca.vertcat(u, x)).T
        else:  # given as d phi / d [x; u]: acados wants (d phi / d [u; x])^T
            jac_ux_T = ca.horzcat(jac_xu[:, nx:], jac_xu[:, :nx]).T
        lam = ca.MX.sym("lam", nx, 1)
        hess = ca.MX(nu + nx, nu + nx)  # Gauss-Newton never evaluates it
        model_dir = os.path.join(opts["code_export_directory"], f"{model.name}_model")
        os.makedirs(model_dir, exist_ok=True)
        cwd = os.getcwd()
        os.chdir(model_dir)
        try:
            co = dict(mex=False, casadi_int="int", casadi_real="double")
            n = model.name
            ca.Function(f"{n}_dyn_disc_phi_fun", [x, u, p], [phi]).generate(f"{n}_dyn_disc_phi_fun", co)
            if c_fun_jac is None:
                ca.Function(f"{n}_dyn_disc_phi_fun_jac", [x, u, p], [phi, jac_ux_T]).generate(
                    f"{n}_dyn_disc_phi_fun_jac", co)
            else:
                with open(f"{n}_dyn_disc_phi_fun_jac.c", "w") as fh:
                    fh.write(c_fun_jac(f"{n}_dyn_disc_phi_fun_jac"))
            if c_initial_state is not None:
                with open(f"{n}_dyn_disc_phi_fun_jac.c", "a") as fh:
                    fh.write(c_initial_state(f"{n}_initial_state"))
            ca.Function(f"{n}_dyn_disc_phi_fun_jac_hess", [x, u, lam, p], [phi, jac_ux_T, hess]).generate(
                f"{n}_dyn_disc_phi_fun_jac_hess", co)
        finally:
            os.chdir(cwd)

    return generate


def _gen_nls_cost(model, cost_name, stage_type, opts):
    """acados_template's NONLINEAR_LS code generation without the (unused under GN) Hessian."""
    import casadi as ca

    x, z, p, u = model.x, model.z, model.p, model.u
    if stage_type == "terminal":
        middle, u, y_expr = "_cost_y_e", ca.MX.sym("u", 0, 0), model.cost_y_expr_e
    elif stage_type == "initial":
        middle, y_expr = "_cost_y_0", model.cost_y_expr_0
    else:
        middle, y_expr = "_cost_y", model.cost_y_expr
    cost_dir = os.path.join(opts["code_export_directory"], f"{model.name}_cost")
    os.makedirs(cost_dir, exist_ok=True)
    ny = y_expr.shape[0]
    ux = ca.vertcat(u, x)
    jac = ca.jacobian(y_expr, ux).T
    y = ca.MX.sym("y", ny, 1)
    cwd = os.getcwd()
    os.chdir(cost_dir)
    try:
        co = dict(mex=False, casadi_int="int", casadi_real="double")
        base = cost_name + middle
        ca.Function(base + "_fun", [x, u, z, p], [y_expr]).generate(base + "_fun", co)
        ca.Function(base + "_fun_jac_ut_xt", [x, u, z, p], [y_expr, jac, ca.jacobian(y_expr, z)]).generate(
            base + "_fun_jac_ut_xt", co)
        nux = ux.shape[0]
        ca.Function(base + "_hess", [x, u, z, y, p], [ca.MX(nux, nux)]).generate(base + "_hess", co)
    finally:
        os.chdir(cwd)


_COND_ALG_MARK = "/* usv_nmpc: HPIPM condensing algorithm */"


def _patch_cond_alg(code_dir: str, model_name: str, cond_alg: int) -> None:
    """Make the generated solver set HPIPM's full-condensing algorithm (not exposed by acados 0.2).

    The call goes between acados's option set-up and the solver creation (the condensing workspace
    size depends on the algorithm). The path to HPIPM's argument struct is typed through acados's
    own headers: SQP and SQP_RTI options both start with `ocp_nlp_opts *`, whose xcond QP options
    hold the full-condensing options, whose first field is HPIPM's d_cond_qp_arg.
    """
    path = os.path.join(code_dir, f"acados_solver_{model_name}.c")
    with open(path) as fh:
        src = fh.read()
    call = f"    {model_name}_acados_create_6_set_opts(capsule);\n"
    if src.count(call) != 1 or '#include "acados_c/ocp_nlp_interface.h"' not in src:
        raise acados_env.AcadosBuildError(f"{path}: unexpected generated solver layout; cannot set the condensing "
                                          f"algorithm (use VelocityOcpOptions(hpipm_cond_alg=0))")
    inc = ('#include "acados_c/ocp_nlp_interface.h"\n' + _COND_ALG_MARK + "\n"
           '#include "acados/ocp_nlp/ocp_nlp_common.h"\n#include "acados/ocp_qp/ocp_qp_xcond_solver.h"\n'
           '#include "acados/ocp_qp/ocp_qp_full_condensing.h"\n#include "hpipm/include/hpipm_d_cond.h"\n')
    patch = (call + "    {  " + _COND_ALG_MARK + "\n"
             "        ocp_nlp_opts *nlp_o = *(ocp_nlp_opts **) capsule->nlp_opts;\n"
             "        ocp_qp_full_condensing_opts *fc = nlp_o->qp_solver_opts->xcond_opts;\n"
             f"        d_cond_qp_arg_set_cond_alg({int(cond_alg)}, fc->hpipm_cond_opts);\n    }}\n")
    src = src.replace('#include "acados_c/ocp_nlp_interface.h"\n', inc, 1).replace(call, patch, 1)
    with open(path, "w") as fh:
        fh.write(src)


def _generate_hook(jac_xu, gauss_newton: bool, c_fun_jac=None, cond_alg: int | None = None, c_initial_state=None,
                   stage_io_dims: dict | None = None):
    """Generation with our derivative code (GN), an optional C dynamics function and condensing algorithm,
    and the batched per-stage I/O (`stage_io`, dims N, nx, nu, ny, ny_x) when asked for."""

    def hook(ocp, json_file):
        at = acados_env.template()
        if stage_io_dims is not None:
            stage_io.enable(ocp)
        import acados.acados_template.acados_ocp_solver as aos

        saved = aos.generate_c_code_discrete_dynamics, aos.generate_c_code_nls_cost, aos.check_casadi_version
        aos.check_casadi_version = lambda: None  # the wheel pins CasADi 3.6.7 itself; its warning is noise
        if gauss_newton:
            aos.generate_c_code_discrete_dynamics = _gen_discrete_dynamics(jac_xu, c_fun_jac, c_initial_state)
            aos.generate_c_code_nls_cost = _gen_nls_cost
        try:
            at.AcadosOcpSolver.generate(ocp, json_file=json_file)
        finally:
            aos.generate_c_code_discrete_dynamics, aos.generate_c_code_nls_cost, aos.check_casadi_version = saved
        if cond_alg and ocp.solver_options.qp_solver == "FULL_CONDENSING_HPIPM":
            _patch_cond_alg(ocp.code_export_directory, ocp.model.name, cond_alg)
        if stage_io_dims is not None:
            stage_io.write_sources(ocp.code_export_directory, ocp.model.name, stage_io_dims)

    return hook


# ------------------------------------------------------------------------------------------
# the solver wrapper used by the controller


def solve_and_read(solver, structure: str, H: int, nx: int) -> tuple[int, np.ndarray, np.ndarray | None]:
    """One solver call; returns (status, plan (H, 2), state trajectory (H+1, nx) or None if condensed)."""
    status = int(solver.solve())
    if structure != "recursive":
        return status, solver.get(0, "u").reshape(H, 2), None
    plan = np.empty((H, 2))
    for i in range(H):
        plan[i] = solver.get(i, "u")
    xg = np.empty((H + 1, nx))
    for i in range(H + 1):
        xg[i] = solver.get(i, "x")
    return status, plan, xg


class SolveAndRead:
    """solve / states / forget_states of a compiled OCP, through the one-call C path (`io`) when
    it has one, else the wrapper's get calls (expects solver, structure, horizon, nx, io,
    _iterate and _x_guess)."""

    def solve(self) -> tuple[int, np.ndarray]:
        """One RTI step (or full SQP); returns (status, plan (H, 2))."""
        if self.io is not None:
            status = int(self.solver.solve())
            self._iterate = True
            return status, self.io.plan()
        status, plan, xg = solve_and_read(self.solver, self.structure, self.horizon, self.nx)
        if xg is not None:
            self._x_guess = xg
        return status, plan

    def states(self) -> np.ndarray | None:
        """Recursive only: the state trajectory of the last solve (H+1, nx); call it before the next prepare."""
        if self.io is not None:
            return self.io.states() if self._iterate else None
        return self._x_guess

    def forget_states(self) -> None:
        self._x_guess = None
        self._iterate = False


@dataclass
class VelocityOcp(SolveAndRead):
    """A compiled velocity OCP and the few calls the closed loop makes on it."""

    structure: str
    horizon: int
    nx: int  # acados state dimension
    n_hist: int  # condensed: length of the history parameter (0 for recursive)
    handle: acados_env.SolverHandle
    options: VelocityOcpOptions
    sqp: bool = False  # a full SQP solve (for the converged reference), not RTI
    _u_guess: np.ndarray | None = field(default=None, repr=False)
    _x_guess: np.ndarray | None = field(default=None, repr=False)
    initial_state: object | None = field(default=None, repr=False)  # compiled x0(nu_hist, tau_hist), if any
    io: stage_io.StageIO | None = field(default=None, repr=False)  # recursive: the one-call C path
    _iterate: bool = field(default=False, repr=False)  # the solver holds a solution to shift (C path)

    @property
    def solver(self):
        return self.handle.solver

    def reset(self) -> None:
        self.solver.reset()
        self._u_guess = None
        self._x_guess = None
        self._iterate = False

    def prepare(self, x0: np.ndarray, ref: np.ndarray, u_guess: np.ndarray | None = None) -> None:
        """x0 (nx,) or history (n_hist,); ref (H+1, 3) = nu_ref[k .. k+H]; u_guess (H, 2) warm start."""
        s = self.solver
        H = self.horizon
        if self.io is not None:
            warm = u_guess is not None
            self.io.prepare(x0, ref, u_guess, shift=warm and self._iterate, x0_guess=warm)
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
        else:
            s.set(0, "p", x0)
            s.set(0, "yref", np.concatenate([ref[1:].ravel(), np.zeros(2 * H)]))
            if u_guess is not None:
                s.set(0, "u", u_guess.ravel())

    def predicted_nu(self) -> np.ndarray | None:
        """Recursive only: the state trajectory of the last solve (H+1, nx); call it before the next prepare."""
        return self.states()


class CInitialState:
    """x0 = initial_state(nu_hist, tau_hist) through a C function compiled into the solver library.

    Used by the loop instead of `Transition.initial_state` when the Transition offers
    extra["c_initial_state"] = {"source": (function_name) -> C source of
    `int f(const double* nu_hist, const double* tau_hist, double* x0)`, "vel_history": n_v,
    "thrust_history": n_t} (e.g. the Seq2Seq encoder pass: ~5 us instead of ~30-70 us of NumPy).
    Histories of other shapes go to the Python fallback.
    """

    def __init__(self, library: str, symbol: str, nx: int, vel_history: int, thrust_history: int, fallback):
        import ctypes

        self._fun = getattr(ctypes.CDLL(library, mode=ctypes.RTLD_GLOBAL), symbol)
        self._fun.argtypes = [ctypes.c_void_p] * 3
        self._fun.restype = ctypes.c_int
        self._nu = np.zeros((vel_history, 3))
        self._tau = np.zeros((max(thrust_history, 1), 2))
        self._x0 = np.zeros(nx)
        self._ptrs = (self._nu.ctypes.data, self._tau.ctypes.data, self._x0.ctypes.data)
        self._shapes = ((vel_history, 3), (thrust_history, 2))
        self.fallback = fallback

    def __call__(self, nu_hist, tau_hist) -> np.ndarray:
        nu, tau = np.asarray(nu_hist, dtype=float), np.asarray(tau_hist, dtype=float)
        if nu.shape != self._shapes[0] or tau.shape != self._shapes[1]:
            return self.fallback(nu_hist, tau_hist)
        self._nu[...] = nu
        self._tau[:len(tau)] = tau
        self._fun(*self._ptrs)
        return self._x0.copy()


def _linear_output(nu_expr, x, u):
    """If nu(x) is linear in x, the constant matrix d nu / d x; else None."""
    import casadi as ca

    J = ca.jacobian(nu_expr, x)
    if ca.depends_on(J, ca.vertcat(x, u)):
        return None
    Jnum = ca.Function("J", [x, u], [J])(np.zeros(x.shape[0]), np.zeros(u.shape[0]))
    off = ca.Function("o", [x, u], [nu_expr - ca.mtimes(J, x)])(np.zeros(x.shape[0]), np.zeros(u.shape[0]))
    if np.any(np.abs(np.asarray(off)) > 0):
        return None  # affine with an offset: keep NONLINEAR_LS
    return np.asarray(Jnum, dtype=float)


def _common_options(ocp, options: VelocityOcpOptions, N: int, sqp: bool):
    so = ocp.solver_options
    so.integrator_type = "DISCRETE"
    so.nlp_solver_type = "SQP" if sqp else options.nlp_solver_type
    so.hessian_approx = options.hessian_approx
    so.qp_solver = options.qp_solver
    so.qp_solver_iter_max = options.qp_solver_iter_max
    so.nlp_solver_max_iter = options.sqp_max_iter if sqp else options.nlp_solver_max_iter
    so.tol = options.tol
    so.print_level = 0
    so.qp_solver_cond_ric_alg = options.qp_solver_cond_ric_alg
    so.hpipm_mode = options.hpipm_mode
    so.ext_fun_compile_flags = options.ext_fun_compile_flags
    so.tf = float(N)  # unit time steps: acados's stage-cost scaling by dt is then a no-op (eq. 3.5)
    ocp.dims.N = N


def build_velocity_ocp(transition: Transition, options: VelocityOcpOptions, model_hash: str,
                       sqp: bool = False) -> VelocityOcp:
    """Compile (or load from the cache) the velocity OCP for this model and these options."""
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
    Vnu = _linear_output(tr.nu, x, u)
    jac = tr.extra.get("jacobian") if isinstance(tr.extra, dict) else None
    c_fun_jac = tr.extra.get("c_fun_jac") if isinstance(tr.extra, dict) else None
    gn = options.hessian_approx == "GAUSS_NEWTON"
    if not gn:
        c_fun_jac = None  # the C fast path covers value + Jacobian only, not the exact Hessian's code
    key = {"model": model_hash, "structure": "recursive", "name": tr.name, "nx": nx, "options": options.solver_key(),
           "sqp": sqp, "custom_jacobian": jac is not None, "cost": "LINEAR_LS" if Vnu is not None else "NONLINEAR_LS",
           "codegen": 2, "stage_io": stage_io.CODEGEN if options.c_stage_io else 0}
    c_init = tr.extra.get("c_initial_state") if isinstance(tr.extra, dict) and c_fun_jac is not None else None
    if c_fun_jac is not None:
        from ..utils.io import sha256_json

        key["c_fun_jac"] = sha256_json({"src": c_fun_jac("f")})[:20]  # a fixed name: the code itself
        if c_init is not None:
            key["c_initial_state"] = sha256_json({"src": c_init["source"]("f0"), "nv": c_init["vel_history"],
                                                  "nt": c_init["thrust_history"]})[:20]

    def make_ocp(model_name):
        at = acados_env.template()
        ocp = at.AcadosOcp()
        m = at.AcadosModel()
        m.name = model_name
        m.x, m.u = x, u
        m.disc_dyn_expr = tr.x_next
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
        ocp.constraints.lbu = np.full(2, options.thrust_min)
        ocp.constraints.ubu = np.full(2, options.thrust_max)
        ocp.constraints.idxbu = np.array([0, 1])
        ocp.constraints.x0 = np.zeros(nx)
        _common_options(ocp, options, H, sqp)
        return ocp

    io_dims = dict(N=H, nx=nx, nu=2, ny=5, ny_x=3) if options.c_stage_io else None
    handle = acados_env.get_solver(key, make_ocp, options.use_cython,
                                   _generate_hook(jac, gn, c_fun_jac, options.hpipm_cond_alg,
                                                  None if c_init is None else c_init["source"], io_dims))
    ocp = VelocityOcp("recursive", H, nx, 0, handle, options, sqp)
    if io_dims is not None:
        ocp.io = stage_io.StageIO(handle.solver, H, nx, 2, 3)
    if c_init is not None:
        name = handle.meta["model_name"]
        ocp.initial_state = CInitialState(str(handle.directory / f"libacados_ocp_solver_{name}.so"),
                                          f"{name}_initial_state", nx, int(c_init["vel_history"]),
                                          int(c_init["thrust_history"]), tr.initial_state)
    return ocp


def _build_condensed(tr: Transition, options: VelocityOcpOptions, model_hash: str, sqp: bool) -> VelocityOcp:
    import casadi as ca

    H = options.horizon
    if tr.horizon is not None and tr.horizon != H:
        raise ValueError(f"{tr.name} was trained for H = {tr.horizon}; the OCP asks for H = {H}")
    if tr.nu_horizon is None or tr.nu_horizon.shape[0] != 3 * H or tr.u.shape[0] != 2 * H:
        raise ValueError(f"{tr.name}: condensed Transition needs u in R^{2 * H} and nu_horizon in R^{3 * H}")
    n_hist = tr.x.shape[0]
    key = {"model": model_hash, "structure": "condensed", "name": tr.name, "n_hist": n_hist,
           "options": options.solver_key(), "sqp": sqp, "codegen": 2}

    def make_ocp(model_name):
        at = acados_env.template()
        ocp = at.AcadosOcp()
        m = at.AcadosModel()
        m.name = model_name
        hist = ca.MX.sym("hist", n_hist)
        plan = ca.MX.sym("plan", 2 * H)
        f = ca.Function(f"{model_name}_horizon", [tr.x, tr.u], [tr.nu_horizon])
        dummy = ca.MX.sym("x", 1)
        m.x, m.u, m.p = dummy, plan, hist
        m.disc_dyn_expr = dummy  # the histories are constant over the one stage
        m.cost_y_expr = ca.vertcat(f(hist, plan), plan)
        ocp.model = m
        q = options.stage_cost_scale * np.tile(np.asarray(options.Q, float), H)
        q[-3:] = options.terminal_weight  # nu_{k+H} is the terminal output of eq. (3.5)
        ocp.cost.cost_type = "NONLINEAR_LS"
        ocp.cost.W = np.diag(np.concatenate([q, options.stage_cost_scale * np.tile(np.asarray(options.R, float), H)]))
        ocp.cost.yref = np.zeros(5 * H)
        ocp.cost.cost_type_e = "LINEAR_LS"  # nothing left at the terminal node: a zero-weight dummy
        ocp.cost.Vx_e = np.ones((1, 1))
        ocp.cost.W_e = np.zeros((1, 1))
        ocp.cost.yref_e = np.zeros(1)
        ocp.constraints.lbu = np.full(2 * H, options.thrust_min)
        ocp.constraints.ubu = np.full(2 * H, options.thrust_max)
        ocp.constraints.idxbu = np.arange(2 * H)
        ocp.constraints.x0 = np.zeros(1)
        ocp.parameter_values = np.zeros(n_hist)
        _common_options(ocp, options, 1, sqp)
        return ocp

    handle = acados_env.get_solver(key, make_ocp, options.use_cython,
                                   _generate_hook(None, options.hessian_approx == "GAUSS_NEWTON",
                                                  cond_alg=options.hpipm_cond_alg))
    return VelocityOcp("condensed", H, 1, n_hist, handle, options, sqp)
