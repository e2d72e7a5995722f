"""Seq2Seq GRU: the thesis's encoder-decoder (models/seq2seq.py) with GRU cells instead of LSTM cells.

The thesis's related work (section 1) names LSTM and GRU predictors in NMPC. A GRU layer keeps one
state vector h (no cell state c) and has three gates instead of four, so the recursive OCP state
is x = [nu; h]: nx = 3 + 32 = 35 for the selected size, against 67 for the LSTM. Sizes, data,
training set-up and horizon handling are the LSTM's (Seq2SeqConfig).

PyTorch's GRU (gates r, z, n in that row order, both bias vectors kept apart because b_hn sits
inside the reset gate's product):
    r = sigma(W_ir x + b_ir + W_hr h + b_hr)
    z = sigma(W_iz x + b_iz + W_hz h + b_hz)
    n = tanh(W_in x + b_in + r * (W_hn h + b_hn))
    h+ = (1 - z) * n + z * h
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import register
from .casadi_ops import dm, mx_sigmoid
from .layers import GruCell
from .registry import ModelInfo
from .seq2seq import EncoderDecoder, Seq2SeqConfig, fold_input_normalization


@dataclass
class GRUConfig(Seq2SeqConfig):
    """The LSTM Seq2Seq's sizes and training set-up (Seq2SeqConfig), for GRU cells."""


def mx_gru_cell(x, state, w_ih, w_hh, b_ih, b_hh, n):
    """One PyTorch GRU cell step in MX (gates r, z, n)."""
    import casadi as ca

    (h,) = state
    gi = ca.mtimes(dm(w_ih), x) + dm(b_ih)
    gh = ca.mtimes(dm(w_hh), h) + dm(b_hh)
    rz = mx_sigmoid(gi[:2 * n] + gh[:2 * n])
    r, z = rz[:n], rz[n:]
    cand = ca.tanh(gi[2 * n:] + r * gh[2 * n:])
    return ((1 - z) * cand + z * h,)


class NumpyGRUEncoder:
    """The encoder pass in plain NumPy for the preparation step: physical histories -> (h,).

    The input projections of all steps are one matmul, with the input normalization folded into
    layer 0's weights; per step and layer one mat-vec with W_hh.
    """

    def __init__(self, weights: dict[str, np.ndarray], layers: int, width: int, normalization):
        self.layers, self.n = layers, width
        w_ih = [weights[f"encoder.weight_ih_l{i}"] for i in range(layers)]
        self.b_ih = [weights[f"encoder.bias_ih_l{i}"] for i in range(layers)]
        self.w_hh = [weights[f"encoder.weight_hh_l{i}"] for i in range(layers)]
        self.b_hh = [weights[f"encoder.bias_hh_l{i}"] for i in range(layers)]
        w0, self.b0 = fold_input_normalization(w_ih[0], self.b_ih[0], normalization)
        self.w0_t = w0.T.copy()  # (5, 3n)
        self.w_ih = w_ih

    def __call__(self, nu_hist: np.ndarray, tau_hist: np.ndarray) -> tuple[np.ndarray]:
        n, L = self.n, self.layers
        gi0 = nu_hist @ self.w0_t[:3] + tau_hist @ self.w0_t[3:] + self.b0  # (Hh, 3n)
        h = [np.zeros(n) for _ in range(L)]
        for t in range(len(gi0)):
            inp = None
            for l in range(L):
                gi = gi0[t] if l == 0 else self.w_ih[l] @ inp + self.b_ih[l]
                gh = self.w_hh[l] @ h[l] + self.b_hh[l]
                rz = 0.5 * (1.0 + np.tanh(0.5 * (gi[:2 * n] + gh[:2 * n])))  # sigmoid, as in the MX export
                r, z = rz[:n], rz[n:]
                cand = np.tanh(gi[2 * n:] + r * gh[2 * n:])
                h[l] = (1.0 - z) * cand + z * h[l]
                inp = h[l]
        return (np.concatenate(h),)


@register
class Seq2SeqGRU(EncoderDecoder):
    """Encoder-decoder GRU predictor; `Seq2SeqGRU(config=None, **overrides)`, e.g. `Seq2SeqGRU(width=16)`."""

    name = "gru"
    config_cls = GRUConfig
    cell = "GRU"
    state_names = ("h",)
    architecture_extra = {"cell": "gru"}
    # Not in the thesis's study: the LSTM's selected size (4.4.3, 1 + 1 layers of 32) and epochs (4.4.2).
    info = ModelInfo(label="Seq2Seq GRU", color="tab:purple", is_network=True, default_epochs=GRUConfig.epochs,
                     thesis_epochs=None, architecture={"layers": 1, "width": 32}, order=15)
    epoch_cost = 0.9  # training time per epoch relative to the LSTM's: 0.82-1.13 measured (docs/models-notes.md)
    mx_cell = staticmethod(mx_gru_cell)
    layer_cell = GruCell

    def numpy_encoder(self) -> NumpyGRUEncoder:
        c = self.config
        return NumpyGRUEncoder(self.numpy_weights(), c.layers, c.width, self.normalization)
