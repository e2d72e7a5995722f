"""The recursive position step x_pos+ = [pose+; x_next] and its Jacobian as one C function.

The pose is (x, y, cos psi, sin psi) (`NP` = 4 states, the layout control/pose.py uses) and the
update the midpoint rule of thesis (3.23-3.24) on it, written out with its partial derivatives
and composed with the model's own C step by the chain rule.
"""
from __future__ import annotations

import numpy as np

from .casadi_abi import casadi_abi_source

NP = 4  # pose states: x, y, cos psi, sin psi


def pose_step_c_source(fun_name: str, model_c_fun_jac, V, ts: float, in_place: bool = True) -> str:
    """The recursive position step x_pos+ = [pose+; x_next] and its Jacobian as ONE C function
    (CasADi ABI, dense: (x_pos, tau, p) -> (x_pos+, (d x_pos+ / d [tau; x_pos])^T), the layout of
    acados's discrete dynamics `phi_fun_jac_ut_xt`), built around a Transition's C model step.

    model_c_fun_jac: (name, jac_layout=None) -> C source of the model step (x, tau, p) ->
    (x_next, (d x_next / d [tau; x])^T), dense (`model_step_source`); it is called with its own workspace.
    in_place: the model's C takes `jac_layout` and writes its Jacobian columns straight into ours (no
    copy of the (nx + 2) x nx block per stage: the step is memory-bound); else through a workspace.
    V (3, nx): the linear output nu(x) = V x, read as its nonzeros.
    The pose update is `midpoint_pose_cs` (3.23-3.24) written out with its partial derivatives,
    composed by the chain rule: d pose+ / d x = D0 V + D1 V dx_next/dx, d pose+ / d tau = D1 V dx_next/dtau.
    """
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
    direct = bool(in_place)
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
