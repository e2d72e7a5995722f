"""The Seq2Seq decoder step as an OCP transition with its Jacobian written out analytically.

Generic CasADi AD of an LSTM cell costs one matrix-vector sweep per direction (nx + nu = 69 for
hidden 32), which made the H = 20 Seq2Seq RTI step ~1.8 ms. The cell's derivative has a known
structure: every block is a gate weight matrix with rows scaled by gate values, so the whole
Jacobian costs about a dozen n x n products. `decoder_transition` builds both as MX expressions
in the same symbols; a model returns them through `Transition(x_next=..., extra={"jacobian": J})`
and the OCP builder compiles J instead of AD.

Conventions (PyTorch nn.LSTM / nn.Linear): gates = W_ih z + b_ih + W_hh h + b_hh, split in the
order (i, f, g, o); c' = f*c + i*g; h' = o*tanh(c'). The decoder input is the normalized thrust
z = (tau - tau_mean) / tau_scale; the head maps h' to the normalized velocity,
nu' = head(h') * nu_scale + nu_mean (eq. 3.13), head = Linear -> act -> Linear (-> ...).
State x = [nu (3); h (n); c (n)], input u = tau (2).

`decoder_c_source` writes the same step and Jacobian as plain C with the weights as static arrays
(CasADi's generated-code ABI, so acados calls it like CasADi code); a model offers it as
`Transition.extra["c_fun_jac"]` and the OCP compiles it for the per-stage dynamics call
(~5 us instead of ~40 us for hidden 32; equal to CasADi's AD to ~1e-16).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np


def _act(name: str, a):
    import casadi as ca

    if name == "tanh":
        y = ca.tanh(a)
        return y, 1 - y * y
    if name == "relu":
        return ca.fmax(a, 0), a > 0
    if name == "identity":
        return a, ca.MX.ones(a.shape)
    raise ValueError(f"unsupported head activation {name!r}; expected tanh, relu or identity")


def _rows(v, M):
    """diag(v) @ M without forming diag(v)."""
    import casadi as ca

    return ca.repmat(v, 1, M.shape[1]) * M


def decoder_transition(W_ih, W_hh, b_ih, b_hh, head: Sequence[tuple[np.ndarray, np.ndarray]],
                       head_activation: str = "tanh", tau_mean=(0.0, 0.0), tau_scale=(1.0, 1.0),
                       nu_mean=(0.0, 0.0, 0.0), nu_scale=(1.0, 1.0, 1.0)):
    """MX symbols and expressions of one decoder step.

    W_ih (4n, 2), W_hh (4n, n), b_ih, b_hh (4n,); head = [(W1, b1), (W2, b2), ...] Linear layers,
    the activation between consecutive layers (none after the last).
    Returns (x, u, x_next, nu, jac) with jac = d x_next / d [x; u] of shape (3 + 2n, 3 + 2n + 2).
    """
    import casadi as ca

    W_ih, W_hh = np.asarray(W_ih, float), np.asarray(W_hh, float)
    n = W_hh.shape[1]
    if W_ih.shape != (4 * n, 2) or W_hh.shape != (4 * n, n):
        raise ValueError(f"LSTM weights: expected W_ih (4n, 2) and W_hh (4n, n), got {W_ih.shape}, {W_hh.shape}")
    b = np.asarray(b_ih, float).ravel() + np.asarray(b_hh, float).ravel()
    x = ca.MX.sym("x", 3 + 2 * n)
    u = ca.MX.sym("tau", 2)
    nu, h, c = x[:3], x[3:3 + n], x[3 + n:]
    inv_ts = 1.0 / np.asarray(tau_scale, float)
    z = (u - np.asarray(tau_mean, float)) * inv_ts
    Wz = W_ih * inv_ts[None, :]  # d gates / d tau, normalization folded in
    a = ca.mtimes(W_ih, z) + ca.mtimes(W_hh, h) + b
    sl = [slice(k * n, (k + 1) * n) for k in range(4)]
    i = 1 / (1 + ca.exp(-a[sl[0]]))
    f = 1 / (1 + ca.exp(-a[sl[1]]))
    g = ca.tanh(a[sl[2]])
    o = 1 / (1 + ca.exp(-a[sl[3]]))
    c1 = f * c + i * g
    tc = ca.tanh(c1)
    h1 = o * tc

    # d c' / d (h, tau): rows of the gate matrices scaled by the gate derivatives
    ci, cf, cg = g * i * (1 - i), c * f * (1 - f), i * (1 - g * g)
    dc_dh = _rows(ci, W_hh[sl[0]]) + _rows(cf, W_hh[sl[1]]) + _rows(cg, W_hh[sl[2]])
    dc_du = _rows(ci, Wz[sl[0]]) + _rows(cf, Wz[sl[1]]) + _rows(cg, Wz[sl[2]])
    ho, hc = tc * o * (1 - o), o * (1 - tc * tc)
    dh_dh = _rows(ho, W_hh[sl[3]]) + _rows(hc, dc_dh)
    dh_du = _rows(ho, Wz[sl[3]]) + _rows(hc, dc_du)
    dh_dc = hc * f  # diagonal
    dc_dc = f  # diagonal

    # head and its Jacobian d nu' / d h'
    y = h1
    Jh = None
    for k, (Wk, bk) in enumerate(head):
        Wk = np.asarray(Wk, float)
        y = ca.mtimes(Wk, y) + np.asarray(bk, float).ravel()
        Jh = ca.DM(Wk) if Jh is None else ca.mtimes(Wk, Jh)
        if k < len(head) - 1:
            y, dy = _act(head_activation, y)
            Jh = _rows(dy, Jh)
    s = np.asarray(nu_scale, float)
    nu1 = y * s + np.asarray(nu_mean, float)
    Jh = _rows(ca.DM(s), Jh)  # (3, n)

    dnu_dh = ca.mtimes(Jh, dh_dh)
    dnu_dc = Jh * ca.repmat(dh_dc.T, 3, 1)
    dnu_du = ca.mtimes(Jh, dh_du)
    Z3 = ca.MX(3, 3)
    Zn3 = ca.MX(n, 3)
    jac = ca.vertcat(
        ca.horzcat(Z3, dnu_dh, dnu_dc, dnu_du),
        ca.horzcat(Zn3, dh_dh, ca.diag(dh_dc), dh_du),
        ca.horzcat(Zn3, dc_dh, ca.diag(dc_dc), dc_du),
    )
    x_next = ca.vertcat(nu1, h1, c1)
    return x, u, x_next, nu, jac


def seq2seq_transition(model) -> "object":
    """The recursive Transition of a trained usv_nmpc.models.seq2seq.Seq2Seq (1 layer) with the analytic
    Jacobian in extra["jacobian"] — the recipe for `Seq2Seq.transition` (same x = [nu; h; c], u = tau).

    Reads the PyTorch state dict names of models/seq2seq.py: decoder.weight_ih_l0, decoder.weight_hh_l0,
    decoder.bias_ih_l0, decoder.bias_hh_l0, head.0.{weight,bias} (tanh), head.2.{weight,bias}, and the
    model's Normalization (tau and nu mu/sigma).
    """
    from .base import Transition

    if int(getattr(model.config, "layers", 1)) != 1:
        raise ValueError("the analytic LSTM Jacobian covers 1-layer decoders; use model.transition() (AD) otherwise")
    w = model.numpy_weights()
    nm = model.normalization
    x, u, x_next, nu, jac = decoder_transition(
        w["decoder.weight_ih_l0"], w["decoder.weight_hh_l0"], w["decoder.bias_ih_l0"], w["decoder.bias_hh_l0"],
        [(w["head.0.weight"], w["head.0.bias"]), (w["head.2.weight"], w["head.2.bias"])], "tanh",
        nm.tau.mu, nm.tau.sigma, nm.nu.mu, nm.nu.sigma)
    return Transition(structure="recursive", x=x, u=u, x_next=x_next, nu=nu, initial_state=model.initial_state,
                      name=model.name, extra={"jacobian": jac})


# ------------------------------------------------------------------------------------------
# the same step and Jacobian as hand-written C (the OCP's fast path, Transition.extra["c_fun_jac"])


def _c_array(name: str, a) -> str:
    flat = np.ascontiguousarray(np.asarray(a, float)).ravel()
    body = ",".join(repr(float(v)) for v in flat) if flat.size else "0.0"
    return f"static const double {name}[{max(flat.size, 1)}] = {{{body}}};\n"


def _c_sparsity(name: str, rows: int, cols: int) -> str:
    """CasADi's sparsity of a dense rows x cols matrix in its compact form {rows, cols, 1}: acados's
    casadi wrappers read the 1 as "dense" and copy with one blasfeo pack (the full compressed-column
    form would take their zero-fill + element-by-element path)."""
    vals = [rows, cols, 1] if rows and cols else [rows, cols] + [0] * (cols + 1)
    return f"static const int {name}[{len(vals)}] = {{{','.join(map(str, vals))}}};\n"


def casadi_abi_source(fun_name: str, body: str, in_shapes, out_shapes, statics: str = "",
                      work: tuple[str, tuple] | None = None) -> str:
    """C source of a function with CasADi's generated-code ABI (what acados's casadi wrappers call):
    `fun_name(const double** arg, double** res, int* iw, double* w, int mem)` plus the _work,
    _n_in/_n_out, _sparsity_in/_out, memory and reference-counting helpers. Every argument is dense
    column-major with the (rows, cols) of in_shapes / out_shapes; `body` is the function body
    (it reads arg[i], writes res[j] when res[j] is not NULL, and returns 0).
    work: optional (prologue, sizes): C statements run first in the _work functions and four C
    expressions (sz_arg, sz_res, sz_iw, sz_w) of the workspace the body uses (default none: n_in,
    n_out, 0, 0), e.g. for a body that calls another CasADi-ABI function."""
    f = fun_name
    if work is None:  # the text as before (it is part of solver cache keys)
        prologue, sizes = "", (len(in_shapes), len(out_shapes), 0, 0)
        wb = (f"{len(in_shapes)} * sizeof(const double*)", f"{len(out_shapes)} * sizeof(double*)", "0", "0")
    else:
        prologue, sizes = work
        wb = tuple(f"({e}) * sizeof({t})" for e, t in zip(sizes, ("const double*", "double*", "int", "double")))
    w_arg, w_res, w_iw, w_w = sizes
    sp = "".join(_c_sparsity(f"{f}_sp_in{i}", r, c) for i, (r, c) in enumerate(in_shapes))
    sp += "".join(_c_sparsity(f"{f}_sp_out{i}", r, c) for i, (r, c) in enumerate(out_shapes))
    cases_in = "".join(f"    case {i}: return {f}_sp_in{i};\n" for i in range(len(in_shapes)))
    cases_out = "".join(f"    case {i}: return {f}_sp_out{i};\n" for i in range(len(out_shapes)))
    return f"""/* generated by usv_nmpc.models.lstm_jacobian (CasADi-compatible ABI, dense arguments) */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("O3")  /* vectorized row sweeps (~25 % faster than acados's -O2); IEEE semantics kept */
#endif
#include <math.h>
#include <string.h>
{statics}{sp}
int {f}(const double** arg, double** res, int* iw, double* w, int mem) {{
{body}
}}
int {f}_alloc_mem(void) {{ return 0; }}
int {f}_init_mem(int mem) {{ return 0; }}
void {f}_free_mem(int mem) {{ }}
int {f}_checkout(void) {{ return 0; }}
void {f}_release(int mem) {{ }}
void {f}_incref(void) {{ }}
void {f}_decref(void) {{ }}
int {f}_n_in(void) {{ return {len(in_shapes)}; }}
int {f}_n_out(void) {{ return {len(out_shapes)}; }}
double {f}_default_in(int i) {{ return 0; }}
const char* {f}_name_in(int i) {{ return 0; }}
const char* {f}_name_out(int i) {{ return 0; }}
const int* {f}_sparsity_in(int i) {{
  switch (i) {{
{cases_in}    default: return 0;
  }}
}}
const int* {f}_sparsity_out(int i) {{
  switch (i) {{
{cases_out}    default: return 0;
  }}
}}
int {f}_work(int* sz_arg, int* sz_res, int* sz_iw, int* sz_w) {{
{prologue}  if (sz_arg) *sz_arg = {w_arg};
  if (sz_res) *sz_res = {w_res};
  if (sz_iw) *sz_iw = {w_iw};
  if (sz_w) *sz_w = {w_w};
  return 0;
}}
int {f}_work_bytes(int* sz_arg, int* sz_res, int* sz_iw, int* sz_w) {{
{prologue}  if (sz_arg) *sz_arg = {wb[0]};
  if (sz_res) *sz_res = {wb[1]};
  if (sz_iw) *sz_iw = {wb[2]};
  if (sz_w) *sz_w = {wb[3]};
  return 0;
}}
"""


_C_ACT = {"tanh": ("tanh({z})", "1.0 - {y} * {y}"), "relu": ("({z} > 0.0 ? {z} : 0.0)", "({z} > 0.0 ? 1.0 : 0.0)"),
          "identity": ("{z}", "1.0")}


def decoder_c_source(fun_name: str, W_ih, W_hh, b_ih, b_hh, head: Sequence[tuple[np.ndarray, np.ndarray]],
                     head_activation: str = "tanh", tau_mean=(0.0, 0.0), tau_scale=(1.0, 1.0),
                     nu_mean=(0.0, 0.0, 0.0), nu_scale=(1.0, 1.0, 1.0), n_param: int = 0,
                     jac_layout: tuple[int, int] | None = None) -> str:
    """The decoder step of `decoder_transition` as C: fun_name(x, u, p) -> (x_next, J^T) with
    J^T = (d x_next / d [u; x])^T, (nu + nx) x nx dense column-major, i.e. for each output i the
    contiguous row d x_next_i / d [u; x] (what acados's discrete dynamics call `phi_fun_jac_ut_xt`).

    Weights are static const arrays, row-major, so every Jacobian row is a sweep over contiguous
    memory; the normalization of tau and nu is folded into the first/last layers. ~16k multiply-adds
    for hidden 32 (the gate mat-vec, three row-scaled gate blocks, the head and its 3 x n chain).

    jac_layout (ld, x_row): write column i at J + i * ld with the tau rows at 0..1, the x rows from
    x_row on and zeros between, so a caller that embeds x in a larger state (the position step,
    x_pos = [pose; x]) gets its Jacobian columns in place instead of copying them.
    """
    W_ih, W_hh = np.asarray(W_ih, float), np.asarray(W_hh, float)
    n = W_hh.shape[1]
    if W_ih.shape != (4 * n, 2) or W_hh.shape != (4 * n, n):
        raise ValueError(f"LSTM weights: expected W_ih (4n, 2) and W_hh (4n, n), got {W_ih.shape}, {W_hh.shape}")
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
    st = _c_array("WA", W_hh) + _c_array("WU", Wz) + _c_array("BA", b)
    for k, (Wk, bk) in enumerate(layers):
        st += _c_array(f"HW{k}", Wk) + _c_array(f"HB{k}", bk)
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


def encoder_c_source(fun_name: str, W_ih, W_hh, b_ih, b_hh, in_mean, in_scale, history: int) -> str:
    """The 1-layer encoder pass (eq. 3.16) and x0 = [nu_k; h; c] as C (the preparation's fast path):
    `int fun_name(const double* nu_hist, const double* tau_hist, double* x0)` with nu_hist (history, 3)
    and tau_hist (history, 2) row-major in physical units; encoder input row t = (nu_t, tau_{t-1}),
    normalized by (in_mean, in_scale) (5 each), zero initial state, PyTorch gate order (i, f, g, o)."""
    W_ih, W_hh = np.asarray(W_ih, float), np.asarray(W_hh, float)
    n = W_hh.shape[1]
    if W_ih.shape != (4 * n, 5) or W_hh.shape != (4 * n, n):
        raise ValueError(f"encoder weights: expected W_ih (4n, 5) and W_hh (4n, n), got {W_ih.shape}, {W_hh.shape}")
    mu, sg = np.asarray(in_mean, float).ravel(), np.asarray(in_scale, float).ravel()
    Wn = W_ih / sg[None, :]
    b = np.asarray(b_ih, float).ravel() + np.asarray(b_hh, float).ravel() - W_ih @ (mu / sg)
    st = _c_array(f"{fun_name}_WI", Wn) + _c_array(f"{fun_name}_WH", W_hh) + _c_array(f"{fun_name}_B", b)
    hh = int(history)
    return f"""
/* encoder pass: x0 = [nu_k; h; c] (generated by usv_nmpc.models.lstm_jacobian.encoder_c_source) */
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
