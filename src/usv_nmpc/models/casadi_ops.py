"""CasADi pieces shared by the exported networks (MS-MLP, Seq2Seq LSTM and GRU)."""
from __future__ import annotations

import numpy as np


def dm(a) -> "object":
    import casadi as ca

    return ca.DM(np.asarray(a, dtype=float))


def mx_sigmoid(z):
    """sigma(z) = (1 + tanh(z/2)) / 2: equal to 1/(1+exp(-z)) and never overflows."""
    import casadi as ca

    return 0.5 * (1.0 + ca.tanh(0.5 * z))
