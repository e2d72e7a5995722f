"""Test doubles: random-weight stand-ins with the thesis's network shapes, for the OCP tests and
the benchmarks (which put tests/ on sys.path and `import doubles`).

They produce `Transition`s exactly as trained models would (the OCP code sees nothing else):
- `random_seq2seq(H)`: encoder/decoder LSTM, hidden 32, 1 layer, MLP head 32 (3.2.4, 4.4.3);
  recursive, x = [nu, h, c], analytic Jacobian in hooks.jacobian, the C step from
  hooks.lstm_step and the C encoder from hooks.lstm_encoder, as the shipped Seq2Seq has them
  (analytic=False: plain AD and the NumPy encoder; c_code=False: the MX Jacobian only).
- `random_msmlp(H)`: 2 x 64 tanh MLP on [nu_hist (5x3), tau_hist (4x2), plan (2H)] -> 3H with the
  residual on nu_k (3.2.2); condensed, the network declared as layers in hooks.multistep like the
  shipped MS-MLP (analytic=False: the MX only).
Weights are drawn with a seed; they are scaled to keep rollouts bounded, not to be accurate.
"""
from __future__ import annotations

import numpy as np

from usv_nmpc.config import NU_MAX, NU_MIN, TAU_MAX, TAU_MIN
from usv_nmpc.models.base import CodegenHooks, LstmEncoder, LstmStep, Transition
from usv_nmpc.models.layers import Affine, Dense, MultiStepNet
from usv_nmpc.models.lstm_jacobian import decoder_transition
from usv_nmpc.utils.io import sha256_json

_TAU_MID, _TAU_HALF = (TAU_MAX + TAU_MIN) / 2, (TAU_MAX - TAU_MIN) / 2  # min-max to [-1, 1], Table 4.4
_NU_MID, _NU_HALF = (NU_MAX + NU_MIN) / 2, (NU_MAX - NU_MIN) / 2


def _sig(a):
    return 1.0 / (1.0 + np.exp(-a))


class SyntheticModel:
    """Holds the weights; `transition(H)` and `artifact_hash()` as a Predictor would offer them."""

    def __init__(self, name, weights, vel_history, thrust_history, horizon=None, analytic=True, c_code=True):
        self.name = name
        self.w = weights
        self.vel_history = vel_history
        self.thrust_history = thrust_history
        self.trained_horizon = horizon
        self.analytic = analytic
        self.c_code = c_code

    def artifact_hash(self) -> str:
        return sha256_json({"name": self.name, "analytic": self.analytic,
                            "w": {k: np.asarray(v).round(12) for k, v in self.w.items()}})

    # ---- Seq2Seq ---------------------------------------------------------------------------
    def _encode(self, nu_hist, tau_hist):
        w = self.w
        n = w["dec_W_hh"].shape[1]
        h = np.zeros(n)
        c = np.zeros(n)
        nz = (np.asarray(nu_hist, float) - _NU_MID) / _NU_HALF
        tz = (np.asarray(tau_hist, float) - _TAU_MID) / _TAU_HALF
        # encoder step j sees (nu_{k-n+1+j}, tau_{k-n+j}) as in eq. 3.16 (window lengths equal)
        for j in range(len(nz)):
            z = np.concatenate([nz[j], tz[j]])
            a = w["enc_W_ih"] @ z + w["enc_W_hh"] @ h + w["enc_b"]
            i, f, g, o = _sig(a[:n]), _sig(a[n:2 * n]), np.tanh(a[2 * n:3 * n]), _sig(a[3 * n:])
            c = f * c + i * g
            h = o * np.tanh(c)
        return np.concatenate([np.asarray(nu_hist, float)[-1], h, c])

    def _seq2seq_transition(self):
        w = self.w
        step = LstmStep(w["dec_W_ih"], w["dec_W_hh"], w["dec_b"], np.zeros_like(w["dec_b"]),
                        ((w["head_W1"], w["head_b1"]), (w["head_W2"], w["head_b2"])), "tanh",
                        _TAU_MID, _TAU_HALF, _NU_MID, _NU_HALF)
        x, u, x_next, nu, jac = decoder_transition(step)
        hooks = CodegenHooks()
        if self.analytic:
            # the C step and, like the shipped Seq2Seq (models/seq2seq.py), the C encoder for x0
            enc = LstmEncoder(w["enc_W_ih"], w["enc_W_hh"], w["enc_b"], np.zeros_like(w["enc_b"]),
                              tuple(np.concatenate([_NU_MID, _TAU_MID])), tuple(np.concatenate([_NU_HALF, _TAU_HALF])),
                              self.vel_history) if self.c_code and self.vel_history == self.thrust_history else None
            hooks = CodegenHooks(jacobian=jac, lstm_step=step if self.c_code else None, lstm_encoder=enc)
        return Transition("recursive", x, u, x_next, nu, self._encode, name=self.name, hooks=hooks)

    # ---- MS-MLP ----------------------------------------------------------------------------
    def _msmlp_transition(self, H):
        import casadi as ca

        w = self.w
        nv, nt = self.vel_history, self.thrust_history
        x = ca.MX.sym("hist", 3 * nv + 2 * nt)
        u = ca.MX.sym("plan", 2 * H)
        vz = (ca.reshape(x[:3 * nv], 3, nv) - np.tile(_NU_MID[:, None], (1, nv))) / np.tile(_NU_HALF[:, None], (1, nv))
        tz = (ca.reshape(x[3 * nv:], 2, nt) - np.tile(_TAU_MID[:, None], (1, nt))) / np.tile(_TAU_HALF[:, None], (1, nt))
        pz = (ca.reshape(u, 2, H) - np.tile(_TAU_MID[:, None], (1, H))) / np.tile(_TAU_HALF[:, None], (1, H))
        z = ca.vertcat(ca.vec(vz), ca.vec(tz), ca.vec(pz))
        a1 = ca.tanh(ca.mtimes(w["W1"], z) + w["b1"])
        a2 = ca.tanh(ca.mtimes(w["W2"], a1) + w["b2"])
        d = ca.mtimes(w["W3"], a2) + w["b3"]
        nu_k = x[3 * (nv - 1):3 * nv]
        nu_h = ca.repmat(nu_k, H, 1) + d * np.tile(_NU_HALF, H)  # residual on nu_k (3.2.2)

        def init(nu_hist, tau_hist):
            return np.concatenate([np.asarray(nu_hist, float).ravel(), np.asarray(tau_hist, float).ravel()])

        hooks = CodegenHooks()
        if self.analytic:  # the same network as standard layers, as the shipped MS-MLP declares it
            mid, half = np.concatenate([np.tile(_NU_MID, nv), np.tile(_TAU_MID, nt + H)]), \
                np.concatenate([np.tile(_NU_HALF, nv), np.tile(_TAU_HALF, nt + H)])
            layers = (Dense(w["W1"], w["b1"], "tanh"), Dense(w["W2"], w["b2"], "tanh"), Dense(w["W3"], w["b3"]))
            hooks = CodegenHooks(multistep=MultiStepNet(layers, Affine(mid, half),
                                                        Affine(np.tile(_NU_MID, H), np.tile(_NU_HALF, H)),
                                                        3 * nv + 2 * nt, tuple(3 * (nv - 1) + j % 3 for j in range(3 * H))))
        return Transition("condensed", x, u, x, nu_k, init, nu_horizon=nu_h, horizon=H, name=self.name, hooks=hooks)

    def transition(self, H: int) -> Transition:
        if self.name == "seq2seq":
            return self._seq2seq_transition()
        if self.trained_horizon is not None and H != self.trained_horizon:
            raise ValueError(f"msmlp was trained for H = {self.trained_horizon}, asked for H = {H}")
        return self._msmlp_transition(H)


def random_seq2seq(seed: int = 0, hidden: int = 32, head: int = 32, vel_history: int = 5,
                   analytic: bool = True, c_code: bool = True) -> SyntheticModel:
    rng = np.random.default_rng(seed)
    n = hidden
    s = 0.5 / np.sqrt(n)
    w = {
        "enc_W_ih": rng.normal(0, s, (4 * n, 5)), "enc_W_hh": rng.normal(0, s, (4 * n, n)),
        "enc_b": rng.normal(0, 0.1, 4 * n),
        "dec_W_ih": rng.normal(0, 0.5, (4 * n, 2)), "dec_W_hh": rng.normal(0, s, (4 * n, n)),
        "dec_b": rng.normal(0, 0.1, 4 * n),
        "head_W1": rng.normal(0, 1 / np.sqrt(n), (head, n)), "head_b1": rng.normal(0, 0.1, head),
        "head_W2": rng.normal(0, 0.5 / np.sqrt(head), (3, head)), "head_b2": np.zeros(3),
    }
    return SyntheticModel("seq2seq", w, vel_history, vel_history, None, analytic, c_code)


def random_msmlp(H: int, seed: int = 0, width: int = 64, vel_history: int = 5, thrust_history: int = 4,
                 analytic: bool = True) -> SyntheticModel:
    rng = np.random.default_rng(seed)
    n_in = 3 * vel_history + 2 * thrust_history + 2 * H
    w = {
        "W1": rng.normal(0, 1 / np.sqrt(n_in), (width, n_in)), "b1": rng.normal(0, 0.1, width),
        "W2": rng.normal(0, 1 / np.sqrt(width), (width, width)), "b2": rng.normal(0, 0.1, width),
        "W3": rng.normal(0, 0.1 / np.sqrt(width), (3 * H, width)), "b3": np.zeros(3 * H),
    }
    return SyntheticModel("msmlp", w, vel_history, thrust_history, H, analytic)


def untrained_seq2seq(seed: int = 0, width: int = 8, head_hidden: int = 6):
    """A real 1-layer `Seq2Seq` (its state-dict names, normalization and C encoder) with seeded,
    untrained weights: for checking fast paths against the model class itself without training."""
    import torch

    from usv_nmpc.models.seq2seq import Seq2Seq

    torch.manual_seed(seed)
    m = Seq2Seq(width=width, head_hidden=head_hidden, epochs=1)
    m._set_net(m.build_net(m.architecture()))
    return m
