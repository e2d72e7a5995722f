"""Seq2Seq: an encoder reads the recent past, a decoder rolls the planned thrusts forward (3.2.4, Fig. 3.2).

`EncoderDecoder` is the architecture with the recurrent cell as a parameter; `Seq2Seq` here uses
LSTM cells as the thesis does, models/gru.py the same architecture with GRU cells.

Encoder (3.2.4.1, eq. 3.16): a recurrent net over the normalized pairs (nu_t, tau_{t-1}) for
t = k-Hh+1..k, i.e. nu_hist (Hh rows ending at nu_k) beside tau_hist = tau_{k-Hh}..tau_{k-1}; its
final state of every layer (LSTM: h and c; GRU: h) starts the decoder.
Decoder (3.2.4.2, eq. 3.17): a second recurrent net (own weights) fed the normalized tau_k..tau_{k+H-1}.
Head (eq. 3.18): tanh MLP with one hidden layer on the top decoder hidden state -> normalized nu,
*absolute* (not residual), as eq. (3.18) writes nu_hat = f_head,vel(h); denormalized afterwards.
The decoder is recursive, so any horizon can be predicted; `horizon` is the training horizon.

CasADi export (3.11-3.13), MX with DM weights, gates in PyTorch order (LSTM i, f, g, o; GRU r, z, n):
    f_enc_vel(nu_hist_flat (3Hh), tau_hist_flat (2Hh)) -> state   (outside the OCP; NumPy twin `encode`)
    f_dec(tau (2, physical), state) -> state+
    f_head_vel(h) -> nu (3, physical)
with state = (h, c) for the LSTM and (h,) for the GRU, each vector stacking the layers bottom to
top ([h_layer0; h_layer1; ...]) of the hidden size. The OCP state is x = [nu; state...].
"""
from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass, replace
from typing import Callable, ClassVar

import numpy as np

from ..config import H_VEL
from .registry import ModelInfo
from .base import CodegenHooks, LstmEncoder, LstmStep, Transition, register
from .casadi_ops import dm, mx_sigmoid
from .neural import NeuralPredictor, check_training_fields


@dataclass
class Seq2SeqConfig:
    horizon: int = 20  # training horizon H (Table 4.5; 20 = 2 s used for control); prediction allows any H
    layers: int = 1  # LSTM layers in the encoder and in the decoder, each (selected, 4.4.3)
    width: int = 32  # LSTM hidden size (selected, 4.4.3)
    head_hidden: int = 32  # one tanh hidden layer in the output head (3.2.4.2, 4.4.2)
    history: int = H_VEL  # H_hist = 5 (nu_t, tau_{t-1}) pairs, same for velocity and thrust (3.2.4.1, 4.4.2)
    epochs: int = 2000  # 4.4.2
    batch_size: int = 512  # 4.4.2
    lr: float = 5e-2  # initial Adam step (4.4.2)
    lr_step_epochs: int = 200  # "a scheduler reduces the step size" (4.4.2): halve every 200 epochs (choice)
    lr_gamma: float = 0.5  # -> 5e-2 / 2^9 ~ 1e-4 in the last 200 epochs
    grad_clip: float | None = 1.0  # global grad-norm clip: keeps the LSTM stable at lr = 5e-2 (choice)
    seed: int = 0  # weights init, shuffling and training noise
    noise_std: float = 0.0  # train-time velocity noise std [physical units]; 0.1 for 4.5.3
    noise_on_targets: bool = False  # False: augment the velocity inputs only (4.5.3); True: as if measured
    torch_threads: int | None = None  # None -> 1 (small nets; see training.resolve_threads)

    def __post_init__(self):
        check_training_fields(self)
        for name in ("head_hidden", "history"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{type(self).__name__}.{name} must be an integer >= 1, got {v!r}")


def _net_class(cell: str):
    """The torch module with `cell` ("LSTM" or "GRU", a torch.nn class name) in encoder and decoder."""
    import torch
    from torch import nn

    rnn = getattr(nn, cell)
    if cell == "GRU":
        from . import gru_training

    class Seq2SeqNet(nn.Module):
        """Normalized (B,Hh,3), (B,Hh,2), (B,H,2) -> normalized absolute nu_hat (B,H,3)."""

        def __init__(self, layers: int, width: int, head_hidden: int):
            super().__init__()
            self.encoder = rnn(5, width, layers, batch_first=True)
            self.decoder = rnn(2, width, layers, batch_first=True)
            self.head = nn.Sequential(nn.Linear(width, head_hidden), nn.Tanh(), nn.Linear(head_hidden, 3))
            self._workspace = gru_training.Workspace() if cell == "GRU" else None

        def train(self, mode: bool = True):
            if not mode and self._workspace is not None:
                self._workspace.clear()  # the training buffers live only in train mode
            return super().train(mode)

        def encode(self, nu_hist, tau_hist):
            _, state = self.encoder(torch.cat([nu_hist, tau_hist], dim=-1))
            return state  # LSTM (h, c), GRU h: (layers, B, width) each

        def forward(self, nu_hist, tau_hist, tau_future):
            if cell == "GRU" and self.training and torch.is_grad_enabled():  # nn.GRU has no fused CPU kernel
                return gru_training.seq2seq_gru_forward(self, nu_hist, tau_hist, tau_future, self._workspace)
            out, _ = self.decoder(tau_future, self.encode(nu_hist, tau_hist))
            return self.head(out)  # eq. (3.18), absolute

    return Seq2SeqNet


def fold_input_normalization(w_ih0: np.ndarray, b0: np.ndarray, normalization) -> tuple[np.ndarray, np.ndarray]:
    """Layer-0 input weights acting on physical (nu, tau): W (z - mu)/sigma + b = (W/sigma) z + (b - W mu/sigma)."""
    mu = np.concatenate([normalization.nu.mu, normalization.tau.mu]).astype(float)
    sg = np.concatenate([normalization.nu.sigma, normalization.tau.sigma]).astype(float)
    return w_ih0 / sg, b0 - w_ih0 @ (mu / sg)


class NumpyEncoder:
    """The encoder pass (3.16) in plain NumPy for the preparation step: physical histories -> (h, c).

    Input projections of all steps are one matmul; per step and layer one mat-vec and one tanh over
    the 4n gate pre-activations (sigmoid(z) = (1 + tanh(z/2)) / 2, scaled per gate).
    """

    def __init__(self, weights: dict[str, np.ndarray], layers: int, width: int, history: int, normalization):
        n = width
        self.layers, self.n, self.history = layers, n, history
        self.w_ih = [weights[f"encoder.weight_ih_l{i}"] for i in range(layers)]
        self.w_hh = [weights[f"encoder.weight_hh_l{i}"] for i in range(layers)]
        self.b = [weights[f"encoder.bias_ih_l{i}"] + weights[f"encoder.bias_hh_l{i}"] for i in range(layers)]
        w0, b0 = fold_input_normalization(self.w_ih[0], self.b[0], normalization)
        # pre-scale the gate rows by 1/2 for i, f, o (sigmoid via tanh) and 1 for g, so one tanh serves all
        scale = np.full(4 * n, 0.5)
        scale[2 * n:3 * n] = 1.0
        self.w0_s = (scale[:, None] * w0).T.copy()  # (5, 4n): rows x matrix
        self.b0_s = scale * b0
        self.w_ih_s = [scale[:, None] * w for w in self.w_ih]
        self.w_hh_s = [scale[:, None] * w for w in self.w_hh]
        self.b_s = [scale * b for b in self.b]

    def __call__(self, nu_hist: np.ndarray, tau_hist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, L = self.n, self.layers
        pre0 = nu_hist @ self.w0_s[:3] + tau_hist @ self.w0_s[3:] + self.b0_s  # (Hh, 4n), scaled
        h: list = [None] * L
        c: list = [None] * L
        for t in range(len(pre0)):
            inp = None
            for l in range(L):
                if l == 0:
                    z = pre0[t] if h[0] is None else pre0[t] + self.w_hh_s[0] @ h[0]
                else:
                    z = self.w_ih_s[l] @ inp + self.b_s[l]
                    if h[l] is not None:
                        z += self.w_hh_s[l] @ h[l]
                a = np.tanh(z)
                s = a * 0.5 + 0.5  # sigmoid of the i, f, o rows; the g rows of `a` are tanh already
                ig = s[:n] * a[2 * n:3 * n]
                c[l] = ig if c[l] is None else s[n:2 * n] * c[l] + ig
                h[l] = s[3 * n:] * np.tanh(c[l])
                inp = h[l]
        if L == 1:
            return h[0], c[0]
        return np.concatenate(h), np.concatenate(c)


def mx_lstm_cell(x, state, w_ih, w_hh, b_ih, b_hh, n):
    """One PyTorch LSTM cell step in MX: gates (i, f, g, o), both biases folded into one constant."""
    import casadi as ca

    h, c = state
    z = ca.mtimes(dm(w_ih), x) + ca.mtimes(dm(w_hh), h) + dm(b_ih + b_hh)
    i, f = mx_sigmoid(z[0:n]), mx_sigmoid(z[n:2 * n])
    g, o = ca.tanh(z[2 * n:3 * n]), mx_sigmoid(z[3 * n:4 * n])
    c_next = f * c + i * g
    return o * ca.tanh(c_next), c_next


class EncoderDecoder(NeuralPredictor):
    """The Seq2Seq architecture with its recurrent cell as a parameter (see the module docstring).

    A subclass names its cell (`cell`, a torch.nn class), the state vectors of one layer
    (`state_names`, h first), one MX step of one layer (`mx_cell`) and a NumPy encoder
    (`numpy_encoder`); training, artifacts, the CasADi functions and the recursive OCP
    transition x = [nu; state] come from here.
    """

    config_cls = Seq2SeqConfig
    cell: ClassVar[str]  # torch.nn class of encoder and decoder: "LSTM", "GRU"
    state_names: ClassVar[tuple[str, ...]]  # per-layer state vectors, the hidden state h first
    architecture_extra: ClassVar[dict] = {}  # cell-specific architecture fields (saved in model.json)
    trained_horizon = None  # recursive decoder: any prediction horizon

    @staticmethod
    @abstractmethod
    def mx_cell(x, state: tuple, w_ih, w_hh, b_ih, b_hh, n: int) -> tuple:
        """One step of one layer in MX: input x, state vectors (each n) -> next state vectors."""

    @abstractmethod
    def numpy_encoder(self) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, ...]]:
        """The encoder pass in NumPy: physical nu_hist (Hh, 3), tau_hist (Hh, 2) -> state vectors."""

    @classmethod
    def estimate_train_seconds(cls, horizon: int, layers: int, width: int, epochs: int) -> float:
        # measured on thesis-size data (7641 rows): LSTM 1x32 ~0.07 + 0.0235 H s/epoch; a subclass's
        # `epoch_cost` scales it (GRU: 3 gates instead of 4)
        return cls.epoch_cost * (0.07 + 0.0235 * horizon) * layers ** 0.9 * (0.7 + 0.3 * width / 32) * epochs

    epoch_cost: ClassVar[float] = 1.0  # training time per epoch relative to the LSTM's

    def __init__(self, config: Seq2SeqConfig | None = None, *, normalization=None, **overrides):
        super().__init__(config, normalization=normalization, **overrides)
        self._encoder_np = None
        self._casadi = None

    @property
    def vel_history(self) -> int:
        return int(self.config.history)

    @property
    def thrust_history(self) -> int:
        return int(self.config.history)

    @property
    def state_size(self) -> int:
        """Length of each state vector (h, and c for the LSTM): layers x hidden size."""
        return int(self.config.layers * self.config.width)

    def architecture(self) -> dict:
        c = self.config
        return {"type": self.name, "history": c.history, "horizon": c.horizon, "layers": c.layers,
                "width": c.width, "head_hidden": c.head_hidden, "encoder_input": ["u", "v", "r", "F_left", "F_right"],
                "decoder_input": ["F_left", "F_right"], "head": "tanh", "output": "absolute",
                **self.architecture_extra}

    @classmethod
    def build_net(cls, architecture: dict):
        a = architecture
        return _net_class(cls.cell)(a["layers"], a["width"], a["head_hidden"])

    def _on_new_weights(self) -> None:
        self._encoder_np = None
        self._casadi = None

    # --- encoder outside the OCP
    def encode(self, nu_hist, tau_hist) -> tuple[np.ndarray, ...]:
        """The encoder state vectors (LSTM (h, c), GRU (h,)), each (layers*width,), from nu_hist (Hh, 3)
        and tau_hist (Hh, 2) in physical units (NumPy); longer histories: the latest rows."""
        if self._encoder_np is None:
            self._encoder_np = self.numpy_encoder()
        hh = self.config.history
        nu_hist = np.asarray(nu_hist, float)
        tau_hist = np.asarray(tau_hist, float)
        if nu_hist.shape[0] != hh or tau_hist.shape[0] != hh:  # longer histories: use the latest rows
            if nu_hist.ndim != 2 or tau_hist.ndim != 2 or len(nu_hist) < hh or len(tau_hist) < hh:
                raise ValueError(f"{self.name} encoder needs nu_hist ({hh}, 3) and tau_hist ({hh}, 2), got "
                                 f"{nu_hist.shape} and {tau_hist.shape}")
            nu_hist, tau_hist = nu_hist[len(nu_hist) - hh:], tau_hist[len(tau_hist) - hh:]
        return self._encoder_np(nu_hist, tau_hist)

    def initial_state(self, nu_hist, tau_hist) -> np.ndarray:
        """x0 = [nu_k; state_k] (eq. 3.16): measured velocity and the encoder state."""
        return np.concatenate((np.asarray(nu_hist, float)[-1], *self.encode(nu_hist, tau_hist)))

    # --- CasADi
    def casadi_functions(self) -> dict:
        """{"f_enc_vel", "f_dec", "f_head_vel"} as casadi.Function (MX, physical units at the edges)."""
        if self._casadi is not None:
            return self._casadi
        import casadi as ca

        w = self.numpy_weights()
        cfg, nm = self.config, self.normalization
        L, n, hh = cfg.layers, cfg.width, cfg.history
        names = self.state_names
        mu_nu, sg_nu = np.asarray(nm.nu.mu, float), np.asarray(nm.nu.sigma, float)
        mu_tau, sg_tau = np.asarray(nm.tau.mu, float), np.asarray(nm.tau.sigma, float)

        def rnn(prefix):
            return [(w[f"{prefix}.weight_ih_l{i}"], w[f"{prefix}.weight_hh_l{i}"], w[f"{prefix}.bias_ih_l{i}"],
                     w[f"{prefix}.bias_hh_l{i}"]) for i in range(L)]

        def step(params, x, state):
            out = [[] for _ in names]
            for i, p in enumerate(params):
                nxt = self.mx_cell(x, tuple(s[i * n:(i + 1) * n] for s in state), *p, n)
                for acc, v in zip(out, nxt):
                    acc.append(v)
                x = nxt[0]
            return tuple(ca.vertcat(*acc) for acc in out)

        enc, dec = rnn("encoder"), rnn("decoder")
        # f_enc_vel (3.11): normalization at the input, Hh steps unrolled from zero state
        nu_h = ca.MX.sym("nu_hist", 3 * hh)
        tau_h = ca.MX.sym("tau_hist", 2 * hh)
        state = tuple(ca.MX.zeros(L * n) for _ in names)
        for t in range(hh):
            x_t = ca.vertcat((nu_h[3 * t:3 * t + 3] - dm(mu_nu)) / dm(sg_nu),
                             (tau_h[2 * t:2 * t + 2] - dm(mu_tau)) / dm(sg_tau))
            state = step(enc, x_t, state)
        f_enc = ca.Function("f_enc_vel", [nu_h, tau_h], list(state), ["nu_hist", "tau_hist"], list(names))
        # f_dec (3.12, 3.17): physical thrust in (its normalization embedded), latent state out
        tau = ca.MX.sym("tau", 2)
        s0 = [ca.MX.sym(k, L * n) for k in names]
        s1 = step(dec, (tau - dm(mu_tau)) / dm(sg_tau), s0)
        f_dec = ca.Function("f_dec", [tau, *s0], list(s1), ["tau", *names], [f"{k}_next" for k in names])
        # f_head_vel (3.13, 3.18): top-layer hidden state -> physical velocity
        hs = ca.MX.sym("h", L * n)
        top = hs[(L - 1) * n:L * n]
        z = ca.tanh(ca.mtimes(dm(w["head.0.weight"]), top) + dm(w["head.0.bias"]))
        nu = (ca.mtimes(dm(w["head.2.weight"]), z) + dm(w["head.2.bias"])) * dm(sg_nu) + dm(mu_nu)
        f_head = ca.Function("f_head_vel", [hs], [nu], ["h"], ["nu"])
        self._casadi = {"f_enc_vel": f_enc, "f_dec": f_dec, "f_head_vel": f_head}
        return self._casadi

    def transition(self, horizon: int) -> Transition:
        """Recursive form (3.17-3.18): x = [nu; state], u = tau, x+ = [f_head_vel(h+); state+] (CasADi AD)."""
        import casadi as ca

        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        fns = self.casadi_functions()
        m, k = self.state_size, len(self.state_names)
        x = ca.MX.sym("x", 3 + k * m)
        u = ca.MX.sym("tau", 2)
        # inlined (always_inline=True), not call nodes: smaller and faster generated C
        nxt = fns["f_dec"].call([u, *(x[3 + i * m:3 + (i + 1) * m] for i in range(k))], True, False)
        nu_next = fns["f_head_vel"].call([nxt[0]], True, False)[0]
        return Transition(structure="recursive", x=x, u=u, x_next=ca.vertcat(nu_next, *nxt), nu=x[:3],
                          initial_state=self.initial_state, name=self.name)


@register
class Seq2Seq(EncoderDecoder):
    """Encoder-decoder LSTM predictor; `Seq2Seq(config=None, **overrides)`, e.g. `Seq2Seq(width=16)`."""

    name = "seq2seq"
    cell = "LSTM"
    state_names = ("h", "c")
    # Thesis 4.4.3: 1 encoder + 1 decoder LSTM layer of 32 selected; 4.4.2: 2000 epochs.
    info = ModelInfo(label="Seq2Seq LSTM", color="tab:green", is_network=True, default_epochs=Seq2SeqConfig.epochs,
                     thesis_epochs=2000, architecture={"layers": 1, "width": 32}, order=10)
    mx_cell = staticmethod(mx_lstm_cell)

    def numpy_encoder(self) -> "NumpyEncoder":
        c = self.config
        return NumpyEncoder(self.numpy_weights(), c.layers, c.width, c.history, self.normalization)

    def transition(self, horizon: int, *, analytic_jacobian: bool = True, c_code: bool = True) -> Transition:
        """Recursive form (3.17-3.18): x = [nu; h; c], u = tau, x+ = [f_head_vel(h+); h+; c+].

        With one LSTM layer and `analytic_jacobian`, hooks.jacobian holds d x+ / d [x; u] in
        closed form (models/lstm_jacobian.py) in these same symbols; the OCP builder compiles it
        instead of CasADi's AD (cheaper per RTI step). Deeper decoders are left to AD.
        With `c_code` too, hooks.lstm_step / lstm_encoder carry the weights from which codegen/
        writes the step + Jacobian (the hot per-stage call) and the encoder pass (x0) as C.
        """
        tr = super().transition(horizon)
        if not (analytic_jacobian and self.config.layers == 1):
            return tr
        step = self._lstm_step()
        hooks = CodegenHooks(jacobian=self._analytic_jacobian(step, tr.x, tr.u), lstm_step=step if c_code else None,
                             lstm_encoder=self._lstm_encoder() if c_code else None)
        return replace(tr, hooks=hooks)

    def _lstm_step(self) -> LstmStep:
        """The single-layer decoder step + head with its normalization (for the analytic Jacobian and C)."""
        w, nm = self.numpy_weights(), self.normalization
        return LstmStep(w["decoder.weight_ih_l0"], w["decoder.weight_hh_l0"], w["decoder.bias_ih_l0"],
                        w["decoder.bias_hh_l0"], ((w["head.0.weight"], w["head.0.bias"]), (w["head.2.weight"], w["head.2.bias"])),
                        "tanh", tau_mean=nm.tau.mu, tau_scale=nm.tau.sigma, nu_mean=nm.nu.mu, nu_scale=nm.nu.sigma)

    def _lstm_encoder(self) -> LstmEncoder:
        """The single-layer encoder pass x0 = [nu_k; h; c] (for its C twin in the preparation step)."""
        w, nm = self.numpy_weights(), self.normalization
        mu = np.concatenate([nm.nu.mu, nm.tau.mu]).astype(float)
        sg = np.concatenate([nm.nu.sigma, nm.tau.sigma]).astype(float)
        return LstmEncoder(w["encoder.weight_ih_l0"], w["encoder.weight_hh_l0"], w["encoder.bias_ih_l0"],
                           w["encoder.bias_hh_l0"], mu, sg, int(self.config.history))

    @staticmethod
    def _analytic_jacobian(step: LstmStep, x, u):
        """d x_next / d [x; u] of the single-layer decoder step + head, as an MX expression in x, u."""
        import casadi as ca

        from .lstm_jacobian import decoder_transition

        xs, us, _, _, jac = decoder_transition(step)
        return ca.Function("seq2seq_jacobian", [xs, us], [jac]).call([x, u], True, False)[0]
