"""Standard layers (layers.py) as CasADi MX expressions with their numbers as one parameter column.

What an acados_template user writes to keep the weights out of the compiled code: x_next(x, u, w)
and nu_horizon(x, u, w) with w = `values` given to the solver as parameters, so one compiled
solver serves every network of one architecture. Same conventions as layers.py (PyTorch's gates,
the state layout of `state_layout`); the experiments' plain-acados peers use it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .layers import Dense, GruCell, LstmCell, MultiStepNet, RecurrentStep, state_layout


@dataclass
class WithWeights:
    """An expression with its numbers as the MX column `symbol` (values: the numbers in its order)."""

    symbol: object  # casadi.MX (n, 1)
    values: np.ndarray
    expr: object  # casadi.MX


class _Numbers:
    """The arrays of a network in one column: pass 1 gathers them, pass 2 hands out MX slices."""

    def __init__(self, arrays: list[np.ndarray]):
        import casadi as ca

        self.arrays = [np.asarray(a, float) for a in arrays]
        self.values = np.concatenate([a.ravel(order="F") for a in self.arrays]) if self.arrays else np.zeros(0)
        self.symbol = ca.MX.sym("w", int(self.values.size))
        self._i = self._at = 0

    def next(self):
        import casadi as ca

        a = self.arrays[self._i]
        part = self.symbol[self._at:self._at + a.size]
        self._i, self._at = self._i + 1, self._at + a.size
        return ca.reshape(part, a.shape[0], a.shape[1]) if a.ndim == 2 else part


def _act(name: str, v):
    import casadi as ca

    return {"identity": lambda z: z, "tanh": ca.tanh, "sigmoid": lambda z: 1 / (1 + ca.exp(-z)),
            "relu": lambda z: ca.fmax(z, 0)}[name](v)


def _dense_arrays(d: Dense) -> list:
    return [d.W, d.b]


def _dense(n: _Numbers, d: Dense, v):
    import casadi as ca

    W, b = n.next(), n.next()
    return _act(d.activation, ca.mtimes(W, v) + b)


def _cell_arrays(c) -> list:
    return [c.W_ih, c.W_hh, c.b_ih, c.b_hh]


def _cell(n: _Numbers, c, v, h, cs=None):
    import casadi as ca

    W_ih, W_hh, b_ih, b_hh = n.next(), n.next(), n.next(), n.next()
    k = c.hidden
    gi, gh = ca.mtimes(W_ih, v) + b_ih, ca.mtimes(W_hh, h) + b_hh
    sig = lambda z: 1 / (1 + ca.exp(-z))  # noqa: E731
    if isinstance(c, LstmCell):
        a = gi + gh
        i, f, g, o = sig(a[:k]), sig(a[k:2 * k]), ca.tanh(a[2 * k:3 * k]), sig(a[3 * k:])
        c_new = f * cs + i * g
        return o * ca.tanh(c_new), c_new
    if isinstance(c, GruCell):
        r, z = sig(gi[:k] + gh[:k]), sig(gi[k:2 * k] + gh[k:2 * k])
        nn = ca.tanh(gi[2 * k:] + r * gh[2 * k:])
        return (1 - z) * nn + z * h, None
    raise TypeError(f"unsupported cell {type(c).__name__}")


def step_with_weights(step: RecurrentStep, x, u) -> WithWeights:
    """x_next of a RecurrentStep in the Transition's symbols x, u and its numbers as a parameter column."""
    import casadi as ca

    arrays = [step.u_norm.mean, step.u_norm.scale]
    for c in step.cells:
        arrays += _cell_arrays(c)
    for d in step.head:
        arrays += _dense_arrays(d)
    arrays += [step.nu_norm.mean, step.nu_norm.scale]
    n = _Numbers(arrays)
    u_mean, u_scale = n.next(), n.next()
    v = (u - u_mean) / u_scale
    layout = state_layout(step.cells)
    hs, cs = [], []
    for c, d in zip(step.cells, layout):
        h = x[d["h"]:d["h"] + d["n"]]
        cc = x[d["c"]:d["c"] + d["n"]] if d["c"] is not None else None
        h_new, c_new = _cell(n, c, v, h, cc)
        hs.append(h_new)
        if c_new is not None:
            cs.append(c_new)
        v = h_new
    for d in step.head:
        v = _dense(n, d, v)
    nu_mean, nu_scale = n.next(), n.next()
    return WithWeights(n.symbol, n.values, ca.vertcat(v * nu_scale + nu_mean, *hs, *cs))


def multistep_with_weights(net: MultiStepNet, x, u) -> WithWeights:
    """nu_horizon of a MultiStepNet in the Transition's symbols x, u and its numbers as a parameter column."""
    import casadi as ca

    arrays = [net.in_norm.mean, net.in_norm.scale]
    for d in net.layers:
        arrays += _dense_arrays(d)
    arrays += [net.out_norm.mean, net.out_norm.scale]
    n = _Numbers(arrays)
    in_mean, in_scale = n.next(), n.next()
    z = (ca.vertcat(x, u) - in_mean) / in_scale
    f = z
    for d in net.layers:
        f = _dense(n, d, f)
    if net.residual is not None:
        f = f + ca.vertcat(*[z[r] if r >= 0 else ca.MX(0) for r in net.residual])
    out_mean, out_scale = n.next(), n.next()
    return WithWeights(n.symbol, n.values, f * out_scale + out_mean)


__all__ = ["WithWeights", "multistep_with_weights", "step_with_weights"]
