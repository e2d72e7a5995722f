"""C of a condensed predictor from its standard layers (models/layers.py `MultiStepNet`): the whole
horizon's prediction and its Jacobian once per update, and the one-stage OCP's cost around it.

The condensed OCP (the MS-MLP: one network pass predicts nu_{k+1} .. nu_{k+H} from the histories
and the thrust plan) has one stage whose input is the plan. Its Gauss-Newton cost is
0.5 sum_i w_i (y_i(plan) - yref_i)^2 over the stacked outputs y; acados's NONLINEAR_LS module
would form J^T W J with a dense (5H x 5H) W and factor W every update. W is diagonal here, so the
cost is acados's EXTERNAL cost with our C giving the value, the gradient J^T w (y - yref) and the
Gauss-Newton Hessian J^T diag(w) J (acados_template's `cost_expr_ext_cost_custom_hess` form).
yref and w reach it in the stage's parameters p = [histories; yref; w; weight slot].

The network: forward pass, then its Jacobian with respect to the plan in forward mode (each layer's
derivative block D_l = diag(act'_l) W_l D_{l-1}, D_0 the first layer's plan columns; plan inputs are
fewer than outputs), axpy loops over the plan columns (vectorized).
"""
from __future__ import annotations

import numpy as np

from ..models.layers import MultiStepNet
from .casadi_abi import casadi_abi_source
from .kernels import dense_c, nan_guard
from .weights import GET, Packer, declare

CODEGEN = 2  # bump when the C below changes

# AVX2 and baseline clones of the network function, picked at load time by the CPU (GCC on x86-64):
# ~2.5x on its matrix products; no FMA, so both clones round alike (the same numbers on every CPU)
CLONES = """#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define USV_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define USV_CLONES
#endif"""


class MultiStepKernel:
    """The prediction of a `MultiStepNet` (see the module docstring); its numbers go into `pk`."""

    def __init__(self, net: MultiStepNet, pk: Packer):
        self.net = net
        nx = net.n_x
        self.n_u = net.n_in - nx
        W0 = net.layers[0].W
        inv = np.asarray(net.in_norm.scale, float)[nx:]
        self.o_mean, self.o_scale = pk.add(net.in_norm.mean), pk.add(net.in_norm.scale)
        self.o_W0u = pk.add(W0[:, nx:] / inv[None, :])  # d (W0 z) / d plan
        self.o_layers = [(pk.add(d.W), pk.add(d.b)) for d in net.layers]
        self.o_om, self.o_os = pk.add(net.out_norm.mean), pk.add(net.out_norm.scale)

    def net_source(self, fname: str) -> str:
        """`static void fname(const double* xin, const double* uin, const double* W, double* out, double* Jn, int ldj)`:
        out (n_out) and, when Jn is not NULL, d out_j / d uin at Jn + j * ldj."""
        net, nx, nu = self.net, self.net.n_x, self.n_u
        n_in, n_out = net.n_in, net.n_out
        L = len(net.layers)
        c = [f"static USV_CLONES void {fname}(const double* xin, const double* uin, const double* W, double* out, double* Jn, int ldj) {{",
             f"  double z[{n_in}];",
             f"  for (int i = 0; i < {nx}; ++i) z[i] = (xin[i] - W[{self.o_mean} + i]) / W[{self.o_scale} + i];",
             f"  for (int i = 0; i < {nu}; ++i) z[{nx} + i] = (uin[i] - W[{self.o_mean + nx} + i]) / W[{self.o_scale + nx} + i];"]
        prev, prev_n = "z", n_in
        for k, (d, (ow, ob)) in enumerate(zip(net.layers, self.o_layers)):
            m = d.sizes[0]
            c.append(f"  double y{k}[{m}], d{k}[{m}];")
            c.append(dense_c(m, ow, ob, prev, prev_n, f"y{k}", d.activation, f"d{k}", name="s"))
            prev, prev_n = f"y{k}", m
        res = net.residual
        f_last = f"y{L - 1}"
        if res is None:
            c.append(f"  for (int j = 0; j < {n_out}; ++j) out[j] = {f_last}[j] * W[{self.o_os} + j] + W[{self.o_om} + j];")
        else:
            c.append(f"  static const int RES[{n_out}] = {{{','.join(map(str, res))}}};")
            c.append(f"  for (int j = 0; j < {n_out}; ++j) out[j] = ({f_last}[j] + (RES[j] >= 0 ? z[RES[j]] : 0.0))"
                     f" * W[{self.o_os} + j] + W[{self.o_om} + j];")
        c.append("  if (!Jn) return;")
        # forward mode: D_k = diag(d_k) W_k D_{k-1} (m_k x nu), D_0 = diag(d_0) W0u; the last into Jn, scaled
        m0 = net.layers[0].sizes[0]
        tgt0 = "Jn" if L == 1 else "D0"
        if L == 1:
            c.append(f"  for (int r = 0; r < {m0}; ++r) {{ double* Dr = Jn + r * ldj; const double a = d0[r] * W[{self.o_os} + r];"
                     f" const double* wr = W + {self.o_W0u} + r * {nu}; for (int q = 0; q < {nu}; ++q) Dr[q] = a * wr[q]; }}")
        else:
            c.append(f"  double {tgt0}[{m0 * nu}];")
            c.append(f"  for (int r = 0; r < {m0}; ++r) {{ double* Dr = D0 + r * {nu}; const double a = d0[r];"
                     f" const double* wr = W + {self.o_W0u} + r * {nu}; for (int q = 0; q < {nu}; ++q) Dr[q] = a * wr[q]; }}")
        for k in range(1, L):
            d = net.layers[k]
            m, mp = d.sizes
            ow = self.o_layers[k][0]
            last = k == L - 1
            dst, stride = ("Jn", "ldj") if last else (f"D{k}", str(nu))
            if not last:
                c.append(f"  double D{k}[{m * nu}];")
            scale = f"d{k}[r] * W[{self.o_os} + r]" if last else f"d{k}[r]"
            c.append(f"  for (int r = 0; r < {m}; ++r) {{ double* Dr = {dst} + r * {stride}; const double* wr = W + {ow} + r * {mp};")
            c.append(_row_times(f"D{k - 1}", mp, nu))
            c.append(f"    const double s = {scale}; for (int q = 0; q < {nu}; ++q) Dr[q] *= s; }}")
        if res is not None and any(r >= nx for r in res):
            c.append(f"  for (int j = 0; j < {n_out}; ++j) if (RES[j] >= {nx}) Jn[j * ldj + RES[j] - {nx}] += "
                     f"W[{self.o_os} + j] / W[{self.o_scale} + RES[j]];")
        c.append("}")
        return "\n".join(c) + "\n"


def _row_times(D: str, mp: int, nu: int) -> str:
    """C of Dr[0..nu) = sum_j wr[j] D[j][0..nu) (D row-major, nu columns): one axpy per j (vectorized)."""
    return (f"    for (int q = 0; q < {nu}; ++q) Dr[q] = 0.0;\n"
            f"    for (int j = 0; j < {mp}; ++j) {{ const double a = wr[j]; const double* Dj = {D} + j * {nu};"
            f" for (int q = 0; q < {nu}; ++q) Dr[q] += a * Dj[q]; }}")


def _gauss_newton(fname: str, ny: int, nu: int, nux: int, unit: list[int]) -> str:
    """`static void fname(y, Jy, yref, wy, g, Hs)`: the gradient J^T w (y - yref) and the Gauss-Newton
    Hessian J^T diag(w) J (lower triangle, then mirrored) over the stacked outputs; rows whose plan
    Jacobian is a unit vector (unit[i] = its column, else -1) are added directly."""
    dense = [i for i in range(ny) if unit[i] < 0]
    return f"""static const int {fname}_ROWS[{max(len(dense), 1)}] = {{{','.join(map(str, dense)) or '0'}}};
static const int {fname}_UNIT[{ny}] = {{{','.join(map(str, unit))}}};
static USV_CLONES void {fname}(const double* y, const double* Jy, const double* yref, const double* wy, double* g, double* Hs) {{
  if (g) {{
    for (int q = 0; q < {nux}; ++q) g[q] = 0.0;
    for (int k = 0; k < {len(dense)}; ++k) {{ const int i = {fname}_ROWS[k]; const double a = wy[i] * (y[i] - yref[i]);
      const double* Ji = Jy + i * {nu}; for (int q = 0; q < {nu}; ++q) g[q] += a * Ji[q]; }}
    for (int i = 0; i < {ny}; ++i) if ({fname}_UNIT[i] >= 0) g[{fname}_UNIT[i]] += wy[i] * (y[i] - yref[i]);
  }}
  if (Hs) {{
    for (int q = 0; q < {nux * nux}; ++q) Hs[q] = 0.0;
    for (int k = 0; k < {len(dense)}; ++k) {{ const int i = {fname}_ROWS[k]; const double* Ji = Jy + i * {nu};
      const double wi = wy[i]; if (wi == 0.0) continue;
      for (int a = 0; a < {nu}; ++a) {{ const double v = wi * Ji[a]; double* col = Hs + a * {nux};
        for (int b = a; b < {nu}; ++b) col[b] += v * Ji[b]; }} }}
    for (int i = 0; i < {ny}; ++i) if ({fname}_UNIT[i] >= 0) Hs[{fname}_UNIT[i] * {nux + 1}] += wy[i];
    for (int a = 0; a < {nu}; ++a) for (int b = a + 1; b < {nu}; ++b) Hs[b * {nux} + a] = Hs[a * {nux} + b];
  }}
}}
"""


def _ext_cost(name: str, n_x: int, nu: int, np_: int, y_c: str, ny: int, kernel_c: str, hess: bool, grad: bool,
              unit: list[int]) -> str:
    """One of acados's EXTERNAL cost functions (CasADi ABI: (x, u, z, p) -> (cost[, grad[, hess_ux, hess_z,
    hess_z_ux]])) around y_c, C that sets y (ny) and, with `want_j`, its plan Jacobian rows Jy (ny x nu)."""
    nux = nu + n_x
    outs = [(1, 1)] + ([(nux, 1)] if grad else []) + ([(nux, nux), (0, 0), (0, nux)] if hess else [])
    gn = f"{name}_gn"
    body = f"""  const double* p = arg[3];
  const double* W = {GET}((int) p[{np_ - 1}]);
{nan_guard([(i, r * cc) for i, (r, cc) in enumerate(outs) if r * cc])}  const double* yref = p + {np_ - 1 - 2 * ny}; const double* wy = yref + {ny};
  double y[{ny}];
  const int want_j = {1 if grad else 0};
  double Jy[{ny * nu if grad else 1}];
{y_c}
  double f = 0.0;
  for (int i = 0; i < {ny}; ++i) {{ const double r = y[i] - yref[i]; f += wy[i] * r * r; }}
  if (res[0]) res[0][0] = 0.5 * f;
  {f"{gn}(y, Jy, yref, wy, res[1], {'res[2]' if hess else '0'});" if grad else ""}
  return 0;"""
    statics = declare() + CLONES + "\n" + kernel_c + (_gauss_newton(gn, ny, nu, nux, unit) if grad else "")
    return casadi_abi_source(name, body, [(n_x, 1), (nu, 1), (0, 0), (np_, 1)], outs, statics=statics)


def velocity_cost_sources(model_name: str, stages: tuple[str, ...], kernel: MultiStepKernel, n_hist: int) -> dict:
    """{file name: C} of the velocity OCP's EXTERNAL cost (one stage, x a 1-D dummy, u the plan):
    y = [nu_{k+1} .. nu_{k+H}; plan], p = [histories (n_hist); yref; w; slot]."""
    nu, n_out = kernel.n_u, kernel.net.n_out
    ny = n_out + nu
    np_ = n_hist + 2 * ny + 1
    netf = f"{model_name}_ms_net"
    y_c = f"""  {netf}(p, arg[1], W, y, want_j ? Jy : 0, {nu});
  for (int i = 0; i < {nu}; ++i) y[{n_out} + i] = arg[1][i];
  if (want_j) {{ double* Ju = Jy + {n_out * nu}; for (int q = 0; q < {nu * nu}; ++q) Ju[q] = 0.0;
    for (int i = 0; i < {nu}; ++i) Ju[i * {nu} + i] = 1.0; }}"""
    return _cost_files(model_name, stages, 1, nu, np_, y_c, ny, kernel.net_source(netf),
                       [-1] * n_out + list(range(nu)))


def _cost_files(model_name, stages, n_x, nu, np_, y_c, ny, kernel_c, unit) -> dict:
    out = {}
    for st in stages:
        mid = {"initial": "_cost_ext_cost_0", "path": "_cost_ext_cost"}[st]
        for suffix, grad, hess in (("_fun", False, False), ("_fun_jac", True, False), ("_fun_jac_hess", True, True)):
            name = f"{model_name}{mid}{suffix}"
            out[name + ".c"] = _ext_cost(name, n_x, nu, np_, y_c, ny, kernel_c, hess, grad, unit)
    return out


def position_cost_sources(model_name: str, stages: tuple[str, ...], kernel: MultiStepKernel, n_hist: int,
                          V, ts: float) -> dict:
    """{file name: C} of the condensed position OCP's EXTERNAL cost: the pose rolled out by the midpoint
    rule (3.23-3.24) over nu_k = V hist and the predicted nu_{k+1} .. nu_{k+H}; y = [h_x(eta_i, nu_i),
    tau_i] for i < H and h_x(eta_H, nu_H), h_x = (x, y, cos psi, sin psi, u, v, r) (3.21-3.22, 3.29-3.31);
    p = [eta (3); histories (n_hist); yref; w; slot]."""
    nu, n_out = kernel.n_u, kernel.net.n_out
    H = n_out // 3
    if n_out != 3 * H or nu != 2 * H:
        raise ValueError(f"position cost: expected 3H outputs and 2H plan inputs, got {n_out} and {nu}")
    ny = 9 * H + 7
    np_ = 3 + n_hist + 2 * ny + 1
    V = np.asarray(V, float)
    nz = [[(int(j), repr(float(V[r, j]))) for j in np.flatnonzero(V[r])] for r in range(3)]
    nu0 = ", ".join(" + ".join(f"{v} * hist[{j}]" for j, v in nz[r]) or "0.0" for r in range(3))
    T = repr(float(ts))
    netf = f"{model_name}_ms_net"
    y_c = f"""  const double* hist = p + 3;
  double nus[{3 * (H + 1)}], dn[{3 * (H + 1) * nu}];
  {{ const double n0[3] = {{{nu0}}}; nus[0] = n0[0]; nus[1] = n0[1]; nus[2] = n0[2]; }}
  for (int q = 0; q < {3 * nu}; ++q) dn[q] = 0.0;
  {netf}(hist, arg[1], W, nus + 3, want_j ? dn + {3 * nu} : 0, {nu});
  double ex = p[0], ey = p[1], ps = p[2];
  double dx[{nu}], dy[{nu}], dp[{nu}];
  for (int q = 0; q < {nu}; ++q) {{ dx[q] = 0.0; dy[q] = 0.0; dp[q] = 0.0; }}
  for (int i = 0; i <= {H}; ++i) {{
    double* yi = y + 9 * i; const double* ni = nus + 3 * i;
    const double cp = cos(ps), sp = sin(ps);
    yi[0] = ex; yi[1] = ey; yi[2] = cp; yi[3] = sp; yi[4] = ni[0]; yi[5] = ni[1]; yi[6] = ni[2];
    if (want_j) {{
      double* Ji = Jy + 9 * i * {nu}; const double* di = dn + 3 * i * {nu};
      for (int q = 0; q < {nu}; ++q) {{
        Ji[q] = dx[q]; Ji[{nu} + q] = dy[q]; Ji[{2 * nu} + q] = -sp * dp[q]; Ji[{3 * nu} + q] = cp * dp[q];
        Ji[{4 * nu} + q] = di[q]; Ji[{5 * nu} + q] = di[{nu} + q]; Ji[{6 * nu} + q] = di[{2 * nu} + q];
      }}
      if (i < {H}) {{ double* Jt = Ji + {7 * nu}; for (int q = 0; q < {2 * nu}; ++q) Jt[q] = 0.0;
        Jt[2 * i] = 1.0; Jt[{nu} + 2 * i + 1] = 1.0; }}
    }}
    if (i == {H}) break;
    yi[7] = arg[1][2 * i]; yi[8] = arg[1][2 * i + 1];
    /* midpoint pose update (3.23-3.24) to eta_{{i+1}} and its plan derivative */
    const double* n1 = ni + 3;
    const double ua = 0.5 * (ni[0] + n1[0]), va = 0.5 * (ni[1] + n1[1]), ra = 0.5 * (ni[2] + n1[2]);
    const double psa = ps + 0.5 * {T} * ra, c = cos(psa), s = sin(psa);
    if (want_j) {{
      const double* d0 = dn + 3 * i * {nu}; const double* d1 = d0 + {3 * nu};
      for (int q = 0; q < {nu}; ++q) {{
        const double dua = 0.5 * (d0[q] + d1[q]), dva = 0.5 * (d0[{nu} + q] + d1[{nu} + q]);
        const double dra = 0.5 * (d0[{2 * nu} + q] + d1[{2 * nu} + q]), dpsa = dp[q] + 0.5 * {T} * dra;
        dx[q] += {T} * (c * dua - s * dva - (s * ua + c * va) * dpsa);
        dy[q] += {T} * (s * dua + c * dva + (c * ua - s * va) * dpsa);
        dp[q] += {T} * dra;
      }}
    }}
    ex += {T} * (c * ua - s * va); ey += {T} * (s * ua + c * va); ps += {T} * ra;
  }}"""
    unit = [-1] * ny
    for i in range(H):
        unit[9 * i + 7], unit[9 * i + 8] = 2 * i, 2 * i + 1
    return _cost_files(model_name, stages, 1, nu, np_, y_c, ny, kernel.net_source(netf), unit)
