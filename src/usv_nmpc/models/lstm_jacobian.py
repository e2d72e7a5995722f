"""The Seq2Seq decoder step as an OCP transition with its Jacobian written out analytically.

Generic CasADi AD of an LSTM cell costs one matrix-vector sweep per direction (nx + nu = 69 for
hidden 32), which made the H = 20 Seq2Seq RTI step ~1.8 ms. The cell's derivative has a known
structure: every block is a gate weight matrix with rows scaled by gate values, so the whole
Jacobian costs about a dozen n x n products. `decoder_transition` builds both as MX expressions
in the same symbols; a model returns them through `Transition(x_next=..., hooks=CodegenHooks(jacobian=J))`
and the OCP builder compiles J instead of AD.

Conventions (PyTorch nn.LSTM / nn.Linear): gates = W_ih z + b_ih + W_hh h + b_hh, split in the
order (i, f, g, o); c' = f*c + i*g; h' = o*tanh(c'). The decoder input is the normalized thrust
z = (tau - tau_mean) / tau_scale; the head maps h' to the normalized velocity,
nu' = head(h') * nu_scale + nu_mean (eq. 3.13), head = Linear -> act -> Linear (-> ...).
State x = [nu (3); h (n); c (n)], input u = tau (2).

The same step as generated C comes from the layer kernels (codegen/kernels.py) of the same
network declared as standard layers (`LstmStep.as_layers()`, `CodegenHooks(step=...)`).
"""
from __future__ import annotations

import numpy as np

from .base import LstmStep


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


def decoder_transition(step: LstmStep):
    """MX symbols and expressions of one decoder step.

    step.W_ih (4n, 2), W_hh (4n, n), b_ih, b_hh (4n,); head = ((W1, b1), (W2, b2), ...) Linear layers,
    the activation between consecutive layers (none after the last).
    Returns (x, u, x_next, nu, jac) with jac = d x_next / d [x; u] of shape (3 + 2n, 3 + 2n + 2).
    """
    import casadi as ca

    W_ih, W_hh, n = step.W_ih, step.W_hh, step.hidden  # shapes checked by LstmStep
    b_ih, b_hh, head, head_activation = step.b_ih, step.b_hh, step.head, step.head_activation
    tau_mean, tau_scale, nu_mean, nu_scale = step.tau_mean, step.tau_scale, step.nu_mean, step.nu_scale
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
