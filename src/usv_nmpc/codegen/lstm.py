"""The 1-layer LSTM decoder step (with its Jacobian) and encoder pass as hand-written C.

`decoder_c_source` is the per-stage dynamics call of the recursive OCPs (CasADi ABI, so acados
calls it like CasADi code; ~5 us instead of ~40 us for hidden 32, equal to CasADi's AD to
~1e-16); `encoder_c_source` is the preparation's x0 map. Both read the weights a model gives in
`Transition.hooks` (models/base.py: LstmStep, LstmEncoder).
"""
from __future__ import annotations

import numpy as np

from ..models.base import LstmEncoder, LstmStep
from .casadi_abi import c_array, casadi_abi_source


_C_ACT = {"tanh": ("tanh({z})", "1.0 - {y} * {y}"), "relu": ("({z} > 0.0 ? {z} : 0.0)", "({z} > 0.0 ? 1.0 : 0.0)"),
          "identity": ("{z}", "1.0")}


def decoder_c_source(fun_name: str, step: LstmStep, n_param: int = 0,
                     jac_layout: tuple[int, int] | None = None) -> str:
    """The decoder step (models.lstm_jacobian.decoder_transition of the same `LstmStep`) as C: fun_name(x, u, p) -> (x_next, J^T) with
    J^T = (d x_next / d [u; x])^T, (nu + nx) x nx dense column-major, i.e. for each output i the
    contiguous row d x_next_i / d [u; x] (what acados's discrete dynamics call `phi_fun_jac_ut_xt`).

    Weights are static const arrays, row-major, so every Jacobian row is a sweep over contiguous
    memory; the normalization of tau and nu is folded into the first/last layers. ~16k multiply-adds
    for hidden 32 (the gate mat-vec, three row-scaled gate blocks, the head and its 3 x n chain).

    jac_layout (ld, x_row): write column i at J + i * ld with the tau rows at 0..1, the x rows from
    x_row on and zeros between, so a caller that embeds x in a larger state (the position step,
    x_pos = [pose; x]) gets its Jacobian columns in place instead of copying them.
    """
    W_ih, W_hh, n = step.W_ih, step.W_hh, step.hidden  # shapes checked by LstmStep
    b_ih, b_hh, head, head_activation = step.b_ih, step.b_hh, step.head, step.head_activation
    tau_mean, tau_scale, nu_mean, nu_scale = step.tau_mean, step.tau_scale, step.nu_mean, step.nu_scale
    if head_activation not in _C_ACT:
        raise ValueError(f"unsupported head activation {head_activation!r}; expected tanh, relu or identity")
    inv_ts = 1.0 / np.asarray(tau_scale, float)
    Wz = W_ih * inv_ts[None, :]
    b = np.asarray(b_ih, float).ravel() + np.asarray(b_hh, float).ravel() - W_ih @ (np.asarray(tau_mean, float) * inv_ts)
    layers = [(np.asarray(Wk, float), np.asarray(bk, float).ravel()) for Wk, bk in head]
    s, mu = np.asarray(nu_scale, float), np.asarray(nu_mean, float)
    WL, bL = layers[-1]
    layers[-1] = (WL * s[:, None], bL * s + mu)  # nu' = s * (W h + b) + mu
    if layers[-1][0].shape[0] != 3:
        raise ValueError(f"the head must end in 3 outputs, got {layers[-1][0].shape[0]}")
    nx, nux = 3 + 2 * n, 5 + 2 * n
    ld, xr = (nux, 2) if jac_layout is None else (int(jac_layout[0]), int(jac_layout[1]))
    if xr < 2 or ld < xr + nx:
        raise ValueError(f"jac_layout (ld, x_row) = {jac_layout}: need x_row >= 2 and ld >= x_row + {nx}")
    gap = "" if xr == 2 else f"for (int g = 2; g < {xr}; ++g) {{ Jc[g] = 0.0; Jh[g] = 0.0; }}"
    st = c_array("WA", W_hh) + c_array("WU", Wz) + c_array("BA", b)
    for k, (Wk, bk) in enumerate(layers):
        st += c_array(f"HW{k}", Wk) + c_array(f"HB{k}", bk)
    act, dact = _C_ACT[head_activation]
    L = len(layers)
    # head forward: y_0 = h1; z_k = W_k y_k + b_k; y_{k+1} = act(z_k) (none after the last)
    head_c = []
    prev, prev_n = "h1", n
    for k, (Wk, _) in enumerate(layers):
        m = Wk.shape[0]
        out = "nu1" if k == L - 1 else f"y{k + 1}"
        head_c.append(f"  double {out}[{m}];" + (f" double d{k + 1}[{m}];" if k < L - 1 else ""))
        head_c.append(f"  for (int r = 0; r < {m}; ++r) {{ const double* wr = HW{k} + r * {prev_n}; double z = HB{k}[r];"
                      f" for (int j = 0; j < {prev_n}; ++j) z += wr[j] * {prev}[j];")
        if k < L - 1:
            head_c.append(f"    double y = {act.format(z='z')}; {out}[r] = y; d{k + 1}[r] = {dact.format(z='z', y='y')}; }}")
        else:
            head_c.append(f"    {out}[r] = z; }}")
        prev, prev_n = out, m
    # head Jacobian chain, from the output back to h1: G (3 x m_k), G <- (G diag(d_k)) W_{k-1}
    jac_c = [f"    double G{L - 1}[3 * {layers[-1][0].shape[1]}];",
             f"    memcpy(G{L - 1}, HW{L - 1}, sizeof(G{L - 1}));"]
    for k in range(L - 1, 0, -1):
        mk, mprev = layers[k - 1][0].shape  # W_{k-1}: (m_k, m_{k-1})
        jac_c.append(f"    double G{k - 1}[3 * {mprev}];")
        jac_c.append(f"    for (int r = 0; r < 3; ++r) {{ double* g = G{k - 1} + r * {mprev}; for (int j = 0; j < {mprev}; ++j) g[j] = 0.0;"
                     f" for (int q = 0; q < {mk}; ++q) {{ double a = G{k}[r * {mk} + q] * d{k}[q]; const double* wq = HW{k - 1} + q * {mprev};"
                     f" for (int j = 0; j < {mprev}; ++j) g[j] += a * wq[j]; }} }}")
    body = f"""  const double* x = arg[0]; const double* u = arg[1];
  const double* h = x + 3; const double* c = x + {3 + n};
  double a[{4 * n}];
  for (int r = 0; r < {4 * n}; ++r) {{
    const double* wr = WA + r * {n}; double z = BA[r] + WU[2 * r] * u[0] + WU[2 * r + 1] * u[1];
    for (int j = 0; j < {n}; ++j) z += wr[j] * h[j];
    a[r] = z;
  }}
  double gi[{n}], gf[{n}], gg[{n}], go[{n}], c1[{n}], tc[{n}], h1[{n}];
  for (int k = 0; k < {n}; ++k) {{
    gi[k] = 1.0 / (1.0 + exp(-a[k])); gf[k] = 1.0 / (1.0 + exp(-a[{n} + k]));
    gg[k] = tanh(a[{2 * n} + k]); go[k] = 1.0 / (1.0 + exp(-a[{3 * n} + k]));
    c1[k] = gf[k] * c[k] + gi[k] * gg[k]; tc[k] = tanh(c1[k]); h1[k] = go[k] * tc[k];
  }}
{chr(10).join(head_c)}
  if (res[0]) {{
    double* xn = res[0];
    xn[0] = nu1[0]; xn[1] = nu1[1]; xn[2] = nu1[2];
    for (int k = 0; k < {n}; ++k) {{ xn[3 + k] = h1[k]; xn[{3 + n} + k] = c1[k]; }}
  }}
  if (res[1]) {{
    double* J = res[1];  /* column i (stride {ld}) = d x_next_i / d [u; (gap); nu; h; c] */
{chr(10).join(jac_c)}
    for (int k = 0; k < {n}; ++k) {{
      const double ci = gg[k] * gi[k] * (1.0 - gi[k]), cf = c[k] * gf[k] * (1.0 - gf[k]), cg = gi[k] * (1.0 - gg[k] * gg[k]);
      const double co = tc[k] * go[k] * (1.0 - go[k]), hc = go[k] * (1.0 - tc[k] * tc[k]);
      double* Jc = J + ({3 + n} + k) * {ld}; double* Jh = J + (3 + k) * {ld}; {gap}
      const double *wi = WA + k * {n}, *wf = WA + ({n} + k) * {n}, *wg = WA + ({2 * n} + k) * {n}, *wo = WA + ({3 * n} + k) * {n};
      for (int j = 0; j < 2; ++j) {{
        Jc[j] = ci * WU[2 * k + j] + cf * WU[2 * ({n} + k) + j] + cg * WU[2 * ({2 * n} + k) + j];
        Jh[j] = co * WU[2 * ({3 * n} + k) + j] + hc * Jc[j];
      }}
      Jc[{xr}] = Jc[{xr + 1}] = Jc[{xr + 2}] = 0.0; Jh[{xr}] = Jh[{xr + 1}] = Jh[{xr + 2}] = 0.0;
      for (int j = 0; j < {n}; ++j) {{
        double v = ci * wi[j] + cf * wf[j] + cg * wg[j];
        Jc[{xr + 3} + j] = v; Jh[{xr + 3} + j] = co * wo[j] + hc * v;
        Jc[{xr + 3 + n} + j] = 0.0; Jh[{xr + 3 + n} + j] = 0.0;
      }}
      Jc[{xr + 3 + n} + k] = gf[k]; Jh[{xr + 3 + n} + k] = hc * gf[k];
    }}
    for (int r = 0; r < 3; ++r) {{
      double* Jn = J + r * {ld};
      for (int j = 0; j < {xr + nx}; ++j) Jn[j] = 0.0;
      for (int k = 0; k < {n}; ++k) {{
        const double g = G0[r * {n} + k]; const double* Jh = J + (3 + k) * {ld};
        Jn[0] += g * Jh[0]; Jn[1] += g * Jh[1];
        for (int j = 0; j < {n}; ++j) Jn[{xr + 3} + j] += g * Jh[{xr + 3} + j];
        Jn[{xr + 3 + n} + k] = g * Jh[{xr + 3 + n} + k];
      }}
    }}
  }}
  return 0;"""
    return casadi_abi_source(fun_name, body, [(nx, 1), (2, 1), (n_param, 1 if n_param else 0)],
                             [(nx, 1), (ld, nx)], statics=st)


def encoder_c_source(fun_name: str, enc: LstmEncoder) -> str:
    """The 1-layer encoder pass (eq. 3.16) and x0 = [nu_k; h; c] as C (the preparation's fast path):
    `int fun_name(const double* nu_hist, const double* tau_hist, double* x0)` with nu_hist (history, 3)
    and tau_hist (history, 2) row-major in physical units; encoder input row t = (nu_t, tau_{t-1}),
    normalized by (in_mean, in_scale) (5 each), zero initial state, PyTorch gate order (i, f, g, o)."""
    W_ih, W_hh, n = enc.W_ih, enc.W_hh, enc.hidden  # shapes checked by LstmEncoder
    b_ih, b_hh, in_mean, in_scale, history = enc.b_ih, enc.b_hh, enc.in_mean, enc.in_scale, enc.history
    mu, sg = np.asarray(in_mean, float).ravel(), np.asarray(in_scale, float).ravel()
    Wn = W_ih / sg[None, :]
    b = np.asarray(b_ih, float).ravel() + np.asarray(b_hh, float).ravel() - W_ih @ (mu / sg)
    st = c_array(f"{fun_name}_WI", Wn) + c_array(f"{fun_name}_WH", W_hh) + c_array(f"{fun_name}_B", b)
    hh = int(history)
    return f"""
/* encoder pass: x0 = [nu_k; h; c] (generated by usv_nmpc.codegen.lstm.encoder_c_source) */
#include <math.h>
{st}
int {fun_name}(const double* nu_hist, const double* tau_hist, double* x0) {{
  const double *WI = {fun_name}_WI, *WH = {fun_name}_WH, *B = {fun_name}_B;
  double h[{n}] = {{0}}, c[{n}] = {{0}}, a[{4 * n}];
  for (int t = 0; t < {hh}; ++t) {{
    const double* z = nu_hist + 3 * t; const double* v = tau_hist + 2 * t;
    for (int r = 0; r < {4 * n}; ++r) {{
      const double* wi = WI + 5 * r; const double* wh = WH + r * {n};
      double s = B[r] + wi[0] * z[0] + wi[1] * z[1] + wi[2] * z[2] + wi[3] * v[0] + wi[4] * v[1];
      for (int j = 0; j < {n}; ++j) s += wh[j] * h[j];
      a[r] = s;
    }}
    for (int k = 0; k < {n}; ++k) {{
      const double i = 1.0 / (1.0 + exp(-a[k])), f = 1.0 / (1.0 + exp(-a[{n} + k]));
      const double g = tanh(a[{2 * n} + k]), o = 1.0 / (1.0 + exp(-a[{3 * n} + k]));
      c[k] = f * c[k] + i * g; h[k] = o * tanh(c[k]);
    }}
  }}
  x0[0] = nu_hist[3 * {hh - 1}]; x0[1] = nu_hist[3 * {hh - 1} + 1]; x0[2] = nu_hist[3 * {hh - 1} + 2];
  for (int k = 0; k < {n}; ++k) {{ x0[3 + k] = h[k]; x0[{3 + n} + k] = c[k]; }}
  return 0;
}}
"""
