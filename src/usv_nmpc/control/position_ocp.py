"""Position-tracking OCPs (thesis 3.4, Appendix A) built generically from a model's `Transition`.

The pose is added around whatever velocity model the Transition holds, without asking which model
it is (only `Transition.structure` is read):

- "recursive" (Fossen x = nu, Seq2Seq x = [nu, h, c]): the OCP state is x_pos = [eta; x] and
  x_pos+ = [eta+; x_next(x, tau)], with eta+ the midpoint update (3.23-3.24) from
  nu_k = nu(x) and nu_{k+1} = nu(x_next). H stages, stage output h = (x, y, cos psi, sin psi,
  u, v, r, F1, F2) (3.22) with W = diag(Q, R), terminal output h_x (3.21) with W_e = Q_f (3.25).
  The heading inside eta is carried as (cos psi, sin psi) (the midpoint update then rotates it,
  `midpoint_pose_cs`; the same update): h_x is then linear in the state and, when nu(x) is
  linear (Fossen, Seq2Seq), the cost is LINEAR_LS, whose Gauss-Newton Hessian acados forms once
  instead of at every stage and update (about 0.4 ms less per Seq2Seq update at H = 20).
  A custom model Jacobian (Transition.extra["jacobian"], d x_next / d [x; u]) is composed with
  the pose kinematics by the chain rule, so e.g. the analytic LSTM Jacobian is kept. When the
  Transition offers its C step (extra["c_fun_jac"]) and nu(x) = V x is linear, the whole stage
  (model step, pose update, chained Jacobian) is one C function (`pose_step_c_source`), and a C
  x0 map (extra["c_initial_state"]) is compiled in too; otherwise the MX path above is used.
  HPIPM's condensing algorithm follows `hpipm_cond_alg` (control/ocp.py; N3-nx2 by default).
- "condensed" (MS-MLP): one stage whose u is the whole thrust plan in R^{2H}; the pose is rolled
  out over nu_horizon(x, plan) with (3.24) and the stage output stacks y[k .. k+H-1] (3.29) and
  the terminal output h_x(eta_{k+H}, nu_{k+H}) (3.31), weighted by blkdiag(I_H (x) diag(Q, R), Q_f)
  (3.30-3.31). As in the velocity OCP, the state [eta; histories] enters as the parameter p (it
  is fixed by the measurement at the only node, so this is the same problem) and acados
  differentiates only with respect to the plan; the acados state is a 1-D dummy.

The weights are not compiled in: `PositionOcp.set_weights` sets W / W_e at run time, so one build
serves every map (star, S, a user's). acados options are the velocity NMPC's (Appendix A), and
builds go through the shared cache of `acados_env` keyed by (model artifact hash, options).
"""
from __future__ import annotations

import gc
import inspect
import time
from dataclasses import asdict, dataclass, field, fields
from typing import Sequence

import numpy as np

from ..config import THRUST_MAX, THRUST_MIN, TS
from ..models.base import Transition
from . import acados_env, stage_io
from .missions import STAR_Q, STAR_R
from .weights import check_weights
from .loop import RtiController
from .ocp import CInitialState, SolveAndRead, VelocityOcpOptions, _common_options, _generate_hook, _linear_output

NY_X = 7  # h_x: x, y, cos psi, sin psi, u, v, r (eq. 3.21)
NY = 9  # h: h_x plus F1, F2 (eq. 3.22)
NP = 4  # recursive OCP pose state: x, y, cos psi, sin psi


@dataclass
class PositionOcpOptions:
    """Settings of the position NMPC; defaults are the thesis's."""

    horizon: int = 20  # H: 20 in every position experiment (4.6)
    ts: float = TS  # 0.1 s, Delta t of the pose update (3.23-3.24)
    Q: Sequence[float] = STAR_Q  # (x, y, cos psi, sin psi, u, v, r) stage weights, star map (4.6.1)
    R: Sequence[float] = STAR_R  # (F1, F2) effort weights, star map (4.6.1)
    Qf: Sequence[float] | None = None  # terminal weight on h_x (3.25); None -> Q (4.6 leaves it to tuning)
    # acados multiplies each stage cost by its time step and the terminal cost by 1; with the
    # horizon's real duration (tf = H Ts, acados's usual set-up) the stages weigh Ts = 0.1 against
    # the terminal's 1. Eq. (3.25) is written without it; we keep that scaling explicitly (the solver
    # itself runs with unit steps), since without it the terminal pull is 10x weaker and the S-map
    # tracking much worse (mean distance 0.86 m vs 0.34 m, Fossen). 1.0 gives eq. (3.25) literally.
    stage_cost_scale: float = TS
    thrust_min: float = THRUST_MIN  # -19.88 N, Table 4.1 (3.28)
    thrust_max: float = THRUST_MAX  # 33.6 N, Table 4.1
    nlp_solver_type: str = "SQP_RTI"  # one SQP step per update (2.2.5, Appendix A)
    hessian_approx: str = "GAUSS_NEWTON"  # Appendix A
    qp_solver: str = "FULL_CONDENSING_HPIPM"  # Appendix A
    nlp_solver_max_iter: int = 1  # Appendix A
    qp_solver_iter_max: int = 50  # acados default; HPIPM iterations per QP
    tol: float = 1e-6  # only read by a full "SQP" solve
    use_cython: bool = True  # Cython wrapper (faster set/get than ctypes)
    # Any other field of control.ocp.VelocityOcpOptions (e.g. qp_solver_cond_ric_alg,
    # ext_fun_compile_flags); unset ones follow the velocity NMPC's defaults.
    acados_extra: dict = field(default_factory=dict)

    def __post_init__(self):
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"horizon must be a positive integer number of steps, got {self.horizon!r}")
        self.horizon = int(self.horizon)
        if not self.stage_cost_scale > 0:
            raise ValueError(f"stage_cost_scale must be > 0, got {self.stage_cost_scale!r}")
        if not self.ts > 0:
            raise ValueError(f"ts must be a positive sample time in s, got {self.ts!r}")
        for name, n in (("Q", NY_X), ("R", 2), ("Qf", NY_X)):
            v = getattr(self, name)
            if v is None:
                continue
            setattr(self, name, check_weights(v, n, name))
        if not self.thrust_min < self.thrust_max:
            raise ValueError(f"thrust bounds must satisfy min < max, got [{self.thrust_min}, {self.thrust_max}] N")

    @property
    def terminal_weight(self) -> tuple[float, ...]:
        return tuple(self.Q if self.Qf is None else self.Qf)

    def acados_options(self) -> VelocityOcpOptions:
        """The velocity NMPC's options with our shared fields: the same acados set-up (Appendix A),
        and any solver field the velocity OCP adds later is applied here too, at its default."""
        names = {f.name for f in fields(VelocityOcpOptions)} - {"Q", "R", "Qf"}
        unknown = sorted(set(self.acados_extra) - names)
        if unknown:
            raise ValueError(f"acados_extra: unknown velocity-OCP option(s) {unknown}; known: {sorted(names)}")
        kw = {k: v for k, v in asdict(self).items() if k in names}
        return VelocityOcpOptions(**{**kw, **self.acados_extra})

    def solver_key(self) -> dict:
        """What changes the compiled code: everything but the run-time weights and the wrapper."""
        d = asdict(self)
        for k in ("Q", "R", "Qf", "stage_cost_scale", "use_cython", "acados_extra"):
            d.pop(k)
        acados = self.acados_options().solver_key()
        for k in ("Q", "R", "Qf"):
            acados.pop(k, None)
        return {**acados, **d}


def stage_weights(structure: str, H: int, Q, R, Qf, scale: float) -> list[np.ndarray]:
    """The W of each acados node: recursive [W]*H + [W_e]; condensed [blkdiag(I_H (x) W, Q_f)]."""
    W = scale * np.diag(np.concatenate([Q, R]))
    if structure == "recursive":
        return [W] * H + [np.diag(np.asarray(Qf, dtype=float))]
    return [np.diag(np.concatenate([scale * np.tile(np.concatenate([Q, R]), H), np.asarray(Qf, dtype=float)]))]


# ------------------------------------------------------------------------------------------
# pose kinematics (3.23-3.24)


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


def _hx(eta, nu):
    import casadi as ca

    return ca.vertcat(eta[0], eta[1], ca.cos(eta[2]), ca.sin(eta[2]), nu)


def pose_step_c_source(fun_name: str, model_c_fun_jac, V, ts: float) -> str:
    """The recursive position step x_pos+ = [pose+; x_next] and its Jacobian as ONE C function
    (CasADi ABI, dense: (x_pos, tau, p) -> (x_pos+, (d x_pos+ / d [tau; x_pos])^T), the layout of
    acados's discrete dynamics `phi_fun_jac_ut_xt`), built around a Transition's C model step.

    model_c_fun_jac: Transition.extra["c_fun_jac"], (name) -> C source of the model step
    (x, tau, p) -> (x_next, (d x_next / d [tau; x])^T), dense; it is called with its own workspace.
    V (3, nx): the linear output nu(x) = V x (control.ocp._linear_output), read as its nonzeros.
    The pose update is `midpoint_pose_cs` (3.23-3.24) written out with its partial derivatives,
    composed by the chain rule: d pose+ / d x = D0 V + D1 V dx_next/dx, d pose+ / d tau = D1 V dx_next/dtau.
    """
    from ..models.lstm_jacobian import casadi_abi_source

    V = np.asarray(V, dtype=float)
    if V.ndim != 2 or V.shape[0] != 3:
        raise ValueError(f"V must be the (3, nx) matrix of nu(x) = V x, got shape {V.shape}")
    nx = V.shape[1]
    ld_in, ld = nx + 2, nx + 2 + NP  # column lengths of the model's and our transposed Jacobians
    inner = f"{fun_name}_model"
    nz = [[(int(j), repr(float(V[r, j]))) for j in np.flatnonzero(V[r])] for r in range(3)]

    def lin(r, vec, off=""):  # sum_j V[r, j] vec[j (+ off)]
        return " + ".join(f"{v} * {vec}[{j}{off}]" for j, v in nz[r]) or "0.0"

    T = repr(float(ts))
    # Models whose C takes a Jacobian layout write their columns straight into ours (no copy of the
    # (nx + 2) x nx block per stage, the step is memory-bound); others go through a workspace.
    direct = "jac_layout" in inspect.signature(model_c_fun_jac).parameters
    src_ld = ld if direct else ld_in  # column stride of the model's Jacobian
    dn1 = "\n".join(f"  for (int k = 0; k < {src_ld}; ++k) dn1[{r}][k] = "
                    + (" + ".join(f"{v} * Jsrc[{j * src_ld} + k]" for j, v in nz[r]) or "0.0") + ";"
                    for r in range(3))
    vx = "\n".join(f"      col[{2 + NP + j}] += h[{r}] * {v};" for r in range(3) for j, v in nz[r])
    if direct:
        call = f"""  double* x1 = w; double* Jb = res[1] ? res[1] : w + {nx};  /* our Jacobian (or scratch) */
  double* Jm = Jb + {NP * ld}; const double* Jsrc = Jm;  /* the model's columns, in place */
  ia[0] = x; ia[1] = U; ia[2] = arg[2]; ir[0] = x1; ir[1] = Jm;
  if ({inner}(ia, ir, iw, w + {nx + ld * (NP + nx)}, 0)) return 1;"""
        pose_cols = f"""      for (int k = 0; k < {ld}; ++k) col[k] = h[0] * dn1[0][k] + h[1] * dn1[1][k] + h[2] * dn1[2][k];
      for (int l = 0; l < {NP}; ++l) col[2 + l] = De[i][l];"""
        model_cols = ""  # already in place, with zero pose rows
        scratch = f"sw + {nx + ld * (NP + nx)}"
    else:
        call = f"""  double* x1 = w; double* Ji = w + {nx};  /* model step; column j of Ji = d x1_j / d [tau; x] */
  const double* Jsrc = Ji;
  ia[0] = x; ia[1] = U; ia[2] = arg[2]; ir[0] = x1; ir[1] = Ji;
  if ({inner}(ia, ir, iw, Ji + {ld_in * nx}, 0)) return 1;"""
        pose_cols = f"""      col[0] = h[0] * dn1[0][0] + h[1] * dn1[1][0] + h[2] * dn1[2][0];
      col[1] = h[0] * dn1[0][1] + h[1] * dn1[1][1] + h[2] * dn1[2][1];
      for (int l = 0; l < {NP}; ++l) col[2 + l] = De[i][l];
      for (int j = 0; j < {nx}; ++j) col[{2 + NP} + j] = h[0] * dn1[0][2 + j] + h[1] * dn1[1][2 + j] + h[2] * dn1[2][2 + j];"""
        model_cols = f"""    for (int j = 0; j < {nx}; ++j) {{
      double* col = J + ({NP} + j) * {ld}; const double* ji = Ji + j * {ld_in};
      col[0] = ji[0]; col[1] = ji[1];
      for (int l = 0; l < {NP}; ++l) col[2 + l] = 0.0;
      memcpy(col + {2 + NP}, ji + 2, {nx} * sizeof(double));
    }}
"""
        scratch = f"sw + {nx + ld_in * nx}"
    body = f"""  const double* X = arg[0]; const double* U = arg[1]; const double* x = X + {NP};
  int sa = 0, sr = 0, si = 0, sw = 0;
  {inner}_work(&sa, &sr, &si, &sw);
  const double* ia[sa > 3 ? sa : 3]; double* ir[sr > 2 ? sr : 2];
{call}
  /* nu_k = V x, nu_k+1 = V x1 and d nu_k+1 / d [tau; x] */
  const double n0[3] = {{{lin(0, "x")}, {lin(1, "x")}, {lin(2, "x")}}};
  const double n1[3] = {{{lin(0, "x1")}, {lin(1, "x1")}, {lin(2, "x1")}}};
  double dn1[3][{src_ld}];
{dn1}
  /* midpoint pose update (3.23-3.24) on (x, y, cos psi, sin psi) and its partials */
  const double ua = 0.5 * (n0[0] + n1[0]), va = 0.5 * (n0[1] + n1[1]), ra = 0.5 * (n0[2] + n1[2]);
  const double a = 0.5 * {T} * ra, ca = cos(a), sa_ = sin(a), c2 = cos(2.0 * a), s2 = sin(2.0 * a);
  const double c = X[2], s = X[3], cm = c * ca - s * sa_, sm = s * ca + c * sa_;
  const double q[4] = {{X[0] + {T} * (cm * ua - sm * va), X[1] + {T} * (sm * ua + cm * va), c * c2 - s * s2, s * c2 + c * s2}};
  /* Pa: d pose+ / d (u, v, r)_avg; the averages weigh nu_k and nu_k+1 by 1/2 each */
  const double hts2 = 0.5 * {T} * {T};
  const double Pa[4][3] = {{{{{T} * cm, -{T} * sm, -hts2 * (sm * ua + cm * va)}},
                           {{{T} * sm, {T} * cm, hts2 * (cm * ua - sm * va)}},
                           {{0.0, 0.0, -{T} * q[3]}}, {{0.0, 0.0, {T} * q[2]}}}};
  const double De[4][4] = {{{{1.0, 0.0, {T} * (ca * ua - sa_ * va), -{T} * (sa_ * ua + ca * va)}},
                           {{0.0, 1.0, {T} * (sa_ * ua + ca * va), {T} * (ca * ua - sa_ * va)}},
                           {{0.0, 0.0, c2, -s2}}, {{0.0, 0.0, s2, c2}}}};
  if (res[0]) {{
    double* xn = res[0];
    for (int i = 0; i < {NP}; ++i) xn[i] = q[i];
    memcpy(xn + {NP}, x1, {nx} * sizeof(double));
  }}
  if (res[1]) {{
    double* J = res[1];  /* column i (length {ld}) = d x_pos+_i / d [tau; pose; x] */
    for (int i = 0; i < {NP}; ++i) {{
      double* col = J + i * {ld};
      const double h[3] = {{0.5 * Pa[i][0], 0.5 * Pa[i][1], 0.5 * Pa[i][2]}};
{pose_cols}
{vx}
    }}
{model_cols}  }}
  return 0;"""
    work = (f"  int sa = 0, sr = 0, si = 0, sw = 0;\n  {inner}_work(&sa, &sr, &si, &sw);\n",
            ("3", "2", "si", scratch))
    wrapper = casadi_abi_source(fun_name, body, [(NP + nx, 1), (2, 1), (0, 0)], [(NP + nx, 1), (ld, NP + nx)],
                                work=work)
    if direct:
        return model_c_fun_jac(inner, jac_layout=(ld, 2 + NP)) + "\n" + wrapper
    return model_c_fun_jac(inner) + "\n" + wrapper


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
    # (function_name) -> C source of the whole step + Jacobian (`pose_step_c_source`), when the
    # Transition offers its C step (extra["c_fun_jac"]) and nu(x) is linear; else None (MX path)
    c_fun_jac: object | None = None


def pose_model(tr: Transition, horizon: int, ts: float = TS) -> PoseModel:
    """Augment a Transition with the midpoint pose propagation; see the module docstring."""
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
        jac = tr.extra.get("jacobian") if isinstance(tr.extra, dict) else None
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
        Vnu = _linear_output(tr.nu, tr.x, tr.u)  # nu(x) linear (Fossen, Seq2Seq): LINEAR_LS outputs
        lin = None
        if Vnu is not None:
            Vx = np.zeros((NY, NP + nx))
            Vx[:NP, :NP] = np.eye(NP)
            Vx[NP:NY_X, NP:] = Vnu
            Vu = np.zeros((NY, 2))
            Vu[NY_X:] = np.eye(2)
            lin = (Vx, Vu, Vx[:NY_X].copy())
        model_c = tr.extra.get("c_fun_jac") if isinstance(tr.extra, dict) else None
        c_step = None
        if model_c is not None and Vnu is not None:
            def c_step(name, _model_c=model_c, _V=Vnu.copy(), _ts=float(ts)):
                return pose_step_c_source(name, _model_c, _V, _ts)
        return PoseModel("recursive", X, U, None, x_next, ca.vertcat(hx, U), hx, jac_xu, nx, rollout, lin, c_step)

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
        ys = [ca.vertcat(_hx(etas[i], nus[i]), plan[2 * i:2 * i + 2]) for i in range(H)]
        y = ca.vertcat(*ys, _hx(etas[H], nus[H]))
        dummy = ca.MX.sym("x", 1)
        rows = [ca.vertcat(etas[i], nus[i]).T for i in range(H + 1)]
        rollout = ca.Function("pos_rollout", [P, plan], [ca.vertcat(*rows)])
        return PoseModel("condensed", dummy, plan, P, dummy, y, None, None, nx, rollout)
    raise ValueError(f"unknown Transition.structure {tr.structure!r}; expected 'recursive' or 'condensed'")


# ------------------------------------------------------------------------------------------
# the compiled OCP and the calls the closed loop makes on it


@dataclass
class PositionOcp(SolveAndRead):
    """A compiled position OCP; same call pattern as control.ocp.VelocityOcp (reset/prepare/solve)."""

    structure: str
    horizon: int
    nx: int  # acados state dimension
    n_p: int  # condensed: length of [eta; histories] (0 for recursive)
    handle: acados_env.SolverHandle
    options: PositionOcpOptions
    pose: PoseModel
    c_initial_state: object | None = None  # compiled model x0 (ocp.CInitialState), if the Transition offers one
    io: stage_io.StageIO | None = None  # recursive: the one-call C path for x0, references, warm start
    _weights: tuple | None = field(default=None, repr=False)
    _x_guess: np.ndarray | None = field(default=None, repr=False)
    _x0: np.ndarray | None = field(default=None, repr=False)
    _iterate: bool = field(default=False, repr=False)  # the solver holds a solution to shift (C path)

    @property
    def solver(self):
        return self.handle.solver

    def reset(self) -> None:
        self.solver.reset()  # zeroes the iterate; the weights stay set
        self._x_guess = None
        self._iterate = False

    def set_weights(self, Q, R, Qf=None) -> None:
        """Stage W = diag(Q, R), terminal Q_f (recursive) or the stacked (3.30-3.31) (condensed)."""
        Q = check_weights(Q, NY_X, "Q")
        R = check_weights(R, 2, "R")
        Qf = Q if Qf is None else check_weights(Qf, NY_X, "Qf")
        if self._weights == (Q, R, Qf):
            return
        H, s = self.horizon, self.solver
        for i, w in enumerate(stage_weights(self.structure, H, Q, R, Qf, self.options.stage_cost_scale)):
            s.cost_set(i, "W", w)
        self._weights = (Q, R, Qf)

    def initial_state(self, eta, tr: Transition, nu_hist, tau_hist) -> np.ndarray:
        """x_pos[0] = [eta; initial_state(histories)] (recursive) or p = [eta; histories] (condensed)."""
        inner = np.asarray(tr.initial_state(nu_hist, tau_hist), dtype=float).ravel()
        return np.concatenate([self.pose_state(eta), inner])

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
        """x0 from `initial_state`; ref (H+1, 7) = y_x^ref[k .. k+H]; u_guess (H, 2) warm start."""
        s, H = self.solver, self.horizon
        self._x0 = x0
        if self.io is not None:
            if self._iterate:
                self.io.prepare(x0, ref, u_guess, shift=True, x0_guess=True)
            else:
                self.io.prepare(x0, ref, u_guess, x_traj=self._rollout_guess(x0, u_guess))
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
            s.set(0, "p", x0)
            yref = np.zeros(NY * H + NY_X)
            for i in range(H):
                yref[NY * i:NY * i + NY_X] = ref[i]
            yref[NY * H:] = ref[H]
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
    H = options.horizon
    pm = pose_model(transition, H, options.ts)
    acados_opts = options.acados_options()
    gn = options.hessian_approx == "GAUSS_NEWTON"
    # the C fast paths replace generated derivative code, so they need our Gauss-Newton generation
    c_fun_jac = pm.c_fun_jac if gn else None
    extra = transition.extra if isinstance(transition.extra, dict) else {}
    c_init = extra.get("c_initial_state") if gn and pm.structure == "recursive" else None
    io_dims = (dict(N=H, nx=int(pm.x.shape[0]), nu=2, ny=NY, ny_x=NY_X)
               if acados_opts.c_stage_io and pm.structure == "recursive" else None)
    key = {"model": model_hash, "ocp": "position", "structure": pm.structure, "name": transition.name,
           "n_inner": pm.n_inner, "options": options.solver_key(), "custom_jacobian": pm.jac_xu is not None,
           "codegen": 3,  # 3: HPIPM condensing algorithm applied (hpipm_cond_alg), C step / x0
           "stage_io": stage_io.CODEGEN if io_dims is not None else 0}
    if c_fun_jac is not None or c_init is not None:
        from ..utils.io import sha256_json

        if c_fun_jac is not None:
            key["c_fun_jac"] = sha256_json({"src": c_fun_jac("f")})[:20]  # a fixed name: the code itself
        if c_init is not None:
            key["c_initial_state"] = sha256_json({"src": c_init["source"]("f0"), "nv": c_init["vel_history"],
                                                  "nt": c_init["thrust_history"]})[:20]
    Q, R = np.asarray(options.Q), np.asarray(options.R)
    Qf = np.asarray(options.terminal_weight)

    def make_ocp(model_name):
        at = acados_env.template()
        ocp = at.AcadosOcp()
        m = at.AcadosModel()
        m.name = model_name
        m.x, m.u = pm.x, pm.u
        m.disc_dyn_expr = pm.x_next
        ocp.cost.cost_type = "NONLINEAR_LS"
        if pm.structure == "condensed":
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
        ocp.constraints.lbu = np.full(nu, options.thrust_min)
        ocp.constraints.ubu = np.full(nu, options.thrust_max)
        ocp.constraints.idxbu = np.arange(nu)
        _common_options(ocp, acados_opts, H if pm.structure == "recursive" else 1, False)
        return ocp

    handle = acados_env.get_solver(key, make_ocp, options.use_cython,
                                   _generate_hook(pm.jac_xu, gn, c_fun_jac, acados_opts.hpipm_cond_alg,
                                                  None if c_init is None else c_init["source"], io_dims))
    ocp = PositionOcp(pm.structure, H, int(pm.x.shape[0]), 0 if pm.p is None else int(pm.p.shape[0]),
                      handle, options, pm)
    if io_dims is not None:
        ocp.io = stage_io.StageIO(handle.solver, H, io_dims["nx"], 2, NY_X)
    if c_init is not None:
        name = handle.meta["model_name"]
        ocp.c_initial_state = CInitialState(str(handle.directory / f"libacados_ocp_solver_{name}.so"),
                                            f"{name}_initial_state", pm.n_inner, int(c_init["vel_history"]),
                                            int(c_init["thrust_history"]), transition.initial_state)
    ocp.set_weights(options.Q, options.R, options.Qf)
    return ocp


# ------------------------------------------------------------------------------------------
# the controller: the velocity NMPC's RTI loop (control/loop.py) around the position OCP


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
        inner = self.ocp.c_initial_state or self.transition.initial_state  # the compiled x0 map, if any
        self._init_state = lambda nu_hist, tau_hist: np.concatenate(
            [self.ocp.pose_state(self._pose), np.asarray(inner(nu_hist, tau_hist), dtype=float).ravel()])

    def _build_ocp(self, sqp: bool) -> PositionOcp:
        if sqp:
            raise ValueError("the position NMPC runs SQP_RTI only")
        return build_position_ocp(self.transition, self.options, self.model.artifact_hash())

    def set_weights(self, Q, R, Qf=None) -> None:
        self.ocp.set_weights(Q, R, Qf)

    def reset(self) -> None:
        super().reset()
        self.cpu_s: list[float] = []  # CPU time of each update [s]: on a shared machine wall time includes waiting

    def cpu_summary_ms(self, skip: int = 1) -> dict:
        c = np.asarray(self.cpu_s[skip:] or self.cpu_s) * 1e3
        return {"cpu_mean": float(c.mean()), "cpu_max": float(c.max())} if c.size else {}

    def __call__(self, nu_measured, eta_measured, ref_window) -> np.ndarray:
        eta = np.asarray(eta_measured, dtype=float).reshape(3)
        nu = np.asarray(nu_measured, dtype=float).reshape(3)
        if not np.all(np.isfinite(eta)):
            nu = np.full(3, np.nan)  # no usable pose: RtiController's bad-measurement path keeps the plan
        else:
            self._pose = eta
        c0 = time.thread_time()
        tau = super().__call__(nu, ref_window)
        self.cpu_s.append(time.thread_time() - c0)
        return tau

    def predicted(self) -> np.ndarray | None:
        """(H+1, 6) predicted (x, y, psi, u, v, r) of the current plan from the last x0 (for figures)."""
        if self._plan is None or self.ocp._x0 is None:
            return None
        return self.ocp.predicted(self.ocp._x0, self._plan)


# ------------------------------------------------------------------------------------------
# running a mission to its end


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

    def to_csv(self) -> str:
        cols = ["t", "x", "y", "psi", "x_true", "y_true", "psi_true", "u", "v", "r", "u_true", "v_true", "r_true",
                "F_left", "F_right", "x_ref", "y_ref", "cos_psi_ref", "sin_psi_ref", "u_ref", "v_ref", "r_ref",
                "target", "prep_ms", "solve_ms", "status"]
        rows = np.column_stack([self.t, self.eta, self.true_eta, self.nu, self.true_nu, self.tau, self.ref,
                                self.target, self.prep_s * 1e3, self.solve_s * 1e3, self.qp_status])
        return ",".join(cols) + "\n" + "\n".join(",".join(f"{v:.9g}" for v in r) for r in rows) + "\n"


def _truth(true, measured) -> np.ndarray:
    """The plant's ground truth, or the measurement where it has none (a real boat reports NaN)."""
    true = np.asarray(true, dtype=float)
    return true if np.all(np.isfinite(true)) else np.asarray(measured, dtype=float)


def run_mission(plant, controller: PositionController, mission, *, record_predictions: bool = True,
                progress: bool = False) -> MissionRun:
    """Fly `mission` (missions.WaypointMission / PathMission) with `controller` on `plant` until it is
    completed, or stopped as "timeout" (past limits.time_limit_s), "stuck" (the progress measure --
    distance to the active waypoint / arc length reached -- improved by less than
    limits.stuck_progress_m for limits.stuck_time_s) or "diverged" (a non-finite state or farther
    than limits.diverge_margin_m outside the map's bounding box)."""
    ts = float(getattr(plant, "ts", TS))
    H = controller.horizon
    lim = mission.limits
    controller.reset()
    controller.set_weights(mission.Q, mission.R, mission.Qf)
    tracker = mission.tracker(ts, H)
    lo, hi = mission.bounds()
    lo, hi = lo - lim.diverge_margin_m, hi + lim.diverge_margin_m
    obs = plant.reset()
    t_start = float(obs.t)  # a remote boat's clock does not start at 0
    rows: dict[str, list] = {k: [] for k in ("t", "eta", "true_eta", "nu", "true_nu", "tau", "ref", "target", "pred")}
    stale_s = 0.0
    status, completion, message = None, None, ""
    best, best_t = -np.inf, 0.0
    n_max = int(np.ceil(lim.time_limit_s / ts)) + 1
    bar = None
    if progress:
        import sys

        from tqdm import tqdm

        if sys.stderr.isatty():
            bar = tqdm(total=n_max, desc=f"{mission.name} / {controller.model.name}", unit="step", leave=False)
    k0 = len(controller.timing.prep)
    gc_was_enabled = gc.isenabled()
    gc.disable()  # real-time loop, as control.loop.run_closed_loop: no collector pauses inside timed updates
    try:
        while True:
            t, eta = float(obs.t) - t_start, np.asarray(obs.eta, dtype=float)
            if obs.info.get("stale"):  # never act on stale state: zero thrust until fresh data returns
                stale_s += ts
                if stale_s > lim.stuck_time_s:
                    status, message = "timeout", f"no fresh odometry for {stale_s:.1f} s ({obs.info.get('stale_reason')})"
                    break
                obs = plant.step(np.zeros(2))
                continue
            state = np.concatenate([eta, np.asarray(obs.nu, dtype=float), _truth(obs.true_eta, eta)])
            if not np.all(np.isfinite(state)) or np.any(eta[:2] < lo) or np.any(eta[:2] > hi):
                status, message = "diverged", f"state {np.round(eta, 2).tolist()} non-finite or outside the map"
                break
            tracker.update(t, eta)
            if tracker.done:
                status, completion = "completed", t
                break
            if t >= lim.time_limit_s - 1e-9:
                status, message = "timeout", f"not completed within {lim.time_limit_s:g} s"
                break
            prog = tracker.progress(eta)
            if prog > best + lim.stuck_progress_m:
                best, best_t = prog, t
            elif t - best_t > lim.stuck_time_s:
                status, message = "stuck", f"no progress for {lim.stuck_time_s:g} s"
                break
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
            if record_predictions:  # outside the timed update
                p = controller.predicted()
                rows["pred"].append(np.full((H + 1, 2), np.nan) if p is None else p[:, :2])
            obs = plant.step(tau)
            if bar is not None:
                bar.update(1)
    finally:
        if gc_was_enabled:
            gc.enable()
    if bar is not None:
        bar.close()
    # the final sample (where the mission ended) is kept for the trajectory, without a new input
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
    if record_predictions and rows["pred"]:
        pred = np.asarray(rows["pred"] + [np.full((H + 1, 2), np.nan)])
    return MissionRun(mission=mission.name, model=controller.model.name, status=status, completion_s=completion,
                      t=np.asarray(rows["t"]), eta=np.asarray(rows["eta"]), true_eta=np.asarray(rows["true_eta"]),
                      nu=np.asarray(rows["nu"]), true_nu=np.asarray(rows["true_nu"]), tau=np.asarray(rows["tau"]),
                      ref=np.asarray(rows["ref"]), target=np.asarray(rows["target"]), prep_s=prep, solve_s=solve,
                      qp_status=qp, failures=dict(controller.failures) | ({"stale_s": stale_s} if stale_s else {}),
                      timing_ms=timing, predictions=pred,
                      message=message)
